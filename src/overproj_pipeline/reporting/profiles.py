"""Which profile's runs the report shows for a grid, and how it names them.

A profile is the Kedro env a run was trained under (``conf/quick`` for ``--env quick``; ``base`` without
``--env``), read from its parent run (:func:`overproj_pipeline.tracking.store.profile_of`), together with the
epochs it was trained for. The report matches a grid's runs on their axes (and presets) but not their epochs
(:func:`~overproj_pipeline.tracking.store.profiles_for_specs`), so it finds the runs of every profile; then
``report.profile`` picks one per experiment:

* ``auto`` (the default): this report's own profile (its ``--env``) where it has runs of the grid, at the grid's
  epochs where it has them; else the profile with the most runs of the grid (the newest of equals);
* an env name (``base``, ``quick``, ``ci`` ...): that profile's runs.

``report.epochs`` (default ``null``) keeps only the runs of those epochs. Every table title, figure caption and the
report's header name the profile and epochs of the runs they show (:func:`label`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import pandas as pd

from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.tracking.store import BASE_PROFILE, active_run_context

AUTO = "auto"


def options(report: dict) -> tuple[str, int | None]:
    """(``report.profile``, ``report.epochs``) checked: ``auto`` (the default) or an env name, and ``None`` (the
    default: any epochs) or a whole number."""
    profile, epochs = report.get("profile") or AUTO, report.get("epochs")
    if not isinstance(profile, str) or not profile.strip() or any(c.isspace() for c in profile):
        raise ConfigError(f"report.profile must be {AUTO} or the name of an env (base, quick, ci ...), got {profile!r}")
    if epochs is not None and (isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1):
        raise ConfigError(f"report.epochs must be null (any) or a whole number of epochs, got {epochs!r}")
    return profile, epochs


def label(profile: str, epochs=None, committed: bool = False) -> str:
    """``quick profile, 500 epochs``; ``committed results (<folder>), 5000 epochs`` for committed results."""
    name = f"committed results ({profile})" if committed else f"{profile} profile"
    return name if epochs is None or epochs != epochs else f"{name}, {int(epochs)} epochs"


def run_label(results: pd.DataFrame) -> str:
    """The profile of the active ``kedro run`` (none outside MLflow) and the epochs of ``results`` (where they have
    one value): ``quick profile, 500 epochs``, ``500 epochs``, or ""."""
    try:
        import mlflow

        profile = active_run_context()[0] if mlflow.active_run() is not None else None
    except Exception:  # noqa: BLE001 - no MLflow or no store: the epochs alone
        profile = None
    values = results["epochs"].dropna().unique() if "epochs" in results.columns else []
    epochs = int(values[0]) if len(values) == 1 else None
    if profile is None:
        return "" if epochs is None else f"{epochs} epochs"
    return label(profile, epochs)


def env_option(profile: str) -> str:
    """The ``--env`` option that selects ``profile`` (none for ``base``)."""
    return "" if profile == BASE_PROFILE else f" --env {profile}"


@dataclass
class Choice:
    """The runs of one experiment's grid the report shows: ``results`` and ``missing`` specs of ``profile`` at
    ``epochs``, why that profile (``why``), and the other profiles' runs found (``others``: ``(label, found)``)."""

    profile: str
    epochs: int | None
    results: pd.DataFrame
    missing: pd.DataFrame
    why: str
    command: str = ""  # the kedro_command of the newest parent run of the runs shown
    committed: bool = False
    others: list[tuple[str, int]] = field(default_factory=list)

    @property
    def label(self) -> str:
        return label(self.profile, self.epochs, self.committed)


def choose(
    found: list[dict],
    specs: pd.DataFrame,
    wanted: str | None,
    requested: str,
    epochs: int | None = None,
    committed: bool = False,
) -> Choice:
    """The profile's runs to show, from ``found`` (:func:`~overproj_pipeline.tracking.store.profiles_for_specs`,
    most specs first). ``wanted``: ``report.profile`` (``auto`` or an env); ``requested``: this report's profile;
    ``epochs``: ``report.epochs`` (``None``: any). Without any run of the wanted profile, no results and every spec
    missing at the grid's epochs."""
    wanted = wanted or AUTO
    spec_epochs = int(specs["epochs"].iloc[0]) if len(specs) else None
    found = [f for f in found if epochs is None or f["epochs"] == epochs]
    if committed:
        pool, why = found, "`report.results_folder`"
    elif wanted == AUTO:
        own = [f for f in found if f["profile"] == requested]
        pool = own or found
        why = (
            "this report's profile"
            if own or not found
            else f"`report.profile: auto`: this report's {requested} profile has no runs of the grid, this one the most"
        )
    else:
        pool, why = [f for f in found if f["profile"] == wanted], f"`report.profile: {wanted}`"
    if not pool:
        profile = requested if wanted == AUTO else wanted
        at = epochs if epochs is not None else spec_epochs if profile == requested else None
        missing = specs if at is None else specs.assign(epochs=at)
        return Choice(
            profile,
            at,
            pd.DataFrame(),
            missing,
            why,
            committed=committed,
            others=[(label(f["profile"], f["epochs"], committed), len(f["results"])) for f in found],
        )
    best = max(
        pool, key=lambda f: (f["profile"] == requested and f["epochs"] == spec_epochs, len(f["results"]), f["newest"])
    )
    others = [(label(f["profile"], f["epochs"], committed), len(f["results"])) for f in found if f is not best]
    return Choice(
        best["profile"], best["epochs"], best["results"], best["missing"], why, best["command"], committed, others
    )


def train_command(name: str, choice: Choice, requested: str, spec_epochs: int | None) -> str:
    """The command that trains the missing runs of ``choice``: ``kedro run --pipelines=<name>`` with the profile's
    ``--env``, and ``--params <name>.epochs=<n>`` where its epochs are not this report's grid's."""
    command = f"kedro run --pipelines={name}"
    if choice.committed:
        return command
    command += env_option(choice.profile)
    if choice.profile == requested and choice.epochs is not None and choice.epochs != spec_epochs:
        command += f" --params {name}.epochs={choice.epochs}"
    return command
