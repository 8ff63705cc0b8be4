"""The report's sections: one module per section, each with ``build(context) -> Section | None``.

``report.sections`` (``conf/base/parameters_report.yml``) lists them in the report's order by module name; a section
returns its tables, figures and Markdown, or ``None`` where it has nothing to show (its switch is off). Adding a
section is a module here with a ``build`` function and its name in that list (docs/pipelines.md, "The report").
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.reporting import profiles


@dataclass
class Section:
    """A part of the report: its tables and figures (keys as in the report's folders) and its Markdown."""

    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    figures: dict[str, np.ndarray] = field(default_factory=dict)
    text: str = ""


@dataclass
class Context:
    """What every section reads: the parameters, the paper's values, the MLflow experiment, this report's profile
    and command, and the runs found for each experiment (``choices``; ``shown``: the experiments already placed)."""

    parameters: dict
    paper_tables: dict
    experiment_id: str
    profile: str
    command: str
    wanted: str
    epochs: int | None
    choices: dict[str, profiles.Choice]
    committed: dict[str, pd.DataFrame]
    used: str | None
    shown: list[str] = field(default_factory=list)

    @property
    def cfg(self) -> dict:
        return self.parameters["report"]

    @property
    def annotation_sets(self) -> list[str]:
        return list(self.parameters.get("annotation_sets") or [])

    @property
    def results(self) -> dict[str, pd.DataFrame]:
        return {name: c.results for name, c in self.choices.items()}

    @property
    def labels(self) -> dict[str, str]:
        """``{experiment: profile and epochs of its runs}`` of the experiments with runs."""
        return {name: c.label for name, c in self.choices.items() if not c.results.empty}


def names() -> list[str]:
    """Every section module here."""
    return sorted(m.name for m in pkgutil.iter_modules(__path__) if m.name != "common")


def build(name: str, context: Context) -> Section | None:
    """The section ``name`` (a module here) of the report; an unknown name is an error listing the known ones."""
    if name not in names():
        raise ConfigError(f"report.sections names {name!r}, which is no section; sections: {', '.join(names())}")
    return importlib.import_module(f"{__name__}.{name}").build(context)
