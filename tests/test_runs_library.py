"""The staged library (overproj_pipeline.core.runs, grid.run_grid) without Kedro or MLflow: a NullTracker run."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.helpers.small_set import SMALL_SET

GRID_RUN = """
import json, sys
from overproj_pipeline.core import grid
from overproj_pipeline.core import runs
from overproj_pipeline.core.experiment import run_specs
from overproj_pipeline.core.simulation import simulate_set

SET = {small_set!r}
poses = simulate_set(SET, seed=0, modes=["no_dev"])["no_dev"]
presets = {"XS": {"batch_size": 16, "lr": 5.81e-3, "scheduler": "one_cycle", "eps": 1.43e-10, "weight_decay": 1.52e-5}}
specs = run_specs("lib", {"epochs": 3, "grid": {"set": ["A"], "mode": ["no_dev"], "arch": ["XS"], "seed": [0, 1]}},
                  presets, ["A"])
results = grid.run_grid(specs, {"A/no_dev": poses}, {"A": SET["camera"]})
print(json.dumps({"names": list(results["run_name"]), "status": sorted(set(results["status"])),
                  "mme": "test_MME" in results.columns, "mme_ref": bool(results["test_MME_ref"].notna().all()),
                  "run_ids": results["run_id"].isna().all().item(),
                  "imported": sorted(m for m in ("kedro", "mlflow") if m in sys.modules)}))
""".replace("{small_set!r}", repr(SMALL_SET))


@pytest.mark.slow
@pytest.mark.process
def test_grid_runs_in_python_with_the_null_tracker_and_without_kedro_or_mlflow():
    env = {**os.environ, "OMP_NUM_THREADS": "1", "KEDRO_DISABLE_TELEMETRY": "true"}
    out = subprocess.run([sys.executable, "-c", GRID_RUN], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert report == {
        "names": ["XS-A-no_dev-s0", "XS-A-no_dev-s1"],
        "status": ["ok"],
        "mme": True,
        "mme_ref": True,
        "run_ids": True,
        "imported": [],
    }
