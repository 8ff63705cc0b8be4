"""The training library without Kedro or MLflow: simulate a small set, train a tiny stack, evaluate on its test split."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.helpers.small_set import SMALL_SET

LIBRARY_RUN = """
import json, sys
from overproj_pipeline.core.metrics import pixel_metrics
from overproj_pipeline.core.models import build_model
from overproj_pipeline.core.preprocess import BOX, PROJ, SPLITS, decode_targets, model_arrays
from overproj_pipeline.core.simulation import simulate_set
from overproj_pipeline.core.training import RunConfig, train_stack
import torch

SET = {small_set!r}
poses = simulate_set(SET, seed=0, modes=["no_dev"])["no_dev"]
parts = {s: poses[poses["split"] == s] for s in SPLITS}
(X, Y), (Xv, Yv), (Xt, _) = (model_arrays(parts[s], transform=True) for s in SPLITS)
run = RunConfig(seed=0, lr=1e-2, eps=1e-8, weight_decay=1e-5, X_train=X, Y_train=Y, X_val=Xv, Y_val=Yv)
[result] = train_stack([run], "S", batch_size=32, scheduler="one_cycle", epochs=15)
torch.manual_seed(0)  # the trainer's initialisation of seed 0
untrained = build_model("S").eval()
test = parts["test"]

def test_metrics(model):
    with torch.no_grad():
        out = model(torch.from_numpy(Xt)).numpy()
    pred = decode_targets(test[BOX].to_numpy(), out, 1280, 720, transform=True)
    return pixel_metrics(pred, test[PROJ].to_numpy(), 1280, 720)

print(json.dumps({"trained": test_metrics(result.model), "untrained": test_metrics(untrained),
                  "steps": result.steps, "test_size": len(test),
                  "imported": sorted(m for m in ("kedro", "mlflow") if m in sys.modules)}))
""".replace("{small_set!r}", repr(SMALL_SET))


def _run(code: str) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "KEDRO_DISABLE_TELEMETRY": "true"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.process
def test_library_trains_and_evaluates_without_kedro_or_mlflow():
    report = _run(LIBRARY_RUN)
    assert report["imported"] == []
    assert 300 <= report["steps"] <= 500 and report["test_size"] > 300
    trained, untrained = report["trained"], report["untrained"]
    assert trained["acc"] >= untrained["acc"] + 0.3
    assert trained["ME"] < untrained["ME"] / 10


@pytest.mark.process
def test_the_import_check_sees_kedro():
    """Control: the same sys.modules check reports Kedro where a module does import it."""
    code = (
        "import json, sys\nimport overproj_pipeline.framework.datasets\n"
        "print(json.dumps({'imported': sorted(m for m in ('kedro', 'mlflow') if m in sys.modules)}))"
    )
    assert "kedro" in _run(code)["imported"]
