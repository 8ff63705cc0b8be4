"""Regression of the reported metrics: the machine's numerical fingerprint, the metrics of a profile, and their
comparison with a committed baseline.

A run is bit-identical to itself on one machine, but the CPU kernels torch and numpy pick (AVX-512 or AVX2, MKL's
code path) change the last bits of every sum, and a few hundred epochs of training turn those bits into different
numbers. :func:`compare` therefore compares **exactly** when the baseline's :func:`fingerprint` equals this
machine's, and within each metric's tolerance (measured across seeds and CPU kernels) otherwise. A baseline made in
``portable`` numerics (:mod:`overproj_pipeline.core.numerics`, the ``ci`` profile's) is compared exactly on any
machine that also runs portable: counts (accuracies, epochs) equal, other floats within :data:`PORTABLE_RTOL`.
"""

from __future__ import annotations

import json
import math
import os
import platform
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

# what selects or alters the kernels, hence the numbers
NUMERIC_ENV = (
    "ATEN_CPU_CAPABILITY",
    "MKL_CBWR",
    "MKL_ENABLE_INSTRUCTIONS",
    "MKL_NUM_THREADS",
    "OMP_NUM_THREADS",
    "OPENBLAS_CORETYPE",
    "OPENBLAS_NUM_THREADS",
    "DNNL_MAX_CPU_ISA",
    "OVERPROJ_NUM_THREADS",
    "NPY_DISABLE_CPU_FEATURES",
)
CPU_FLAGS = (
    "sse4_2",
    "avx",
    "avx2",
    "fma",
    "f16c",
    "avx512f",
    "avx512dq",
    "avx512bw",
    "avx512vl",
    "avx512_vnni",
    "avx512_bf16",
    "avx512_fp16",
    "amx_tile",
    "amx_bf16",
    "amx_int8",
)
PORTABLE_RTOL = 1e-12  # relative: floats of two portable runs (the bound is 1e-9)
COUNT_KINDS = ("test_acc", "best_val_acc", "best_epoch", "mean_test_acc", "mean_best_val_acc", "value")
RUN_METRICS = ("test_acc", "test_ME", "test_MXE", "test_MME", "best_epoch", "best_val_acc")
MEAN_METRICS = ("test_acc", "test_ME", "best_val_acc")
NUMBER_COLUMNS = (
    "ours",
    "acc",
    "ME",
    "visible",
    "n_train",
    "n_val",
    "n_test",  # report table columns
    "ours_seed0",
    "ensemble",
    "recipe",
    "data_rich",
    "fitted_camera",
    "oracle",
    "acc_mean",
    "diff_mean",
    "test_acc",
    "data_rich_acc",
)  # and those of beyond's tables
TEXT_TABLES = ("conclusions", "table3")  # verdicts and presets: text cells


def _cpu_info() -> tuple[str, list[str]]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:  # not Linux
        return platform.processor(), []
    model = re.search(r"^model name\s*:\s*(.*)$", text, re.M)
    flags = re.search(r"^flags\s*:\s*(.*)$", text, re.M)
    present = set(flags.group(1).split()) if flags else set()
    return (model.group(1).strip() if model else platform.processor()), [f for f in CPU_FLAGS if f in present]


def _torch_libraries(config: str) -> dict[str, str]:
    mkl = re.search(r"Math Kernel Library Version (\S+)", config)
    dnnl = re.search(r"MKL-DNN (v\S+)", config)
    return {"mkl": mkl.group(1) if mkl else "none", "onednn": dnnl.group(1) if dnnl else "none"}


def fingerprint() -> dict:
    """What decides this machine's floating-point results: CPU model and kernel-selecting flags, the kernels
    torch chose, library versions, the variables that pin kernels or threads, and the training thread count."""
    import torch

    from overproj_pipeline.core import cpu, numerics

    model, flags = _cpu_info()
    blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
    return {
        "cpu_model": model,
        "machine": platform.machine(),
        "cpu_flags": flags,
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch": torch.__version__,
        **_torch_libraries(torch.__config__.show()),
        "numpy": np.__version__,
        "numpy_blas": f"{blas.get('name')} {blas.get('version')}",
        "python": platform.python_version(),
        "training_threads": cpu.training_threads(),
        "numerics": numerics.current(),
        "env": {k: os.environ[k] for k in NUMERIC_ENV if k in os.environ},
    }


def fingerprint_differences(baseline: dict, now: dict) -> list[str]:
    """``key: baseline -> now`` for every fingerprint entry that differs."""
    keys = sorted(set(baseline) | set(now))
    return [f"{k}: {baseline.get(k)!r} -> {now.get(k)!r}" for k in keys if baseline.get(k) != now.get(k)]


def collect_metrics(results: dict[str, pd.DataFrame], trials: pd.DataFrame | None = None) -> dict[str, float]:
    """``{experiment/run_name/metric: value}`` for every run of every results table, the mean of
    :data:`MEAN_METRICS` over each experiment's runs (``experiment/mean/metric``), and each sweep trial's value and
    sampled lr (``sweep/<study>/trial<n>/value``)."""
    metrics: dict[str, float] = {}
    for experiment, table in sorted(results.items()):
        for row in table.to_dict("records"):
            if row.get("status") != "ok":
                raise ValueError(f"{experiment}: run {row.get('run_name')} did not finish ({row.get('reason')})")
            for m in RUN_METRICS:
                metrics[f"{experiment}/{row['run_name']}/{m}"] = float(row[m])
        for m in MEAN_METRICS:
            metrics[f"{experiment}/mean/{m}"] = float(table[m].mean())
    if trials is not None:
        for row in trials.to_dict("records"):
            prefix = f"sweep/{row['study']}/trial{int(row['number'])}"
            metrics[f"{prefix}/value"] = float(row["value"])
            metrics[f"{prefix}/lr"] = float(row["param_lr"])
    return metrics


def kind(name: str) -> str:
    """The tolerance class of a metric: its last part, ``mean_`` before it for a mean (``mean_test_acc``)."""
    parts = name.split("/")
    return f"mean_{parts[-1]}" if parts[-2] == "mean" else parts[-1]


def deviations(baseline: dict[str, float], now: dict[str, float]) -> dict[str, dict]:
    """Per metric kind: how many metrics, how many moved, the largest and the root-mean-square move."""
    out: dict[str, dict] = {}
    for name in sorted(set(baseline) & set(now)):
        out.setdefault(kind(name), []).append(abs(now[name] - baseline[name]))
    return {
        k: {
            "n": len(v),
            "moved": int(np.count_nonzero(v)),
            "max": float(max(v)),
            "rms": float(np.sqrt(np.mean(np.square(v)))),
        }
        for k, v in out.items()
    }


@dataclass
class Difference:
    metric: str
    baseline: float | None
    now: float | None
    tolerance: float

    def row(self) -> list[str]:
        def fmt(v):
            return "missing" if v is None else f"{v:.6g}"

        return [self.metric, fmt(self.baseline), fmt(self.now), f"{self.tolerance:g}"]


def comparison_mode(baseline_fingerprint: dict, machine: dict) -> str:
    """``exact`` (same fingerprint), ``portable`` (both portable numerics, any machine) or ``tolerance`` (native
    runs on another machine)."""
    if not fingerprint_differences(baseline_fingerprint, machine):
        return "exact"
    if baseline_fingerprint.get("numerics") == machine.get("numerics") == "portable":
        return "portable"
    return "tolerance"


def _allowed(mode: str, name: str, old: float | None, tolerances: dict) -> float | None:
    if mode == "exact":
        return 0.0
    if mode == "portable":
        return 0.0 if kind(name) in COUNT_KINDS or old is None else PORTABLE_RTOL * abs(old)
    return tolerances.get(kind(name), 0.0)


def compare(baseline: dict, now: dict[str, float], machine: dict) -> tuple[str, list[Difference]]:
    """(mode, differences) in the :func:`comparison_mode`: ``exact`` requires every metric equal; ``portable``
    counts equal and other floats within :data:`PORTABLE_RTOL`; ``tolerance`` (native numerics on another machine)
    each metric within ``baseline["tolerances"][kind]`` (a kind whose tolerance is ``None`` is compared only in
    the other modes, one without an entry must be equal). A metric missing on either side is always a difference,
    and so is NaN where it is compared."""
    mode = comparison_mode(baseline["fingerprint"], machine)
    tolerances = baseline.get("tolerances", {})
    found = []
    for name in sorted(set(baseline["metrics"]) | set(now)):
        old, new = baseline["metrics"].get(name), now.get(name)
        tol = _allowed(mode, name, old, tolerances)
        if tol is None and old is not None and new is not None:
            continue
        tol = float(tol or 0.0)
        if old is None or new is None or math.isnan(new) or abs(new - old) > tol:
            found.append(Difference(name, old, new, tol))
    return mode, found


def table(differences: list[Difference]) -> str:
    """The differences as a plain-text table: metric, baseline, now, tolerance."""
    rows = [["metric", "baseline", "now", "tolerance"], *(d.row() for d in differences)]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows)


def write_baseline(path: Path, metrics: dict[str, float]) -> None:
    """Write ``metrics`` with this machine's fingerprint to ``path``, keeping its tolerances and their note."""
    old = json.loads(path.read_text()) if path.exists() else {}
    record = {
        "fingerprint": fingerprint(),
        "tolerances": old.get("tolerances", {}),
        "tolerances_measured": old.get("tolerances_measured", ""),
        "metrics": dict(sorted(metrics.items())),
    }
    path.write_text(json.dumps(record, indent=1) + "\n")


def read_baseline(path: Path) -> dict:
    """The baseline at ``path``, checked for its three parts."""
    record = json.loads(path.read_text())
    for key in ("fingerprint", "tolerances", "metrics"):
        if key not in record:
            raise ValueError(
                f"{path}: no {key!r} (expected fingerprint, tolerances and metrics; regenerate it with "
                "`python -m tests.regression.ci_profile --update`)"
            )
    return record


def expected_report_tables(parameters: dict) -> list[str]:
    """The tables the report of ``parameters`` must contain: Tables 1-3, the conclusions, each table of every
    experiment in ``report.experiments`` whose ``where`` selects runs of its grid (``<experiment>.<table>``) and,
    with ``report.beyond``, the beyond run's tables (``beyond.<table>``)."""
    from overproj_pipeline.core.experiment import run_specs, validate_experiment
    from overproj_pipeline.reporting.tables import NoMatchingRuns, select_runs

    known = list(parameters["simulate"]["sets"]) + list(parameters.get("annotation_sets") or [])
    names = ["table1", "table2", "table3", "conclusions"]
    for experiment in parameters["report"]["experiments"]:
        specs = run_specs(
            experiment,
            parameters[experiment],
            parameters["hyperparameters"],
            known,
            parameters.get("annotation_sets") or (),
        )
        for table, layout in validate_experiment(experiment, parameters[experiment]).tables.items():
            try:
                select_runs(specs, layout.where, table)
            except NoMatchingRuns:  # a narrowed grid: the report skips the table
                continue
            names.append(f"{experiment}.{table}")
    if parameters["report"].get("beyond", True) and "beyond_seeds" in parameters:  # the newest beyond run's tables
        transforms = {
            bool(t) for g in validate_experiment("beyond_seeds", parameters["beyond_seeds"]).grid for t in g.transform
        }
        names += [f"beyond.{t}" for t in ("limit", "seeds", "recipe", "data_rich", "baselines")]
        names += ["beyond.ct_paired"] if len(transforms) == 2 else []
    return names


def report_problems(tables: dict[str, pd.DataFrame], expected: list[str]) -> list[str]:
    """What is wrong with the report's tables: an expected table missing or empty, or an empty / NaN cell where a
    number is expected: a :data:`NUMBER_COLUMNS` cell (outside the :data:`TEXT_TABLES`) of a row that does not say
    why it has none (a ``note`` such as "CRI only", or Table 2's ``status``)."""
    problems = [f"table {name} is missing from the report" for name in expected if name not in tables]
    for name, frame in sorted(tables.items()):
        if frame.empty:
            problems.append(f"table {name} has no rows")
            continue
        if name in TEXT_TABLES:
            continue
        excused = pd.Series(False, index=frame.index)  # a row that says why it has no number of ours
        if "note" in frame.columns:
            excused |= frame["note"].fillna("").astype(str).str.strip() != ""
        if "status" in frame.columns:
            excused |= frame["status"] != "present"
        for column in [c for c in NUMBER_COLUMNS if c in frame.columns]:
            bad = pd.to_numeric(frame[column], errors="coerce").isna() & ~excused
            for i in frame.index[bad]:
                where = ", ".join(f"{c}={frame.at[i, c]}" for c in frame.columns[:3] if c != column)
                problems.append(f"table {name}: {column} is empty or NaN in row {i} ({where})")
    return problems
