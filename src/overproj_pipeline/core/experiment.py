"""An experiment is data: a grid of run specs declared in YAML.

``grid`` is one mapping of axes (their Cartesian product) or a list of such mappings (the union of their products).
Each run takes its hyperparameters from the presets (paper Table 3; ``"<arch>/<loss>"`` before ``"<arch>"``),
then from the experiment's ``overrides``.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Callable, Collection
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import pandas as pd
from pydantic import AfterValidator, Field, create_model, model_validator
from pydantic_core import PydanticCustomError

from overproj_pipeline.core import metrics as metric_registry
from overproj_pipeline.core.config import ConfigError, Float, Int, Mode, Seed, Strict, validate
from overproj_pipeline.core.models import ARCHITECTURES
from overproj_pipeline.core.training.schedules import SCHEDULERS

Arch = Literal[tuple(ARCHITECTURES)]  # type: ignore[valid-type]
Loss = Literal["mse", "mhoe"]
Scheduler = Literal[tuple(SCHEDULERS)]  # type: ignore[valid-type]


def _one_of(known: Callable[[], tuple[str, ...]]):
    """A metric name among ``known()``, read from the metric registry when a layout is checked."""

    def check(name: str) -> str:
        if name not in known():
            raise ValueError(f"must be one of {', '.join(map(repr, known()))}")
        return name

    return Annotated[str, AfterValidator(check)]


MetricName = _one_of(metric_registry.score_names)
FigureMetric = _one_of(metric_registry.figure_metrics)


class Augment(Strict):
    """``augment`` of an experiment: add ``samples`` synthetic pairs to each training split (0: none)."""

    method: str = "fitted_camera"
    samples: Annotated[Int, Field(ge=1, le=1_000_000)] = 20000
    seed: Seed = 0
    jitter: Annotated[Float, Field(gt=0, le=5)] = 1.0  # the pose jitter, in Silverman bandwidths


BatchSize = Annotated[Int, Field(ge=1, le=65536)]
LearningRate = Annotated[Float, Field(gt=0, le=1)]
Epsilon = Annotated[Float, Field(gt=0, le=1e-2)]
WeightDecay = Annotated[Float, Field(ge=0, le=1)]


# The one definition of the hyperparameter fields: a preset needs all of them, an override may set any.
HYPERPARAMETER_TYPES = {
    "batch_size": BatchSize,
    "lr": LearningRate,
    "scheduler": Scheduler,
    "eps": Epsilon,
    "weight_decay": WeightDecay,
}
Hyperparameters = create_model(
    "Hyperparameters",
    __base__=Strict,
    __module__=__name__,
    **{name: (kind, ...) for name, kind in HYPERPARAMETER_TYPES.items()},
)
Overrides = create_model(
    "Overrides",
    __base__=Strict,
    __module__=__name__,
    **{name: (kind | None, None) for name, kind in HYPERPARAMETER_TYPES.items()},
)


@dataclass(frozen=True)
class Axis:
    """One axis of a run grid: its value type and default (``...``: required), whether runs of one stack must share
    it (``stack``), and how it reads in a run name (``label(value)``, "" for nothing). Every axis is an MLflow tag
    and param of its child run and a column of the run specs and results."""

    name: str
    kind: Any
    default: Any
    stack: bool
    label: Callable[[Any], str]


# The one definition of the run axes, in the order of the grid's Cartesian product (and the run specs' columns).
AXES: tuple[Axis, ...] = (
    Axis("set", str, ..., False, str),
    Axis("mode", Mode, "both_dev", False, str),
    Axis("arch", Arch, ..., True, str),
    Axis("transform", bool, True, False, lambda v: "" if v else "noCT"),
    Axis("loss", Loss, "mse", True, lambda v: "" if v == "mse" else str(v)),
    Axis("batch_norm", bool, False, True, lambda v: "bn" if v else ""),
    Axis("dropout", Annotated[Float, Field(ge=0, lt=1)], 0.0, True, lambda v: f"do{v:g}" if v else ""),
    Axis("seed", Seed, 0, False, lambda v: f"s{v}"),
)
AXIS_NAMES = [a.name for a in AXES]
NAME_ORDER = ["arch", "set", "mode", "transform", "loss", "batch_norm", "dropout", "seed"]  # the UI truncates names
# What an annotation set's runs have for mode (no deviation modes; their names leave it out).
MODE_DEFAULT = next(a.default for a in AXES if a.name == "mode")
# The one definition of which hyperparameters the runs of one stack share (the trainer steps them together; the
# others, lr, eps and weight decay, are per run): the grid's stacks (STACK_KEYS) and the sweep's trial groups.
STACKED_HYPERPARAMETERS = ("batch_size", "scheduler")
# What the runs of one stack share: the stacked axes, those hyperparameters and the epochs.
STACK_KEYS = [a.name for a in AXES if a.stack] + list(STACKED_HYPERPARAMETERS) + ["epochs"]
# A child run's params: the axes, every hyperparameter and the epochs; its tags: the experiment and the axes.
PARAM_FIELDS = AXIS_NAMES + list(HYPERPARAMETER_TYPES) + ["epochs"]
TAG_FIELDS = ["experiment"] + AXIS_NAMES

Axes = create_model(
    "Axes",
    __base__=Strict,
    __module__=__name__,
    **{a.name: (Annotated[list[a.kind], Field(min_length=1)], ... if a.default is ... else [a.default]) for a in AXES},
)


def run_name(spec, annotated: bool = False) -> str:
    """``<arch>-<set>-<mode>[-noCT][-<loss>][-bn][-do<p>]-s<seed>`` from a spec row (mapping or named tuple); for
    a set of annotations (``annotated``), which has no deviation modes, without ``-<mode>``."""
    get = spec.get if isinstance(spec, dict) else lambda k: getattr(spec, k)
    labels = {a.name: a.label for a in AXES}
    names = [n for n in NAME_ORDER if not (annotated and n == "mode")]
    return "-".join(part for part in (labels[n](get(n)) for n in names) if part)


class TableLayout(Strict):
    """A report table: which runs (``where``), laid out as rows x columns, beside a paper table.

    ``paper`` is a dotted path into paper_tables.json (``table7_without_ct.both_dev``, read as
    ``<path>.{row}.{col}``) or a template naming axes (``table8_loss_M_on_CRI.{set}.{loss}_w_CT``), with
    ``paper_names`` mapping an axis's values to the paper's keys (``{loss: {mse: MSE, mhoe: MHOE}}``). Axes other
    than the row and the column must have one value in the selected runs unless listed in ``average`` (seeds by
    default).
    """

    kind: Literal["grid", "best_arch", "sweep_vs_paper"]
    title: str
    paper: str | None = None
    paper_names: dict[str, dict[Any, str]] = {}
    where: dict[str, Any] = {}
    average: list[str] = ["seed"]
    row: str = "set"
    col: str = "arch"
    metrics: list[MetricName] = Field(default_factory=lambda: list(metric_registry.default_metrics()))

    @model_validator(mode="after")
    def _known_axes(self):
        axes = list(Axes.model_fields)
        placeholders = re.findall(r"\{(\w*)\}", self.paper or "")
        for field, names in (
            ("row", [self.row]),
            ("col", [self.col]),
            ("where", list(self.where)),
            ("average", self.average),
            ("paper", placeholders),
            ("paper_names", self.paper_names),
        ):
            unknown = [n for n in names if n not in axes]
            if unknown:
                raise ValueError(f"{field} names unknown axis {unknown}; axes: {', '.join(axes)}")
        return self


PairAxis = Literal[tuple(a.name for a in AXES if a.name != "transform")]  # type: ignore[valid-type]


class FigureLayout(Strict):
    """A figure: box plots of the test ``metric`` with CT minus without CT, over pairs of the runs ``where``
    selects (same axes but the transform, same epochs), one box for all pairs or one per value of ``by``."""

    kind: Literal["ct_difference"]
    title: str
    by: PairAxis | None = None
    metric: FigureMetric = "acc"
    where: dict[str, Any] = {}

    @model_validator(mode="after")
    def _known_axes(self):
        unknown = [n for n in self.where if n not in AXIS_NAMES]
        if unknown:
            raise PydanticCustomError(
                "at_key",
                "names unknown axis {unknown}; axes: {axes}",
                {"key": "where", "unknown": unknown, "axes": ", ".join(AXIS_NAMES)},
            )
        return self


class DaskSettings(Strict):
    """Where ``runner: dask`` trains the stacks: the cluster at ``scheduler_address`` (e.g. ``tcp://host:8786``),
    else a LocalCluster of ``workers`` single-threaded worker processes (default one per core). ``retries``: how
    often a task that raised is tried again (Dask reschedules the task of a lost worker by itself)."""

    scheduler_address: Annotated[str, Field(min_length=1, pattern=r"^\S+$")] | None = None
    workers: Annotated[Int, Field(ge=1)] | None = None
    retries: Annotated[Int, Field(ge=0, le=10)] = 2
    tls: dict[str, Any] | None = None  # {ca_file, cert, key}: checked by framework.distributed.tls_files


class ExperimentParams(Strict):
    epochs: Annotated[Int, Field(ge=1, le=100000)]
    training_split: Literal["train", "train+unused"] = "train"
    augment: Augment | None = None  # synthetic training pairs from a camera fitted to the labels (the recipe)
    max_stack: Annotated[Int, Field(ge=1)] = 64
    progress: bool = True
    grid: Annotated[list[Axes], Field(min_length=1)]
    overrides: Overrides = Overrides()
    history_stride: Annotated[Int, Field(ge=1)] = 10
    reuse: bool = True
    runner: Literal["local", "dask"] = "local"  # how stacks run: here, or as tasks on Dask distributed
    dask: DaskSettings = DaskSettings()
    tables: dict[str, TableLayout] = {}
    champions: bool = False  # register each set's best run (by validation accuracy) with its zones as `champion`
    figures: dict[str, FigureLayout] = {}
    # Train the grid with each of these presets, side by side (paper: Table 3; sweep: the latest sweep's best); a
    # sweep row's run name ends in -sweep and its `hyperparameters` column says which. None: the project's
    # hyperparameter_source only.
    presets: Annotated[list[Literal["paper", "sweep"]], Field(min_length=1)] | None = None


def validate_experiment(name: str, experiment: dict) -> ExperimentParams:
    """Validate an experiment block; a single ``grid`` mapping is the one-element list of grids."""
    data = dict(experiment or {})
    _check_not_empty(name, data.get("grid"))
    single = isinstance(data.get("grid"), dict)
    if single:
        data["grid"] = [data["grid"]]
    try:
        return validate(ExperimentParams, data, name)
    except ConfigError as err:
        if not single:
            raise
        raise ConfigError(str(err).replace(f"{name}.grid.0.", f"{name}.grid.")) from None


def _check_not_empty(name: str, grid) -> None:
    """An empty grid, or an axis that lists no values, would run nothing: say which key and what to do."""
    if grid is None:
        return  # reported as missing by the schema
    if grid == {} or grid == []:
        raise ConfigError(
            f"{name}.grid is empty ({grid!r}): give it axes, e.g. {{set: [Set01], arch: [M]}}, "
            "or a list of such mappings"
        )
    for g, axes in enumerate(grid) if isinstance(grid, list) else [(None, grid)]:
        where = f"{name}.grid" + ("" if g is None else f".{g}")
        if axes == {}:
            raise ConfigError(f"{where} is empty ({{}}): give it axes, e.g. {{set: [Set01], arch: [M]}}")
        for axis, values in axes.items() if isinstance(axes, dict) else []:
            if values == []:
                field = Axes.model_fields.get(axis)
                has_default = field is not None and not field.is_required()
                default = f", or remove it to use the default {field.default}" if has_default else ""
                raise ConfigError(
                    f"{where}.{axis} is an empty list, so the grid has no runs: list at least one value{default}"
                )


def preset(presets: dict[str, Hyperparameters], arch: str, loss: str) -> Hyperparameters:
    """The hyperparameters of an architecture trained with a loss."""
    return presets.get(f"{arch}/{loss}") or presets[arch]


def run_specs(
    name: str, experiment: dict, presets: dict, known_sets: list[str], annotation_sets: Collection[str] = ()
) -> pd.DataFrame:
    """Validate an experiment and expand its grid into one row per run (errors name the YAML path). The sets of
    ``annotation_sets`` (of ``known_sets``) are annotated boxes, not simulated: they have no deviation modes, so their
    runs keep the mode axis's default (its value in the run key) and their names leave it out."""
    exp = validate_experiment(name, experiment)
    hps = {key: validate(Hyperparameters, value, f"hyperparameters.{key}") for key, value in (presets or {}).items()}
    rows = []
    for g, axes in enumerate(exp.grid):
        where = f"{name}.grid" + (f".{g}" if isinstance(experiment.get("grid"), list) else "")
        for i, s in enumerate(axes.set):
            if s not in known_sets:
                raise ConfigError(f"{where}.set.{i} names unknown set {s!r}; known: {', '.join(known_sets)}")
        for arch in axes.arch:
            for loss in axes.loss:
                if f"{arch}/{loss}" not in hps and arch not in hps:
                    raise ConfigError(
                        f"{where}.arch: no hyperparameters for {arch!r} "
                        f"(add hyperparameters.{arch} or hyperparameters.{arch}/{loss})"
                    )
        fields = axes.model_dump()
        annotated = [s for s in axes.set if s in annotation_sets]
        if annotated and fields["mode"] != [MODE_DEFAULT]:
            raise ConfigError(
                f"{where}.mode is {fields['mode']}, but {', '.join(annotated)} "
                f"{'is an annotation set' if len(annotated) == 1 else 'are annotation sets'}, which "
                f"{'has' if len(annotated) == 1 else 'have'} no deviation modes: remove mode from this grid (or give "
                f"the annotation sets a grid entry of their own without it)"
            )
        for combo in itertools.product(*fields.values()):
            spec = dict(zip(fields, combo))
            hp = preset(hps, spec["arch"], spec["loss"]).model_dump()
            hp.update({k: v for k, v in exp.overrides.model_dump().items() if v is not None})
            rows.append({"experiment": name, **spec, **hp, "epochs": exp.epochs})
    specs = pd.DataFrame(rows).drop_duplicates(ignore_index=True)
    specs.insert(0, "run_name", [run_name(r, r.set in annotation_sets) for r in specs.itertuples()])
    return specs


def stacks(specs: pd.DataFrame, max_stack: int) -> list[pd.DataFrame]:
    """Groups of runs that can train together (same architecture, batch size, scheduler, loss, BN, dropout)."""
    groups = []
    for _, group in specs.groupby(STACK_KEYS, sort=False):
        groups += [group.iloc[i : i + max_stack] for i in range(0, len(group), max_stack)]
    return groups
