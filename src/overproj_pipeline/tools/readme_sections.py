"""The generated sections of docs/results.md: Markdown rendered from the committed result files under
``results/``, between ``<!-- results:<name> -->`` and ``<!-- /results:<name> -->``.

:data:`SECTIONS` maps a section name to (results folder, renderer); a renderer takes ``{name: table}`` of that
folder (:func:`overproj_pipeline.tools.committed.load`) and the paper's tables and returns Markdown.
:func:`update_document` rewrites the sections of :data:`DOCUMENT` (``python -m
overproj_pipeline.tools.fidelity_results readme``; ``--check`` only compares). To show another committed result:
export it into a folder under ``results/``, add a renderer here and the marker pair in docs/results.md.
"""

from __future__ import annotations

import json
import os
import re
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd

from overproj_pipeline.reporting import tables as report
from overproj_pipeline.tools import committed

DOCUMENT = Path("docs/results.md")  # the Markdown file holding the marked sections, relative to the project root
COMMAND = "python -m overproj_pipeline.tools.fidelity_results readme"
PAPER_TABLES = Path("data/01_raw/paper_tables.json")
ARCHS = ["XS", "S", "M", "L", "XL"]
WITHIN = 0.03  # "close to the paper": |ours - paper| in test accuracy


def _acc(v: float) -> str:
    return f"{v:.3f}".replace("0.", ".", 1) if v == v else "n/a"


def _gain(v: float) -> str:
    return f"{v:+.3f}".replace("0.", ".", 1)


def _link(path: str) -> str:
    """``path`` (relative to the project root) as a link target from :data:`DOCUMENT`."""
    return Path(os.path.relpath(path, DOCUMENT.parent)).as_posix()


def _wrap(text: str) -> str:
    """A paragraph wrapped at the document's line width."""
    return textwrap.fill(text, width=116, break_long_words=False, break_on_hyphens=False) + "\n"


def _md(frame: pd.DataFrame) -> str:
    return frame.to_markdown(index=False, disable_numparse=True)


def _cells(results: pd.DataFrame, paper: dict, metric: str = "acc") -> pd.DataFrame:
    """Long table (set, arch, ours, paper) of one metric, grid order."""
    table = report.grid_table(results, paper, metrics=(metric,))
    return table[["set", "arch", "ours", "paper"]]


def table4(tables: dict, paper: dict) -> str:
    """Table 4 (ours (paper)), the mean |ours - paper|, and Table 5's metric errors."""
    train = tables["train"]
    acc = _cells(train, paper["table4_main_both_dev_with_ct"])
    me = _cells(train, paper["table4_main_both_dev_with_ct"], "ME")
    wide = acc.assign(cell=[f"{_acc(o)} ({_acc(p)})" for o, p in zip(acc["ours"], acc["paper"])])
    wide = wide.pivot(index="set", columns="arch", values="cell").reindex(
        columns=[a for a in ARCHS if a in set(acc["arch"])]
    )
    best = report.best_arch_table(train, paper["table5_best_arch_metric_error_m"], ("acc", "ME", "MME", "MME_ref"))
    join = lambda col: " / ".join(f"{v:.2f}" for v in best[col])  # noqa: E731
    return (
        "\n"
        + wide.reset_index().to_markdown(index=False, disable_numparse=True)
        + "\n\n"
        + _wrap(
            f"Mean accuracy {acc['ours'].mean():.3f} (paper {acc['paper'].mean():.3f}). "
            f"Mean |ours − paper| over the {len(acc)} cells is {np.mean(np.abs(acc['ours'] - acc['paper'])):.3f} "
            f"in accuracy and {np.mean(np.abs(me['ours'] - me['paper'])):.2f} px in mean pixel error. Table 5, best "
            f"architecture per set ({', '.join(best['arch'])}): MME_ref {join('MME_ref')} m against the paper's "
            f"{join('paper_MME')} m; the project's undistorted closed form (MME) gives {join('MME')} m at equal pixel "
            f"error (see [Conventions]({_link('docs/pipelines.md')}#conventions))."
        )
    )


def _m_cell(rows: pd.DataFrame, **where) -> str:
    """``with CT / without CT`` accuracies of the rows matching ``where``."""
    for axis, value in where.items():
        rows = rows[rows[axis] == value]
    by = rows.groupby("transform")["test_acc"].mean()
    return f"{_acc(by.get(True, np.nan))} / {_acc(by.get(False, np.nan))}"


def tables8_11(tables: dict, paper: dict) -> str:
    """Tables 8-11 on the OSI sets (M; with / without CT) and how often MSE beats MHOE."""
    loss, reg, lin = tables["ablation_loss"], tables["ablation_regularization"], tables["ablation_perceptron"]
    rows = []
    for s in dict.fromkeys(loss["set"]):

        def of(frame, s=s):
            return frame[frame["set"] == s]

        drop = of(reg)[(~of(reg)["batch_norm"]) & (of(reg)["dropout"] > 0)]
        dropout = " / ".join(
            " ".join(
                _acc(drop[(drop["transform"] == t) & (drop["dropout"] == p)]["test_acc"].mean())
                for p in sorted(drop["dropout"].unique())
            )
            for t in (True, False)
        )
        rows.append(
            {
                "set": s,
                "MSE": _m_cell(of(loss), loss="mse"),
                "MHOE": _m_cell(of(loss), loss="mhoe"),
                "BN": _m_cell(of(reg), batch_norm=True),
                f"dropout {' / '.join(f'{p:.2f}'.lstrip('0') for p in sorted(drop['dropout'].unique()))}": dropout,
                "linear": _m_cell(of(lin), arch="linear"),
            }
        )
    acc = loss.groupby(["set", "transform", "loss"])["test_acc"].mean().unstack("loss")
    lost = [f"{s} {'with' if t else 'without'} CT" for (s, t), r in acc.iterrows() if not r["mse"] > r["mhoe"]]
    return (
        "\n"
        + _md(pd.DataFrame(rows))
        + "\n\n"
        + _wrap(
            f"MSE beats MHOE on {len(acc) - len(lost)} of {len(acc)} (set, CT) pairs"
            + (f" (not on {', '.join(lost)})" if lost else "")
            + "."
        )
    )


def tables6_7(tables: dict, paper: dict) -> str:
    """How close Tables 6 and 7 come to the paper's, per table (cells within ``WITHIN``, mean and largest |delta|,
    the architectures covered, XL included where its runs are committed), and the CT gain per architecture."""
    dev, ct = tables["ablation_deviations"], tables["ablation_coord_transform"]
    parts = []
    for label, mode, key in (
        ("6a (proj_dev)", "proj_dev", "table6a_no_bbox_dev_with_ct"),
        ("6b (bbox_dev)", "bbox_dev", "table6b_no_proj_dev_with_ct"),
        ("6c (no_dev)", "no_dev", "table6c_no_dev_with_ct"),
    ):
        parts.append((label, _cells(dev[dev["mode"] == mode], paper[key])))
    for mode, key in (
        ("both_dev", "both_dev"),
        ("proj_dev", "proj_dev_only (OSIG=0)"),
        ("bbox_dev", "bbox_dev_only (PSIG=0)"),
        ("no_dev", "no_dev"),
    ):
        parts.append(
            (f"7 ({mode}, no CT)", _cells(ct[(ct["mode"] == mode) & ~ct["transform"]], paper["table7_without_ct"][key]))
        )
    rows = []
    for label, cells in parts + [("all", pd.concat([c for _, c in parts]))]:
        cells = cells.dropna(subset=["ours", "paper"])
        gap = (cells["ours"] - cells["paper"]).abs()
        xl = int((cells["arch"] == "XL").sum())
        rows.append(
            {
                "table": label,
                "architectures": ", ".join(a for a in ARCHS if a in set(cells["arch"])),
                "cells (XL)": f"{len(cells)} ({xl})",
                f"within {WITHIN}": int((gap <= WITHIN).sum()),
                "mean abs. gap": f"{gap.mean():.3f}",
                "largest gap": f"{gap.max():.3f}",
            }
        )
    pairs = ct.pivot_table(index=["set", "mode", "arch"], columns="transform", values="test_acc").dropna()
    gain = (pairs[True] - pairs[False]).groupby(level="arch").mean()
    archs = [a for a in ARCHS if a in gain.index]
    return (
        pd.DataFrame(rows).to_markdown(index=False)
        + "\n\n"
        + _wrap(
            "The CT gain per architecture (Table 7 against Tables 4 and 6, mean over the sets and modes with both runs) "
            "is " + ", ".join(f"{a} {_gain(gain[a])}" for a in archs) + "."
        )
    )


TABLES_6_7 = (  # (column label, mode, transform, paper's table): the accuracy cells of Tables 6 and 7
    ("6a proj_dev", "proj_dev", True, ("table6a_no_bbox_dev_with_ct",)),
    ("6b bbox_dev", "bbox_dev", True, ("table6b_no_proj_dev_with_ct",)),
    ("6c no_dev", "no_dev", True, ("table6c_no_dev_with_ct",)),
    ("7 both_dev", "both_dev", False, ("table7_without_ct", "both_dev")),
    ("7 proj_dev", "proj_dev", False, ("table7_without_ct", "proj_dev_only (OSIG=0)")),
    ("7 bbox_dev", "bbox_dev", False, ("table7_without_ct", "bbox_dev_only (PSIG=0)")),
    ("7 no_dev", "no_dev", False, ("table7_without_ct", "no_dev")),
)


def tables6_7_xl(tables: dict, paper: dict) -> str:
    """The XL column of Tables 6 and 7: ours (paper) per set, "–" where the run is not committed."""
    dev, ct = tables["ablation_deviations"], tables["ablation_coord_transform"]
    sets = list(dict.fromkeys(tables["train"]["set"]))
    rows, gaps = [], []
    for s in sets:
        row = {"set": s}
        for label, mode, transform, key in TABLES_6_7:
            source = dev if label.startswith("6") else ct
            mine = source[(source["set"] == s) & (source["mode"] == mode) & (source["arch"] == "XL")]
            mine = mine[mine["transform"] == transform]["test_acc"]
            ref = paper
            for k in key:
                ref = ref[k]
            theirs = ref.get(f"OSI/{s}", {}).get("XL", {}).get("acc", np.nan)
            row[label] = f"{_acc(mine.mean()) if len(mine) else '–'} ({_acc(theirs)})"
            if len(mine):
                gaps.append(abs(mine.mean() - theirs))
        rows.append(row)
    gaps = np.array(gaps)
    text = (
        f"{len(gaps)} of {len(sets) * len(TABLES_6_7)} XL cells committed; {int((gaps <= WITHIN).sum())} within "
        f"{WITHIN} of the paper, mean |ours − paper| {gaps.mean():.3f}, largest {gaps.max():.3f}."
        if len(gaps)
        else "No XL run of Tables 6 and 7 is committed."
    )
    return "\n" + _md(pd.DataFrame(rows)) + "\n\n" + _wrap(text)


def fidelity_seeds(tables: dict, paper: dict) -> str:
    """The cells of Tables 4, 6 and 7 outside ``WITHIN`` of the paper with their seeds (seed_cells.csv): first the
    cells whose paper value lies outside the range of our seeds (the real differences), then those it explains."""
    cells = tables.get("seed_cells")
    if cells is None or cells.empty:
        return "\nNo cell lies outside ±" + f"{WITHIN} of the paper.\n"

    def rows(frame):
        return _md(
            pd.DataFrame(
                {
                    "table": frame["table"],
                    "set": frame["set"],
                    "mode": frame["mode"],
                    "arch": frame["arch"],
                    "CT": ["with" if t else "without" for t in frame["transform"]],
                    "seeds": frame["seeds"],
                    "seed 0": [_acc(v) for v in frame["seed0"]],
                    "mean ± std": [
                        f"{_acc(m)} ± {s:.3f}" if s == s else _acc(m) for m, s in zip(frame["mean"], frame["std"])
                    ],
                    "range": [f"{_acc(lo)}–{_acc(hi)}" for lo, hi in zip(frame["min"], frame["max"])],
                    "paper": [_acc(v) for v in frame["paper"]],
                }
            )
        )

    real, explained = cells[~cells["paper_in_range"]], cells[cells["paper_in_range"]]
    one = cells[cells["seeds"] == 1]
    text = (
        f"{len(cells)} cells lie outside ±{WITHIN} of the paper with seed 0. With their seeds, the paper's value lies "
        f"inside the range of ours for {len(explained)} (seed noise) and outside it for {len(real)}"
        + (f", {len(one)} of which have seed 0 only (their seeds were not run)" if len(one) else "")
        + ". The cells whose paper value lies outside our seed range:"
    )
    out = "\n" + _wrap(text) + "\n" + rows(real) + "\n"
    if len(explained):
        out += "\n" + _wrap("The cells that the seeds explain:") + "\n" + rows(explained) + "\n"
    return out


FIGURE_SOURCES = {committed.FIGURES: "ablation_coord_transform"}  # folder -> experiment whose figures it holds


def committed_figures(root: Path) -> dict[Path, np.ndarray]:
    """``{path relative to root: BGR image}``: each experiment's declared figures (``figures:`` of its parameters)
    drawn from its committed CSV, as the experiment's own pipeline draws them from MLflow."""
    from overproj_pipeline.reporting import layouts

    params = committed.parameters(root)
    images = {}
    for folder, name in FIGURE_SOURCES.items():
        table = committed.load(root / committed.PAPER_FIDELITY)[name]
        for figure, image in layouts.make_figures(name, table, params[name]).items():
            images[folder / f"{figure}.png"] = image
    return images


def paper_fidelity_figures(tables: dict, paper: dict) -> str:
    """Figures 12-15 (drawn by :func:`committed_figures`) and the pairs each architecture contributes."""
    from overproj_pipeline.reporting import figures

    diffs = figures.ct_differences(tables["ablation_coord_transform"], "acc", "Figures 12-15")
    by_arch = diffs.groupby("arch")["diff"]
    archs = [a for a in ARCHS if a in by_arch.groups]
    text = (
        f"Pairs of runs that differ only in CT: {len(diffs)} ("
        + ", ".join(f"{a} {by_arch.size()[a]}" for a in archs)
        + "); median difference "
        + ", ".join(f"{a} {_gain(by_arch.median()[a])}" for a in archs)
        + "."
    )
    links = "\n".join(
        f"![{name}]({_link((committed.FIGURES / f'{name}.png').as_posix())})"
        for name in ("fig12_ct_overall", "fig13_ct_by_arch", "fig14_ct_by_set", "fig15_ct_by_mode")
    )
    return "\n" + _wrap(text) + "\n" + links + "\n\n"


def beyond_limit(tables: dict, paper: dict) -> str:
    """The limit table of the ``beyond`` run (test accuracy per set, both_dev), the baselines on both_dev and
    no_dev, the paired CT difference and the recipe against the paper's best."""
    limit = tables["limit"]
    rows = [
        {
            "set": r["set"],
            "paper best": f"{_acc(r['paper_best'])} ({r['paper_arch']})",
            "ours, seed 0": f"{_acc(r['ours_seed0'])} ({r['ours_arch']})",
            "ours, seed mean ± std": f"{_acc(r['ours_mean'])} ± {r['ours_std']:.3f} ({r['ours_mean_arch']})",
            "seed ensemble": _acc(r["ensemble"]),
            "recipe": _acc(r["recipe"]),
            "data-rich M": _acc(r["data_rich"]),
            "fitted camera": _acc(r["fitted_camera"]),
            "oracle": _acc(r["oracle"]),
        }
        for r in limit.to_dict("records")
    ]
    base = tables["baselines"].pivot_table(index="set", columns=["method", "mode"], values="test_acc")
    modes = [m for m in ("both_dev", "no_dev", "bbox_dev", "proj_dev") if m in set(tables["baselines"]["mode"])]
    brow = [
        {
            "set": s,
            **{f"{m} {mode}": _acc(base.loc[s, (m, mode)]) for m in ("oracle", "fitted_camera") for mode in modes},
        }
        for s in base.index
    ]
    beats = limit[limit["recipe"] > limit["paper_best"]]["set"].tolist()
    short = limit[limit["recipe"] <= limit["paper_best"]]
    ct = tables["ct_paired"]
    overall = ct[ct["by"] == "all"].iloc[0]
    gaps = (limit["oracle"] - limit["paper_best"]).dropna()
    worst = limit.loc[gaps.idxmax()] if len(gaps) else None
    text = (
        f"The recipe is above the paper's best architecture on {len(beats)} of {len(limit)} sets "
        f"({', '.join(beats)})"
        + (
            ""
            if short.empty
            else "; not on "
            + ", ".join(
                f"{r['set']} ({_acc(r['recipe'])} vs {_acc(r['paper_best'])})" for r in short.to_dict("records")
            )
        )
        + (
            "."
            if worst is None
            else f". Where the paper is furthest from the oracle ({worst['set']}: "
            f"{_acc(worst['paper_best'])} vs {_acc(worst['oracle'])}) it reaches {_acc(worst['recipe'])}, "
            f"closing {worst['gap_closed']:.0%} of the gap."
        )
        + f" CT minus no CT, paired over {int(overall['pairs'])} (set, architecture, seed) pairs: "
        f"{_gain(overall['diff_mean'])} [{_gain(overall['diff_lo'])}, {_gain(overall['diff_hi'])}], CT better "
        f"in {overall['share_better']:.0%} of the pairs."
    )
    plot = _link((committed.BEYOND / "limit.png").as_posix())
    return (
        "\n" + _md(pd.DataFrame(rows)) + "\n\n![accuracy per set: paper, ours, the recipe, the data-rich "
        f"ceiling and the oracle]({plot})\n\n"
        + _wrap(text)
        + "\nThe classical baselines (test accuracy):\n\n"
        + _md(pd.DataFrame(brow))
        + "\n"
    )


HP = {"batch_size": "batch", "lr": "lr", "scheduler": "scheduler", "eps": "eps", "weight_decay": "weight decay"}
SCHEDULERS = {"one_cycle_momentum": "OCS", "one_cycle": "OCS", "time_based_decay": "TBDS"}
SCHEDULERS["reduce_on_plateau"] = "RPS"


def _hp(name: str, value) -> str:
    if value is None or value != value:
        return "–"
    if name == "batch_size":
        return str(int(value))
    if name == "scheduler":
        return SCHEDULERS.get(value, str(value))
    return f"{float(value):.2e}"


SWEEP_EXTRA = ("M/mhoe", "linear")  # the studies beyond the paper's Table 3 that conf/base/parameters_sweep.yml sets


def sweep_table3(tables: dict, paper: dict) -> str:
    """Our Table 3 (each study's chosen trial) beside the paper's, with each study's budget and trial counts."""
    ref = paper.get("table3_hyperparameters", {})
    names = {"eps": "adamw_eps"}
    rows = []
    for r in tables["studies"].to_dict("records"):
        theirs = ref.get(r["study"], {}) if "/" not in r["study"] else {}
        row = {"study": r["study"]}
        for k, label in HP.items():
            ours, other = _hp(k, r.get(f"best_{k}")), _hp(k, theirs.get(names.get(k, k)))
            row[label] = f"{ours} ({other})" if theirs else ours
        row["trials (complete / pruned / failed)"] = (
            f"{int(r['trials'])} ({int(r['complete'])} / {int(r['pruned'])} / {int(r['failed'])})"
        )
        row["best val acc (mean over seeds)"] = (
            f"{_acc(r['best_value'])} ({_acc(r['best_mean_value'])}, {int(r['best_seeds'])})"
        )
        rows.append(row)
    done = set(tables["studies"]["study"])
    for study in [*(a for a in ARCHS if a in ref), *SWEEP_EXTRA]:  # the sweep config's other studies, not yet run
        if study in done:
            continue
        theirs = ref.get(study, {})
        row = {"study": study}
        for k, label in HP.items():
            row[label] = f"not run ({_hp(k, theirs.get(names.get(k, k)))})" if theirs else "not run"
        rows.append(row | {"trials (complete / pruned / failed)": "not run", "best val acc (mean over seeds)": "–"})
    first = tables["studies"].iloc[0]
    text = (
        f"Each study: {int(first['n_trials'])} trials ({int(first['parallel_trials'])} per round) of "
        f"{int(first['epochs'])} epochs with {first['pruner']} pruning, where not said otherwise in "
        f"[studies.csv]({_link('results/sweep/studies.csv')}); the chosen trial is the best mean validation accuracy over the "
        "seeds among the top trials. Cells: ours (paper's Table 3); OCS one-cycle, TBDS time-based decay, RPS "
        "reduce on plateau."
    )
    return "\n" + _md(pd.DataFrame(rows)) + "\n\n" + _wrap(text)


def sweep_vs_paper_section(tables: dict, paper: dict) -> str:
    """The paired comparison of the sweep's best and the paper's presets (test accuracy over seeds)."""
    from overproj_pipeline.reporting import sweep_vs_paper

    text = sweep_vs_paper.markdown(tables["sweep_vs_paper"], "sweep_vs_paper")
    compared = set(tables["sweep_vs_paper"]["arch"])
    missing = [a for a in ARCHS if a not in compared]
    swept = set(tables["studies"]["study"]) if "studies" in tables else set()
    reasons = [
        f"{', '.join(a for a in missing if a not in swept)}: it compares a study's choice, and that study has not "
        "been run (Table 3 above)",
        f"{', '.join(a for a in missing if a in swept)}: its study ran (Table 3 above), but the comparison's grid "
        "(`conf/base/parameters_sweep_vs_paper.yml`) leaves it out; its runs (the five sets, three seeds, the preset "
        "and the choice, at 5000 epochs) are the costliest of the grid ([the budget](#the-budget))",
    ]
    picked = [r for r, some in zip(reasons, (set(missing) - swept, set(missing) & swept), strict=True) if some]
    note = _wrap("Not run: " + "; ".join(picked) + ".") if missing else ""
    return (
        "\n" + text.split("\n", 2)[2] + ("\n" + note if note else "")
    )  # without its heading: the document has its own


def regression_power(tables: dict, paper: dict) -> str:
    """The power table of the regression check: each injected change and control, caught or not."""
    table = tables["power"].fillna({"caught_same_fingerprint": "n/a"})  # read_csv takes "n/a" for missing
    changes, controls = table[table["kind"] == "change"], table[table["kind"] == "control"]
    other = changes["caught_other_fingerprint"].astype(str)
    caught, unmoved = int((other == "True").sum()), int((other == "no number moved").sum())
    alarms = int((controls["caught_other_fingerprint"].astype(str) == "True").sum())
    text = (
        f"{caught} of the {len(changes) - unmoved} injected changes that move a number caught on another fingerprint "
        "(stand-in: portable numerics with numpy at X86_V2, OpenBLAS Prescott, MKL_ENABLE_INSTRUCTIONS=SSE4_2 and "
        f"glibc's AVX2/FMA variants masked); {unmoved} changes move no number (the row says why); {alarms} false "
        f"alarms in {len(controls)} controls. statistic: the probe statistic nearest (or furthest past) its "
        "threshold, as its largest deviation over the seeds (threshold 1e-12: exact in portable numerics)."
    )
    return "\n" + _wrap(text) + "\n" + _md(table.astype(str)) + "\n"


def _pct(v: float) -> str:
    return f"{100 * v:.1f}"


def zones_coverage(tables: dict, paper: dict) -> str:
    """Danger zones (results/zones/): per set and mode, test coverage at each level over the architectures (the
    cells outside their binomial 95 % interval counted), the mean radius (px, m) against the fixed radius of equal
    validation coverage, the cells outside, and the alarm rule against the fixed-radius rule."""
    t = tables["coverage"]
    levels = sorted(t["level"].unique())
    archs = [a for a in ARCHS if a in set(t["arch"])]
    rows = []
    for (set_name, mode), g in t.groupby(["set", "mode"], sort=False):
        row = {"set": set_name, "mode": mode, "test n": str(int(g["n_test"].iloc[0]))}
        for lv in levels:
            c = g[g["level"] == lv]
            out = int((~c["in_interval"].astype(bool)).sum())
            cov = f"{_pct(c['coverage'].min())}–{_pct(c['coverage'].max())}" + (f" ({out} out)" if out else "")
            row[f"coverage {_pct(lv)} %"] = cov
            row[f"radius {_pct(lv)} % px (m)"] = (
                f"{c['radius_mean_px'].mean():.1f} ({c['radius_mean_m'].mean():.2f})"
                f" vs {c['fixed_radius_px'].mean():.1f}"
            )
        rows.append(row)
    outside = t[~t["in_interval"].astype(bool)]
    below = outside[outside["coverage"] < outside["binom_lo"]]
    listed = "; ".join(
        f"{r['arch']}-{r['set']}-{r['mode']} at {_pct(r['level'])} %: {_pct(r['coverage'])} % "
        f"(interval {_pct(r['binom_lo'])}–{_pct(r['binom_hi'])})"
        for r in below.to_dict("records")
    )
    top = t[t["level"] == max(levels)]
    alarm = (
        top.groupby("set", sort=False)[
            [
                "zone_miss",
                "fixed_zone_miss",
                "zone_false_alarm",
                "fixed_zone_false_alarm",
                "dilated_miss",
                "fixed_dilated_miss",
                "dilated_false_alarm",
                "fixed_dilated_false_alarm",
            ]
        ]
        .mean()
        .reset_index()
    )
    alarm_rows = [
        {
            "set": r["set"],
            "zone: miss / false alarm": f"{_pct(r['zone_miss'])} / {_pct(r['zone_false_alarm'])}",
            "fixed: miss / false alarm": f"{_pct(r['fixed_zone_miss'])} / {_pct(r['fixed_zone_false_alarm'])}",
            "zone + 1 m: miss / false alarm": f"{_pct(r['dilated_miss'])} / {_pct(r['dilated_false_alarm'])}",
            "fixed + 1 m: miss / false alarm": (
                f"{_pct(r['fixed_dilated_miss'])} / {_pct(r['fixed_dilated_false_alarm'])}"
            ),
        }
        for r in alarm.to_dict("records")
    ]
    text = (
        f"{len(t) // len(levels)} runs ({', '.join(archs)}; {len(t)} cells). Coverage: the range over the "
        "architectures of the share of test samples whose true projection lies in its zone, in %, with the count of "
        "cells outside the binomial 95 % interval around the level for the test size. Radius: the mean zone radius "
        "over the test samples and architectures in px (in metres through the reference distance map of MME_ref, "
        "the largest floor distance to the zone's rim), against (vs) the smallest fixed radius that reaches the "
        "same coverage on validation."
    )
    cells = (
        f"{len(outside)} of {len(t)} cells lie outside their interval: {len(outside) - len(below)} above it "
        f"(more covered than the level), {len(below)} below it"
        + (f" ({listed})." if len(below) else ".")
        + " The interval is that of the test draw alone. The architectures of one set and mode share one validation "
        "and one test split, so their coverages move together, and the calibration draw adds its own spread (split "
        "conformal guarantees at least the level on average over calibration draws, not for each one)."
    )
    alarm_text = (
        f"The alarm rule at {_pct(max(levels))} %, mean over the architectures on all four modes: workers sampled "
        "uniformly within 3 m of each test sample's true landing point; miss = a worker within 1 m of it with no "
        "alarm, false alarm = an alarm for a worker further away (in %). zone: the worker's pixel lies in the zone; "
        "+ 1 m: the worker's floor point lies within 1 m plus the zone's floor radius of the predicted landing "
        "point; fixed: the same with the fixed radius."
    )
    return (
        "\n"
        + _wrap(text)
        + "\n"
        + _md(pd.DataFrame(rows))
        + "\n\n"
        + _wrap(cells)
        + "\n"
        + _wrap(alarm_text)
        + "\n"
        + _md(pd.DataFrame(alarm_rows))
        + "\n"
    )


SECTIONS = {  # name -> (results folder, renderer)
    "paper_fidelity_table4": (committed.PAPER_FIDELITY, table4),
    "paper_fidelity_tables8_11": (committed.PAPER_FIDELITY, tables8_11),
    "paper_fidelity_tables6_7": (committed.PAPER_FIDELITY, tables6_7),
    "paper_fidelity_tables6_7_xl": (committed.PAPER_FIDELITY, tables6_7_xl),
    "paper_fidelity_figures": (committed.PAPER_FIDELITY, paper_fidelity_figures),
    "paper_fidelity_seeds": (committed.SEED_CELLS, fidelity_seeds),
    "beyond_limit": (committed.BEYOND, beyond_limit),
    "sweep_table3": (committed.SWEEP, sweep_table3),
    "sweep_vs_paper": (committed.SWEEP, sweep_vs_paper_section),
    "regression_power": (committed.REGRESSION, regression_power),
    "zones_coverage": (committed.ZONES, zones_coverage),
    "zones_coverage_paper_epochs": (committed.ZONES_PAPER_EPOCHS, zones_coverage),
}
# the documents with generated sections, and the sections each holds (every section is in one document)
DOCUMENTS = {
    DOCUMENT: [n for n in SECTIONS if n != "regression_power"],
    Path("docs/regression.md"): ["regression_power"],
}
MARKER = re.compile(r"(<!-- results:(\w+) -->\n)(.*?)(<!-- /results:\2 -->)", re.S)


def render(name: str, root: Path) -> str:
    """The Markdown of section ``name`` from the committed files under ``root``."""
    if name not in SECTIONS:
        raise KeyError(f"{DOCUMENT}: marker results:{name} names no section; known: {', '.join(SECTIONS)}")
    folder, renderer = SECTIONS[name]
    tables = committed.load(root / folder)
    if not tables:
        raise FileNotFoundError(
            f"{root / folder}: no result files (export them with "
            "`python -m overproj_pipeline.tools.fidelity_results export --store <mlflow.db>`)"
        )
    return renderer(tables, json.loads((root / PAPER_TABLES).read_text()))


def render_sections(text: str, root: Path, document: Path = DOCUMENT) -> str:
    """``text`` (the Markdown of ``document``) with every marked section replaced by what the committed files under
    ``root`` produce; every section :data:`DOCUMENTS` lists for the document needs its marker pair."""
    names = [m.group(2) for m in MARKER.finditer(text)]
    missing = sorted(set(DOCUMENTS[document]) - set(names))
    if missing:
        raise ValueError(
            f"{document}: no marker pair for section(s) {', '.join(missing)} "
            "(<!-- results:<name> --> ... <!-- /results:<name> -->)"
        )
    return MARKER.sub(lambda m: m.group(1) + render(m.group(2), root) + m.group(4), text)


def update_document(root: Path, check: bool = False) -> str:
    """Rewrite the generated sections of every document of :data:`DOCUMENTS` under ``root`` from the committed
    files; a line per document saying what changed. With ``check`` nothing is written, and a stale document exits
    (SystemExit) naming the command."""
    lines = [_update_figures(root, check)]
    for document in DOCUMENTS:
        path = root / document
        text = path.read_text()
        new = render_sections(text, root, document)
        if check:
            if new != text:
                raise SystemExit(f"{path} differs from what results/ produces: run `{COMMAND}`")
            lines.append(f"{path}: generated sections up to date")
            continue
        if new != text:
            path.write_text(new)
        lines.append(f"{path}: generated sections {'updated' if new != text else 'already up to date'}")
    return "\n".join(lines)


def _update_figures(root: Path, check: bool) -> str:
    """Redraw :func:`committed_figures` under ``root`` (only those whose pixels differ are written, each atomically);
    with ``check`` nothing is written and a stale or missing figure exits (SystemExit) naming the command."""
    import cv2

    written = []
    for rel, image in committed_figures(root).items():
        path = root / rel
        old = cv2.imread(str(path)) if path.is_file() else None
        if old is not None and old.shape == image.shape and np.array_equal(old, image):
            continue
        if check:
            raise SystemExit(f"{path} differs from what results/ produces: run `{COMMAND}`")
        ok, png = cv2.imencode(".png", image)
        if not ok:
            raise ValueError(f"{path}: the figure could not be encoded as PNG")
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f".{path.name}.partial")
        partial.write_bytes(png.tobytes())
        os.replace(partial, path)
        written.append(rel.name)
    folder = root / committed.FIGURES
    if check:
        return f"{folder}: figures up to date"
    return f"{folder}: " + (f"figures {', '.join(written)} redrawn" if written else "figures already up to date")
