"""The first experiment of ``report.experiments`` (``train``: Tables 4 and 5), before the sections that extend it."""

from __future__ import annotations

from overproj_pipeline.reporting.sections import Context, Section
from overproj_pipeline.reporting.sections.experiments import experiment


def build(ctx: Context) -> Section | None:
    names = ctx.cfg["experiments"]
    return experiment(ctx, names[0]) if names else None
