"""The ``ci`` profile (``conf/ci``): every pipeline in order, in-process, in a copy of the project.

``python -m tests.regression.ci_profile --update`` runs it and rewrites ``tests/regression/baseline_metrics.json``
(review its diff); ``--seed N --out F`` (or ``ATEN_CPU_CAPABILITY=avx2 ... --out F``) runs it under another seed or
other CPU kernels, and ``--measure F...`` prints how far each kind of metric moved from the baseline.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

# the ci env's numerics (conf/ci), applied when the package loads: before numpy (pandas) and torch load
os.environ.setdefault("OVERPROJ_NUMERICS", "portable")

import overproj_pipeline  # noqa: E402, F401

# isort: split
import pandas as pd  # noqa: E402

from overproj_pipeline.pipelines import experiment_registry as registry  # noqa: E402
from overproj_pipeline.tools import regression  # noqa: E402
from tests.helpers import ROOT  # noqa: E402

BASELINE = ROOT / "tests/regression/baseline_metrics.json"
ENV = "ci"
# simulate and sweep first, every pipeline of the experiment registry (train, the ablations, beyond), the report last
PIPELINES = ("simulate", "sweep", *registry.pipelines(ci_only=True), "report")


SIMULATED = Path("data/01_raw/OverheadSimIntenseye")  # what the profile's simulate writes (the catalog's path)


def copy_project(folder: Path, simulated: Path | None = None, store: Path | None = None) -> Path:
    """conf/ (without local/), pyproject.toml and the paper's tables in ``folder``, with its own MLflow store (a copy
    of the empty ``store``, where given: making and migrating one costs seconds); with ``simulated`` (another copy of
    the project), that copy's simulated sets as well, so that the profile's later pipelines run without simulating
    again (the sets are the same bits in any numerics: core/portable.py)."""
    shutil.copytree(ROOT / "conf", folder / "conf", ignore=shutil.ignore_patterns("local"))
    (folder / "conf/local").mkdir()
    (folder / "conf/local/mlflow.yml").write_text(f"server:\n  mlflow_tracking_uri: sqlite:///{folder / 'mlflow.db'}\n")
    shutil.copy(ROOT / "pyproject.toml", folder / "pyproject.toml")
    (folder / "data/01_raw").mkdir(parents=True)
    shutil.copy(ROOT / "data/01_raw/paper_tables.json", folder / "data/01_raw/paper_tables.json")
    if simulated is not None:
        shutil.copytree(simulated / SIMULATED, folder / SIMULATED)
    if store is not None:
        shutil.copy(store, folder / "mlflow.db")
    return folder


def run_profile(project: Path, params: dict | None = None, pipelines=PIPELINES) -> dict[str, float]:
    """Run ``pipelines`` of the ci env in ``project`` (the working folder) and return their metrics."""
    from tests.helpers.pipelines import run

    cwd = os.getcwd()
    os.chdir(project)
    try:
        for name in pipelines:
            run(project, name, params, env=ENV)
    finally:
        os.chdir(cwd)
    return collect(project)


def collect(project: Path) -> dict[str, float]:
    """Every metric the profile wrote: each experiment's results.csv, the sweep's trials.csv, and beyond's baselines
    and ensembles (``beyond_baselines/<run>/test_acc``, ``beyond_recipe_ensemble/<set>/test_acc``, ...)."""
    results = {p.parent.name: pd.read_csv(p) for p in sorted((project / "data/07_model_output").glob("*/results.csv"))}
    trials = project / "data/07_model_output/sweep/trials.csv"
    metrics = regression.collect_metrics(results, pd.read_csv(trials) if trials.exists() else None)
    scores = {m: m for m in ("test_acc", "test_ME", "test_MXE")}
    beyond = {  # name -> (file, the row's key column, {metric: column})
        "beyond_baselines": ("data/07_model_output/beyond/baseline_results.csv", "run_name", scores),
        "beyond_recipe_ensemble": ("data/08_reporting/beyond/recipe.csv", "set", scores),
        "beyond_ensemble": ("data/08_reporting/beyond/limit.csv", "set", {"test_acc": "ensemble"}),
    }
    for name, (path, key, columns) in beyond.items():
        if (project / path).exists():
            for row in pd.read_csv(project / path).to_dict("records"):
                metrics.update({f"{name}/{row[key]}/{m}": float(row[c]) for m, c in columns.items()})
    return metrics


def seed_params(seed: int) -> dict:
    """Runtime parameters that train every experiment's runs and the sweep's trials with ``seed``."""
    return {**{name: {"grid": _seeded(name, seed)} for name in registry.names()}, "sweep": {"seed": seed}}


def _seeded(name: str, seed: int):
    from tests.helpers.pipelines import params_of

    grid = params_of(ROOT, env=ENV)["parameters"][name]["grid"]
    return [{**g, "seed": [seed]} for g in grid] if isinstance(grid, list) else {"seed": [seed]}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--update", action="store_true", help=f"rewrite {BASELINE.relative_to(ROOT)}")
    parser.add_argument(
        "--measure",
        nargs="+",
        type=Path,
        metavar="OUT",
        help="how far the metrics of these --out files (other seeds, CPU kernels) are from the baseline",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, help="write the metrics and fingerprint here")
    parser.add_argument("--pipelines", nargs="+", default=list(PIPELINES), help="a part of the profile, in order")
    parser.add_argument(
        "--simulated",
        type=Path,
        metavar="PROJECT",
        help="take the simulated sets of this copy (the part without simulate)",
    )
    parser.add_argument("--store", type=Path, help="an empty MLflow store to start from (copied, not written)")
    args = parser.parse_args(argv)
    if args.measure:
        base = json.loads(BASELINE.read_text())["metrics"]
        moved = {str(p): regression.deviations(base, json.loads(p.read_text())["metrics"]) for p in args.measure}
        print(json.dumps(moved, indent=1))
        return
    with tempfile.TemporaryDirectory() as tmp:
        start = time.monotonic()
        project = copy_project(Path(tmp), args.simulated, args.store)
        metrics = run_profile(project, seed_params(args.seed) if args.seed else None, args.pipelines)
        seconds = time.monotonic() - start
    record = {"fingerprint": regression.fingerprint(), "metrics": metrics, "seconds": round(seconds, 1)}
    if args.out:
        args.out.write_text(json.dumps(record, indent=1))
    if args.update:
        if args.seed or args.pipelines != list(PIPELINES):
            parser.error("--update takes the whole profile with seed 0")
        regression.write_baseline(BASELINE, metrics)
        print(f"wrote {BASELINE} ({len(metrics)} metrics, {seconds:.0f} s)")


if __name__ == "__main__":
    main()
