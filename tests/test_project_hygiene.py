"""The project by itself: declared dependencies, no telemetry, no kedro command touching tracked files, run tags."""

from __future__ import annotations

import ast
import hashlib
import os
import re
import subprocess
import sys
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

import pytest

from overproj_pipeline.framework.run_tags import kedro_command, runner_name
from tests.helpers import commands
from tests.helpers.pipelines import node_params, params_of

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "overproj_pipeline"


def _requirement_name(requirement: str) -> str:
    return re.split(r"[\[=<>!~ ;]", requirement, maxsplit=1)[0].lower().replace("_", "-")


def test_every_third_party_import_is_a_declared_dependency():
    declared = {
        _requirement_name(r) for r in tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    }
    imported = set()
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                imported |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                imported.add(node.module.split(".")[0])
    distributions = packages_distributions()
    undeclared = {}
    for module in sorted(imported - set(sys.stdlib_module_names) - {"overproj_pipeline"}):
        names = {d.lower().replace("_", "-") for d in distributions.get(module, [module])}
        if not names & declared:
            undeclared[module] = sorted(names)
    assert not undeclared, f"imported but not in [project] dependencies: {undeclared}"


def _files(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.rglob("*") if p.is_file()
    }


# Runs the kedro CLI with every network connection refused and recorded (the real entry point, kedro's main()).
NO_NETWORK = """
import socket, sys
LOG, connect = sys.argv[1], socket.socket.connect
def refuse(*target):
    with open(LOG, "a") as log:
        log.write(repr(target) + "\\n")
    raise OSError("network refused by test_project_hygiene")
socket.getaddrinfo = lambda host, port, *args, **kwargs: refuse(host, port)
socket.socket.connect = lambda self, address: (connect(self, address) if self.family == socket.AF_UNIX
                                               else refuse(address))
sys.argv = ["kedro", *sys.argv[2:]]
from kedro.framework.cli.cli import main
main()
"""


@pytest.mark.slow
@pytest.mark.parametrize("opt_out", [True, False], ids=["with .telemetry", "control: without .telemetry"])
@pytest.mark.process
def test_kedro_commands_send_nothing_and_leave_tracked_files_alone(project, tmp_path_factory, opt_out):
    if not opt_out:
        (project / ".telemetry").unlink()
    before = _files(project)
    home = tmp_path_factory.mktemp("config")
    attempts = home / "attempts.txt"
    env = {k: v for k, v in os.environ.items() if k not in ("KEDRO_DISABLE_TELEMETRY", "DO_NOT_TRACK")}
    env.update(XDG_CONFIG_HOME=str(home), OMP_NUM_THREADS="1")
    done = subprocess.run(
        [sys.executable, "-c", NO_NETWORK, str(attempts), "registry", "list"],
        cwd=project,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "- train" in done.stdout
    changed = sorted(name for name, digest in _files(project).items() if before.get(name, digest) != digest)
    tried = attempts.read_text() if attempts.exists() else ""
    telemetry_id = home / "kedro" / "telemetry.toml"  # kedro-telemetry creates it before it sends anything
    if opt_out:
        assert changed == [] and tried == "" and not telemetry_id.exists(), (changed, tried)
    else:  # the harness sees what the opt-out prevents
        assert changed == ["pyproject.toml"] and "kedro_telemetry" in (project / "pyproject.toml").read_text()
        assert tried and telemetry_id.exists()


@pytest.mark.process
def test_telemetry_opt_out_is_committed():
    assert (ROOT / ".telemetry").read_text().strip() == "consent: false"
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    assert (
        subprocess.run(["git", "ls-files", "--error-unmatch", ".telemetry"], cwd=ROOT, capture_output=True).returncode
        == 0
    ), ".telemetry is not tracked"
    assert subprocess.run(["git", "check-ignore", "-q", ".telemetry"], cwd=ROOT).returncode == 1, (
        ".telemetry is git-ignored"
    )


def test_kedro_command_and_runner_name():
    assert (
        kedro_command(["/venv/bin/kedro", "run", "--env", "quick", "--params", "a=[1], b=2"])
        == "kedro run --env quick --params 'a=[1], b=2'"
    )
    assert kedro_command(["/usr/lib/python3/site-packages/kedro/__main__.py", "run"]) == "kedro run"
    assert kedro_command(["/venv/bin/pytest", "tests"]) is None
    assert runner_name("<kedro.runner.thread_runner.ThreadRunner object at 0x7f3a2c1d9e50>") == "ThreadRunner"
    assert runner_name("SequentialRunner") == "SequentialRunner"


@pytest.mark.slow
@pytest.mark.process
def test_parent_run_tags_show_the_command_and_the_runner(project):
    from mlflow import MlflowClient

    command = [
        "kedro",
        "run",
        "--pipelines=simulate",
        "--env",
        "quick",
        "--runner",
        "ThreadRunner",
        "--params",
        "simulate.generate=[Set02]",
    ]
    done = commands.run(command, cwd=project, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=400)
    assert done.returncode == 0, done.stderr[-3000:]
    client = MlflowClient(f"sqlite:///{project / 'mlflow.db'}")
    (run,) = client.search_runs(
        [client.get_experiment_by_name("overproj_pipeline").experiment_id],
        filter_string="attributes.run_name = 'simulate'",
    )
    assert run.data.tags["kedro_command"] == (
        "kedro run --pipelines=simulate --env quick --runner ThreadRunner --params 'simulate.generate=[Set02]'"
    )
    assert run.data.tags["runner"] == "ThreadRunner"
    # each node's parameters, logged from the runner's threads in one call per node (framework/mlflow_params.py)
    parameters = params_of(project, {"simulate": {"generate": ["Set02"]}}, env="quick")["parameters"]
    assert run.data.params == node_params("simulate", parameters)
