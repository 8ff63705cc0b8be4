"""Nodes shared by every experiment pipeline (``train`` and the ablations): thin wrappers around
:mod:`overproj_pipeline.core.runs`, :mod:`overproj_pipeline.core.zones`, :mod:`overproj_pipeline.reporting.tables` and
:mod:`overproj_pipeline.reporting.figures`."""

from __future__ import annotations

import logging
from collections.abc import Mapping

import pandas as pd

from overproj_pipeline import serving
from overproj_pipeline.core import evaluation, inputs, runs, zones
from overproj_pipeline.core.config import Camera, ConfigError, Simulate, known_sets, validate
from overproj_pipeline.core.experiment import DaskSettings, run_specs, validate_experiment
from overproj_pipeline.core.presets import presets as presets_of
from overproj_pipeline.fitting import synthetic
from overproj_pipeline.framework import distributed
from overproj_pipeline.reporting.layouts import make_figures, make_tables  # noqa: F401  (the table and figure nodes)
from overproj_pipeline.tracking.mlflow_tracker import MlflowTracker

log = logging.getLogger(__name__)


def build_run_specs(
    name: str,
    experiment: dict,
    hyperparameters: dict,
    simulate: dict,
    annotation_sets: list[str] | None,
    hyperparameter_source: str = "paper",
    sweep_best: Mapping | None = None,
) -> pd.DataFrame:
    """One row per run of the experiment grid (validated; errors name the YAML path), with the presets of
    ``hyperparameter_source``: ``paper`` (Table 3, ``hyperparameters``) or ``sweep`` (the latest sweep's best).
    An experiment with ``presets: [paper, sweep]`` gets the grid once per source, side by side (column
    ``hyperparameters``; a sweep run's name ends in ``-sweep``)."""
    exp = validate_experiment(name, experiment)
    if exp.presets:
        parts, single = [], {**experiment, "presets": None}
        for source in exp.presets:
            specs = build_run_specs(name, single, hyperparameters, simulate, annotation_sets, source, sweep_best)
            specs = specs.drop(columns="presets", errors="ignore")  # the column `hyperparameters` says which
            specs.insert(1, "hyperparameters", source)
            if source != "paper":
                specs["run_name"] = specs["run_name"] + f"-{source}"
            parts.append(specs)
        return pd.concat(parts, ignore_index=True)
    grid_sets = sorted({s for axes in exp.grid for s in axes.set})
    presets, source = presets_of(
        hyperparameter_source, hyperparameters, sweep_best or {}, grid_sets, annotation_sets or ()
    )
    if source != "paper":
        log.info("%s: hyperparameters from %s (%s)", name, source, ", ".join(presets))
    try:
        specs = run_specs(name, experiment, presets, known_sets(simulate, annotation_sets), annotation_sets or ())
        if source != "paper" and hyperparameter_source != "paper" and not exp.presets:
            specs["presets"] = source  # which sweep's values, its set and budget: shown in the tables' titles
        return specs
    except ConfigError as err:
        if source == "paper":
            raise
        raise ConfigError(
            f"{err}\nhyperparameter_source is 'sweep': {source} has studies {', '.join(presets)}; "
            "add the missing one to sweep.studies and run `kedro run --pipelines=sweep`"
        ) from None


def preprocess(
    name: str,
    specs: pd.DataFrame,
    experiment: dict,
    simulate: dict,
    annotation_sets: list[str] | None,
    simulated_sets: Mapping,
    annotations: Mapping,
) -> dict[str, dict]:
    """The model inputs of every (set, mode, transform) of the grid, from the simulated or annotation sets.

    A simulated set's camera.json must hold the camera of ``simulate.sets.<set>.camera``.
    """
    exp = validate_experiment(name, experiment)
    annotated = set(annotation_sets or [])

    def load(set_name: str, mode: str) -> dict:
        if set_name not in annotated:
            return simulated_sets[f"{set_name}/{mode}"]()
        data = annotations[set_name]()
        if data["camera"] is not None:  # an annotation set's own camera.json
            data["camera"] = validate(Camera, data["camera"], f"{data['source']}/camera.json").model_dump()
        return data

    cfg = validate(Simulate, simulate, "simulate")
    cameras = {s: c.camera.model_dump() for s, c in cfg.sets.items() if s not in annotated}
    augment = (lambda data, name: synthetic.augmented(data, exp.augment, name)) if exp.augment else None
    return inputs.preprocess(specs, load, exp.training_split, cameras, augment)


RUNNERS = ("local", "dask")


def effective_experiment(experiment: dict, runner: str = "local", dask: Mapping | None = None) -> dict:
    """The experiment block with the project's ``runner`` and ``dask`` parameters (conf/base/parameters.yml; ``--env
    dask`` sets ``runner: dask``) where the block does not set them itself: ``<experiment>.runner`` wins, and each
    key of ``<experiment>.dask`` wins over the same key of ``dask``."""
    if runner not in RUNNERS:
        raise ConfigError(f"runner must be one of {', '.join(map(repr, RUNNERS))}, got {runner!r}")
    validate(DaskSettings, dict(dask or {}), "dask")
    block = dict(experiment or {})
    block.setdefault("runner", runner)
    block["dask"] = {**(dask or {}), **(block.get("dask") or {})}
    return block


def train(
    name: str,
    specs: pd.DataFrame,
    model_inputs: Mapping,
    experiment: dict,
    reuse: bool = True,
    runner: str = "local",
    dask: Mapping | None = None,
) -> dict:
    """Train the runs that need training (stacked; here, or on Dask with ``runner: dask``: the experiment's own
    setting, else the project's ``runner``), reuse the others; one checkpoint per run name."""
    exp = validate_experiment(name, effective_experiment(experiment, runner, dask))
    return runs.train(
        specs,
        model_inputs,
        MlflowTracker(),
        exp.training_split,
        exp.max_stack,
        exp.progress,
        exp.history_stride,
        reuse=bool(reuse) and exp.reuse,
        stack_runner=distributed.stack_runner(exp.runner, exp.dask),
    )


def evaluate(
    name: str, specs: pd.DataFrame, model_inputs: Mapping, checkpoints: Mapping, experiment: dict
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per-sample test predictions and the results table; test metrics go to each run's MLflow child run."""
    exp = validate_experiment(name, experiment)
    return evaluation.evaluate(
        specs,
        model_inputs,
        checkpoints,
        MlflowTracker(),
        exp.training_split,
        produced_by=f"`kedro run --pipelines={name}`",
    )


def calibrate_zones(
    specs: pd.DataFrame, results: pd.DataFrame, model_inputs: Mapping, checkpoints: Mapping, settings: dict
) -> dict:
    """``{run name: zone calibration}`` of every run that evaluate scored (``status`` ok in ``results``), from its
    validation split only (``zones``)."""
    cfg = validate(zones.ZoneSettings, dict(settings or {}), "zones")
    scored = set(results.loc[results["status"] == "ok", "run_name"])
    return zones.calibrate_runs(specs[specs["run_name"].isin(scored)], model_inputs, checkpoints, cfg.levels, cfg.bins)


def measure_zones(
    specs: pd.DataFrame, calibration: Mapping, predictions: pd.DataFrame, model_inputs: Mapping, settings: dict
) -> pd.DataFrame:
    """Coverage, radii and the alarm rule of every calibrated run on its test predictions, one row per level."""
    cfg = validate(zones.ZoneSettings, dict(settings or {}), "zones")
    return zones.evaluate_runs(specs, calibration, predictions, model_inputs, cfg.alarm.model_dump())


def register_champions(
    name: str,
    results: pd.DataFrame,
    calibration: Mapping,
    checkpoints: Mapping,
    predictions: pd.DataFrame,
    experiment: dict,
) -> dict:
    """With ``<experiment>.champions: true``: each set's best run, logged with its zones and registered as
    ``overproj-<set>@champion``; ``{set: {name, version, run_id, uri}}`` (empty without it)."""
    if not validate_experiment(name, experiment).champions:
        return {}
    out = {}
    for set_name, run_name in zones.champions(results).items():
        row = results[results["run_name"] == run_name].iloc[0]
        ckpt = checkpoints[run_name]() if callable(checkpoints[run_name]) else checkpoints[run_name]
        model = evaluation.model_from_weights(ckpt["settings"], ckpt["state_dict"])
        example = predictions[predictions["run_name"] == run_name].head(5)
        cal = zones.served_calibration(calibration[run_name])
        out[set_name] = {
            "run_name": run_name,
            **serving.register_champion(str(row["model_run_id"]), model, ckpt["settings"], example, cal, set_name),
        }
        log.info("%s: %s registered as %s", name, run_name, out[set_name]["uri"])
    return out
