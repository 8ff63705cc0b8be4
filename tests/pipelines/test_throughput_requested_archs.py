"""``throughput`` times every architecture that ``throughput.where.arch`` asks for, or stops: one without an ok
``train`` checkpoint (never trained, or failed) is an error naming it (arch/set) and the command that trains it."""

from __future__ import annotations

import shutil

import pytest

from overproj_pipeline.throughput import timing
from tests.helpers import commands
from tests.helpers.pipelines import make_catalog
from tests.helpers.servers import subprocess_env
from tests.helpers.throughput import checkpoint, model_inputs

TABLE = "data/08_reporting/throughput/table12"
SMALL = (
    "throughput.backends=[torch_eager],throughput.batch_sizes=[1],throughput.threads=[1],throughput.warmup=1,"
    "throughput.iterations=2,throughput.serve.enabled=false"
)


def test_a_requested_architecture_without_a_checkpoint_is_an_error():
    ckpts = {c["run_name"]: c for c in (checkpoint("XS"), checkpoint("M", status="failed"))}
    with pytest.raises(ValueError) as info:
        timing.select(ckpts, model_inputs(), {"set": "Set01", "arch": ["XS", "L", "M"], "seed": 0})
    text = str(info.value)
    assert "throughput.where.arch asks for L, M" in text
    assert "L/Set01 (never trained)" in text and "M/Set01 (run M-Set01-both_dev-s0: status failed)" in text
    assert '`kedro run --pipelines=train --params "train.grid.arch=[L,M],train.grid.set=[Set01]"`' in text
    ckpts = {c["run_name"]: c for c in (checkpoint("XS", seed=2), checkpoint("S", seed=1))}
    with pytest.raises(ValueError, match=r'"train.grid.arch=\[S\],train.grid.seed=\[2\]"'):
        timing.select(ckpts, model_inputs(), {"arch": ["XS", "S"], "seed": 2})  # a seed off the grid's default
    (only,) = timing.select(ckpts, model_inputs(), {"seed": 2})  # no arch asked for: what matches
    assert only["arch"] == "XS"


@pytest.mark.slow
@pytest.mark.process
def test_kedro_run_throughput_stops_on_an_untrained_architecture(project, empty_mlflow_store):
    """The item as reported: ``throughput.where.arch=[XS,L]`` with L never trained exited 0 with Table 12 of XS only.
    A real ``kedro run --pipelines=throughput`` on the checkpoints that ``train`` saved now fails, naming L/Set01 and
    the command, and writes no table."""
    shutil.copy(empty_mlflow_store, project / "mlflow.db")
    catalog = make_catalog(project)
    catalog.save("train.models", {checkpoint("XS")["run_name"]: checkpoint("XS")})
    catalog.save("train.model_inputs", model_inputs())
    command = ["kedro", "run", "--pipelines=throughput", "--params", f"throughput.where.arch=[XS,L],{SMALL}"]
    done = commands.run(command, cwd=project, env=subprocess_env(COLUMNS="400"), timeout=600)
    out = " ".join((done.stdout + done.stderr).split())
    assert done.returncode == 1 and "Traceback" not in out, out[-3000:]  # the project's short error (issue 30)
    assert done.stderr.rstrip().splitlines()[-1].startswith("(a project error; --traceback"), out[-3000:]
    assert "Error: throughput.where.arch asks for L" in out, out[-3000:]
    assert "throughput.where.arch asks for L" in out and "L/Set01 (never trained)" in out, out[-3000:]
    assert '`kedro run --pipelines=train --params "train.grid.arch=[L],train.grid.set=[Set01]"`' in out, out[-3000:]
    assert not (project / f"{TABLE}.csv").exists()
