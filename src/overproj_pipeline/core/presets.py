"""The presets a run grid uses: the paper's (Table 3, ``hyperparameters`` in the parameters) or the latest sweep's
best. The sweep (``tuning``) writes its best as data; reading it back needs no Optuna."""

from __future__ import annotations

from collections.abc import Mapping

from overproj_pipeline.core.config import ConfigError


def presets(source: str, paper: dict, sweep_versions: Mapping[str, object]) -> tuple[dict, str]:
    """The presets a run grid uses, and where they come from: ``paper`` (Table 3) or ``sweep`` (the latest
    version of the sweep's best hyperparameters, ``{version: loader}`` as the catalog loads them)."""
    if source == "paper":
        return paper, "paper"
    if source != "sweep":
        raise ConfigError(f"hyperparameter_source must be 'paper' or 'sweep', got {source!r}")
    if not sweep_versions:
        raise ConfigError(
            "hyperparameter_source is 'sweep' but no sweep has finished: run "
            "`kedro run --pipelines=sweep` first (or set hyperparameter_source: paper)"
        )
    version = max(sweep_versions)
    loaded = sweep_versions[version]
    best = loaded() if callable(loaded) else loaded
    return dict(best["hyperparameters"]), f"sweep {version.split('/')[0]}"
