"""The experiments' sections: each experiment's tables and figures from the runs of its grid found in MLflow."""

from __future__ import annotations

from overproj_pipeline.core.experiment import validate_experiment
from overproj_pipeline.reporting import layouts, profiles, tables as report
from overproj_pipeline.reporting.sections import Context, Section
from overproj_pipeline.reporting.sections.common import CRI_SETS, NOT_PUBLIC


def missing_sets(annotation_sets: list[str]) -> dict[str, str]:
    return {s: NOT_PUBLIC if s not in annotation_sets else "not run" for s in CRI_SETS}


def titled(layout, choice: profiles.Choice) -> dict:
    """The layout (a dict) with the profile and epochs of the runs shown in its title."""
    spec = layout.model_dump()
    spec["title"] = f"{spec['title']} ({choice.label})"
    return spec


def found_line(name: str, choice: profiles.Choice, total: int, requested: str) -> str:
    """``N of M runs of the grid found in MLflow (...): <profile, epochs> (why).``"""
    line = f"{len(choice.results)} of {total} runs of the grid found in MLflow (`tags.experiment = '{name}'`)"
    if choice.results.empty:
        return line + f" for the {choice.label} ({choice.why})."
    line += f": {choice.label} ({choice.why})."
    if choice.profile != requested and not choice.committed:
        line += (
            f" The grid is this report's ({requested} profile); `kedro run --pipelines=report"
            f"{profiles.env_option(choice.profile)}` reports the {choice.profile} profile's own grid."
        )
    return line


def experiment_section(
    name: str,
    experiment: dict,
    choice: profiles.Choice,
    paper_tables: dict,
    annotation_sets: list[str],
    requested: str = profiles.BASE_PROFILE,
    used: str | None = None,
) -> tuple[dict, dict, str]:
    """(tables, figures, Markdown) of one experiment from the runs of its grid ``choice`` shows (one profile's, read
    from MLflow); ``requested``: this report's profile; ``used``: the profile of the other experiments' runs where
    it is not this report's (the hint for a grid without runs names it too)."""
    exp = validate_experiment(name, experiment)
    results, missing = choice.results, choice.missing
    total = len(results) + len(missing)
    parts = [f"# `{name}`", "", found_line(name, choice, total, requested)]
    if choice.others:
        parts.append(
            "Also in MLflow: "
            + "; ".join(f"{other} ({n} of {total} runs)" for other, n in choice.others)
            + "; pick one with `--params report.profile=<profile>` (and `report.epochs=<n>`)."
        )
    if not missing.empty:
        command = profiles.train_command(name, choice, requested, exp.epochs)
        same = choice.command.replace("--pipeline=", "--pipelines=") == command
        came_from = (
            f"; the runs found came from `{choice.command}`"
            if choice.command and not same and not results.empty
            else ""
        )
        hint = f"`{command}` ({choice.label}{came_from})"
        if results.empty and used and used != choice.profile:
            hint = (
                f"`kedro run --pipelines={name}{profiles.env_option(used)}` ({used} profile, as the runs above) "
                f"or {hint}"
            )
        parts.append(
            f"Missing (not trained, or not evaluated yet): {', '.join(missing['run_name'][:20])}"
            + (" ..." if len(missing) > 20 else "")
            + f"; run {hint}."
        )
    tables, images = {}, {}
    if results.empty:
        return tables, images, "\n".join(parts) + "\n"
    for table, layout in exp.tables.items():
        try:
            frame, text = layouts.make_table(
                results, paper_tables, titled(layout, choice), f"{name}.{table}", missing_sets(annotation_sets)
            )
        except report.NoMatchingRuns as err:
            parts += ["", f"{table}: {err}"]
            continue
        tables[f"{name}.{table}"] = frame
        parts += ["", text]
    for figure, layout in exp.figures.items():
        key, spec = f"{name}.{figure}", titled(layout, choice)
        try:
            images[key] = layouts.make_figure(results, spec, key)
        except ValueError as err:  # no runs, or no pairs with and without CT
            parts += ["", f"{figure}: not drawn ({err})"]
            continue
        parts += ["", f"## {spec['title']}", "", f"![{spec['title']}](report/figures/{key}.png)"]
    return tables, images, "\n".join(parts) + "\n"


def experiment(ctx: Context, name: str) -> Section:
    """The section of the experiment ``name``, marked as shown."""
    ctx.shown.append(name)
    choice = ctx.choices[name]
    tables, figures, text = experiment_section(
        name, ctx.parameters[name], choice, ctx.paper_tables, ctx.annotation_sets, ctx.profile, ctx.used
    )
    return Section(tables, figures, text)


def build(ctx: Context) -> Section | None:
    """Every experiment of ``report.experiments`` not shown yet, in that order."""
    parts = [experiment(ctx, name) for name in ctx.cfg["experiments"] if name not in ctx.shown]
    if not parts:
        return None
    return Section(
        {k: v for p in parts for k, v in p.tables.items()},
        {k: v for p in parts for k, v in p.figures.items()},
        "\n".join(p.text for p in parts),
    )
