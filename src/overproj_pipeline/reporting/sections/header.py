"""The report's header: its command, its profile and the profile and epochs of each experiment's runs."""

from __future__ import annotations

from datetime import UTC, datetime

from overproj_pipeline.reporting import profiles
from overproj_pipeline.reporting.sections import Context, Section
from overproj_pipeline.reporting.sections.common import NOT_PUBLIC
from overproj_pipeline.tracking import store as mlflow_store


def report_command(command: str | None, requested: str) -> str:
    """The report's command as typed (its parent run's ``kedro_command``), with ``--env`` where the tag lacks it."""
    return mlflow_store.command_with_env(command or "kedro run --pipelines=report", requested)


def header(command: str, requested: str, wanted: str, epochs, choices: dict[str, profiles.Choice]) -> str:
    """The report's header: the command, this report's profile and the profile and epochs of each experiment's runs."""
    now = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    by_label: dict[str, list[str]] = {}
    for name, choice in choices.items():
        key = choice.label if not choice.results.empty else "no runs"
        by_label.setdefault(key, []).append(f"`{name}`")
    env = "no `--env`" if requested == profiles.BASE_PROFILE else f"`--env {requested}`"
    pick = f"`report.profile: {wanted}`" + (f", `report.epochs: {epochs}`" if epochs is not None else "")
    lines = [
        f"# OverProjNet: our results beside the paper's\n\nRebuilt from the MLflow store alone (`{command}`, "
        f'{now}). Cells read ours (± std over seeds) (paper, ours − paper); "{NOT_PUBLIC}" marks paper values '
        "on CraneIntenseye, which is not public.\n",
        f"Profile of this report: {requested} ({env}: the grids and presets below are its parameters). "
        f"Runs shown, of any profile ({pick}):\n",
    ]
    lines += [f"- {key}: {', '.join(names)}" for key, names in by_label.items()]
    return "\n".join(lines) + "\n"


def build(ctx: Context) -> Section:
    """The header, and where the runs of committed results come from (``report.results_folder``)."""
    parts = [header(report_command(ctx.command, ctx.profile), ctx.profile, ctx.wanted, ctx.epochs, ctx.choices)]
    if ctx.committed:
        names = ", ".join(n for n in ctx.cfg["experiments"] if n in ctx.committed)
        parts.append(
            f"The runs of {names} are read from the committed results in `{ctx.cfg['results_folder']}/` "
            "(`report.results_folder`), not from MLflow.\n"
        )
    return Section(text="\n".join(parts))
