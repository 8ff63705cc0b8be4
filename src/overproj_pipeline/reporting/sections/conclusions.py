"""The paper's conclusions of Tables 7-11, checked on our runs."""

from __future__ import annotations

import pandas as pd

from overproj_pipeline.reporting import conclusions
from overproj_pipeline.reporting.sections import Context, Section
from overproj_pipeline.reporting.sections.common import markdown


def conclusions_section(
    results: dict[str, pd.DataFrame], paper_tables: dict, labels: dict[str, str] | None = None
) -> tuple[pd.DataFrame, str]:
    """Each of the paper's conclusions (Tables 7-11): the paper's verdict (from its values) beside ours
    (``labels``: ``{experiment: profile and epochs of its runs}``, shown beside each of ours)."""
    paper = conclusions.paper_results(paper_tables)
    labels = labels or {}
    rows = []
    for table, (claim, check, experiment) in conclusions.CLAIMS.items():
        theirs = check(paper[table])
        ours_runs = results.get(experiment)
        ours = check(ours_runs) if ours_runs is not None and not ours_runs.empty else conclusions.Verdict(0, 0)
        source = "OSI" if table == "table7" else "CRI"
        where = f"{experiment}: {labels[experiment]}" if experiment in labels else experiment
        rows.append(
            {
                "table": table,
                "claim": claim,
                "paper": f"{theirs.text()} ({source})",
                "ours": f"{ours.text()} ({where})",
                "ours_details": "; ".join(ours.details),
                "paper_details": "; ".join(theirs.details),
            }
        )
    frame = pd.DataFrame(rows)
    shown = frame[["table", "claim", "paper", "ours"]]
    details = "\n".join(f"- **{r['table']}**, ours: {r['ours_details'] or 'no runs'}" for r in rows)
    checked = {experiment for _, _, experiment in conclusions.CLAIMS.values()}
    shown_labels = sorted({v for k, v in labels.items() if k in checked})
    title = "# Conclusions of the paper, checked" + (f" (ours: {'; '.join(shown_labels)})" if shown_labels else "")
    text = (
        f"{title}\n\nEach claim is checked per (set, with/without CT) on mean test "
        "accuracy; the paper's verdict applies the same rule to its own values (CraneIntenseye for Tables 8-11, "
        "the OSI Tables 4, 6 and 7 for the transform). yes / partly / no (comparisons where it holds / all).\n\n"
        + markdown(shown)
        + "\n\n"
        + details
        + "\n"
    )
    return frame, text


def build(ctx: Context) -> Section:
    frame, text = conclusions_section(ctx.results, ctx.paper_tables, ctx.labels)
    return Section({"conclusions": frame}, {}, text)
