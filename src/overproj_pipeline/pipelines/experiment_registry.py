"""The experiments of the project, listed once (docs/experiments.md).

An experiment is a parameter block of ``conf/base/parameters_<pipeline>.yml`` (a grid plus table and figure layouts,
:class:`overproj_pipeline.core.experiment.ExperimentParams`) trained by the generic experiment pipeline
(:func:`overproj_pipeline.pipelines.generic_experiment.pipeline.experiment_pipeline`): its nodes are in the namespace
``<name>``, its datasets are ``<name>.run_specs`` ... ``<name>.figures`` and its MLflow child runs are tagged
``experiment=<name>``. Everything that lists experiments reads :data:`EXPERIMENTS`:

- the Kedro pipelines (``pipeline_registry.py``): a pipeline is its experiments, in order, plus the nodes of
  ``pipelines/<pipeline>/`` where that folder exists (``beyond``'s baselines and summary);
- ``report.experiments`` (``${experiments:report}`` in conf/base/parameters_report.yml, a resolver of settings.py);
- the fidelity export (``overproj_pipeline.tools.fidelity_results.EXPERIMENTS``: the experiments with ``paper``);
- the ``ci`` profile (tests/regression/ci_profile.py) and the tests.

Every experiment falls back to the top-level ``runner`` and ``dask`` parameters (conf/base/parameters.yml), so
``--env dask`` (conf/dask/parameters.yml: ``runner: dask``) covers every experiment listed here.

This module imports nothing of the project (settings.py reads it when Kedro starts).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RegisteredExperiment:
    """One experiment: its parameter block ``name``, the pipeline that trains it (default: a pipeline of its own,
    also called ``name``), whether the report shows its tables (``report``) and whether they are the paper's, with
    committed paper-fidelity results in results/paper_fidelity/ (``paper``), and whether the ci profile runs it
    (``ci``: the profile's regression baseline holds its metrics; a new experiment stays out of it until its
    metrics are added, docs/experiments.md)."""

    name: str
    pipeline: str | None = None
    report: bool = True
    paper: bool = False
    ci: bool = False  # whether the ci profile (tests/regression) runs it and reports it

    @property
    def pipeline_name(self) -> str:
        return self.pipeline or self.name


EXPERIMENTS: tuple[RegisteredExperiment, ...] = (
    RegisteredExperiment("train", paper=True, ci=True),  # Tables 4 and 5
    RegisteredExperiment("ablation_deviations", paper=True, ci=True),  # Table 6
    RegisteredExperiment("ablation_coord_transform", paper=True, ci=True),  # Table 7, Figures 12-15
    RegisteredExperiment("ablation_loss", paper=True, ci=True),  # Table 8
    RegisteredExperiment("ablation_regularization", paper=True, ci=True),  # Tables 9 and 10
    RegisteredExperiment("ablation_perceptron", paper=True, ci=True),  # Table 11
    # beyond the paper: the beyond pipeline's three experiments (its own section of the report, after Table 4)
    RegisteredExperiment("beyond_seeds", pipeline="beyond", report=False, ci=True),
    RegisteredExperiment("beyond_recipe", pipeline="beyond", report=False, ci=True),
    RegisteredExperiment("beyond_data_rich", pipeline="beyond", report=False, ci=True),
    # more seeds of the fidelity cells outside ±.03 (tools/fidelity_seeds.py writes its grid; not in the report)
    RegisteredExperiment("fidelity_seeds", report=False),
    # the sweep's best against the paper's presets (shown in the report's sweep section; not in the ci profile)
    RegisteredExperiment("sweep_vs_paper", report=False),
    # danger zones over every deviation mode (results/zones/; not in the report's tables nor the ci profile)
    RegisteredExperiment("zones_grid", report=False),
    # your own camera's annotation sets (docs/own_camera.md): apart from the paper's grids, not in the report
    RegisteredExperiment("own_camera", report=False),
)


def names() -> tuple[str, ...]:
    """Every experiment, in the order of :data:`EXPERIMENTS`."""
    return tuple(e.name for e in EXPERIMENTS)


def pipelines(ci_only: bool = False) -> dict[str, tuple[str, ...]]:
    """``{pipeline: the experiments it trains, in order}``, pipelines in the order of their first experiment
    (``ci_only``: the pipelines of the experiments the ci profile runs)."""
    out: dict[str, tuple[str, ...]] = {}
    for e in EXPERIMENTS:
        if ci_only and not e.ci:
            continue
        out[e.pipeline_name] = (*out.get(e.pipeline_name, ()), e.name)
    return out


def reported() -> tuple[str, ...]:
    """The experiments whose tables the report shows, in its order (``train`` first: beyond's section follows it)."""
    return tuple(e.name for e in EXPERIMENTS if e.report)


def ci_reported() -> tuple[str, ...]:
    """The experiments of the ci profile's report: those it reports and the profile runs."""
    return tuple(e.name for e in EXPERIMENTS if e.report and e.ci)


def paper() -> tuple[str, ...]:
    """The experiments of the paper's tables, exported to results/paper_fidelity/ (the fidelity export)."""
    return tuple(e.name for e in EXPERIMENTS if e.paper)


SELECTIONS = {"all": names, "report": reported, "ci_report": ci_reported, "paper": paper}


def resolve(selection: str = "all") -> list[str]:
    """The OmegaConf resolver ``${experiments:<selection>}`` (``all``, ``report``, ``ci_report`` or ``paper``): a list of names."""
    if selection not in SELECTIONS:
        raise ValueError(
            f"${{experiments:{selection}}}: unknown selection {selection!r}; one of {', '.join(SELECTIONS)}"
        )
    return list(SELECTIONS[selection]())
