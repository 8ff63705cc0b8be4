"""The presets a run grid uses: the paper's (Table 3, ``hyperparameters`` in the parameters) or the latest sweep's
best. The sweep (``tuning``) writes its best as data; reading it back needs no Optuna."""

from __future__ import annotations

from collections.abc import Collection, Mapping

from overproj_pipeline.core.config import ConfigError


def presets(
    source: str,
    paper: dict,
    sweep_versions: Mapping[str, object],
    sets: Collection[str] | None = None,
    annotation_sets: Collection[str] = (),
) -> tuple[dict, str]:
    """The presets a run grid uses, and where they come from: ``paper`` (Table 3) or ``sweep`` (the latest
    version of the sweep's best hyperparameters, ``{version: loader}`` as the catalog loads them).

    With the grid's ``sets``, the latest sweep made for them: on one of those sets or, for a grid of simulated sets
    only, on any simulated set (the paper swept on Set01 for every OSI set). So the sweep of an annotation set
    (``annotation_sets``) serves that set's grids only, and a newer one never replaces the paper's sweep elsewhere.
    The label names the version, the swept set and its budget (``sweep <version> on <set>, <n> trials of <e>
    epochs``): a quick sweep's values are marked as such wherever the label is shown."""
    if source == "paper":
        return paper, "paper"
    if source != "sweep":
        raise ConfigError(f"hyperparameter_source must be 'paper' or 'sweep', got {source!r}")
    if not sweep_versions:
        raise ConfigError(
            "hyperparameter_source is 'sweep' but no sweep has finished: run "
            "`kedro run --pipelines=sweep` first (or set hyperparameter_source: paper)"
        )
    swept_on = []
    for version in sorted(sweep_versions, reverse=True):
        loaded = sweep_versions[version]
        best = loaded() if callable(loaded) else loaded
        sweep = best.get("sweep") or {}
        swept, name = sweep.get("set"), version.split("/")[0]  # a versioned dataset's folder: <timestamp>/<file>
        if sets is None or _serves(swept, sets, annotation_sets):
            label = f"sweep {name}"
            if swept:
                label += f" on {swept}, {sweep.get('n_trials')} trials of {sweep.get('epochs')} epochs"
            return dict(best["hyperparameters"]), label
        swept_on.append(f"{name} on {swept}")
    wanted = ", ".join(sets)
    raise ConfigError(
        f"hyperparameter_source is 'sweep' but no sweep was made for {wanted}: the sweeps found are "
        f'{"; ".join(swept_on)}. Run `kedro run --pipelines=sweep --params "sweep.set=<one of {wanted}>"` first '
        "(with annotation_sets naming an annotation set), or set hyperparameter_source: paper"
    )


def _serves(swept: str | None, sets: Collection[str], annotation_sets: Collection[str]) -> bool:
    """Whether a sweep on ``swept`` (None: an older record that does not say) serves a grid of ``sets``."""
    if swept in sets:
        return True
    simulated_grid = not any(s in annotation_sets for s in sets)
    return simulated_grid and swept not in annotation_sets
