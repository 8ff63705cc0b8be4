"""Every command in README.md's ``bash`` blocks is exercised here, in a small form (one set, a few epochs)."""

from __future__ import annotations

import csv
import json
import os
import random
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import tomllib
import urllib.request
from contextlib import contextmanager
from importlib.metadata import version
from pathlib import Path

import pytest
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
SMALL_TRAIN = "train.epochs=2,train.grid.set=[Set02],train.grid.arch=[XS]"

# README command -> the test below that runs its small form (None: the test command itself).
COVERED_BY = {
    "pip install -e .": "test_install_pins_match_the_environment",
    "kedro run --pipelines=simulate": "test_kedro_run_simulate_then_train",
    "kedro run --pipelines=train --env quick": "test_kedro_run_simulate_then_train",
    'pip install -e ".[test]"': "test_install_pins_match_the_environment",
    "python -m pytest": None,
    "kedro run --pipelines=simulate --params simulate.generate=[Set01]": "test_kedro_run_simulate_then_train",
    "kedro viz run --no-browser --host 127.0.0.1 --port 4141": "test_kedro_viz_serves_both_pipelines",
    "kedro run --pipelines=train --env quick --params train.grid.seed=[0,1,2]": "test_params_list_of_seeds",
    "mlflow ui --backend-store-uri sqlite:///mlflow.db": "test_mlflow_ui",
    "MLFLOW_TRACKING_URI=sqlite:///mlflow.db mlflow runs list --experiment-id 1": "test_mlflow_runs_list",
    "mlflow models predict -m runs:/<model_run_id>/model -i boxes.csv -t csv --env-manager local":
        "test_mlflow_models_predict",
    "mlflow models serve -m runs:/<model_run_id>/model --env-manager local": "test_mlflow_models_serve",
    "kedro run --pipelines=train --from-nodes=train.evaluate": "test_rerun_evaluation_only",
    "kedro run --pipelines=train --env quick --params reuse=false": "test_reuse_false_trains_again",
    "kedro run --pipelines=ablation_deviations --env quick": "test_kedro_run_an_ablation",
    "kedro run --pipelines=qualitative": "test_kedro_run_qualitative_then_report",
    "kedro run --pipelines=report --env quick": "test_kedro_run_qualitative_then_report",
    "python -m overproj_pipeline.tools.bench simulate": "test_bench_simulate",
    "python -m overproj_pipeline.tools.bench train --arch M --runs 40 --epochs 20": "test_bench_train",
    "python -m overproj_pipeline.tools.bench train --arch XL --runs 4 --epochs 10 --busy 1": "test_bench_train_busy",
    "python -m overproj_pipeline.tools.fidelity_results readme": "test_fidelity_results_readme",
    "dask scheduler --port 8786": "test_dask_scheduler_and_workers_train_a_grid",
    "dask worker tcp://<scheduler-host>:8786 --nworkers -1 --nthreads 1": "test_dask_scheduler_and_workers_train_a_grid",
    "kedro run --pipelines=train --env dask --params train.dask.scheduler_address=tcp://<scheduler-host>:8786":
        "test_dask_scheduler_and_workers_train_a_grid",
}


def readme_commands(text: str) -> list[str]:
    """The commands of the ``bash`` blocks: one per line and per ``&&``, comments dropped."""
    commands = []
    for block in re.findall(r"^```bash\n(.*?)^```", text, flags=re.S | re.M):
        for line in block.splitlines():
            line = re.sub(r"(^|\s)#.*$", "", line).strip()
            commands += [part.strip() for part in line.split(" && ") if part.strip()]
    return commands


def test_every_readme_command_has_a_test():
    commands = set(readme_commands((ROOT / "README.md").read_text()))
    assert commands - COVERED_BY.keys() == set(), "README commands without a test: add them to COVERED_BY"
    assert COVERED_BY.keys() - commands == set(), "COVERED_BY lists commands the README no longer has"
    missing = {c: t for c, t in COVERED_BY.items() if t is not None and not callable(globals().get(t))}
    assert not missing, f"no such test: {missing}"


def test_readme_commands_parser():
    text = "x\n```bash\na && b   # c && d\n\n# only a comment\npython -m x   # columns x_l,y_t\n```\n```yaml\ne: 1\n```\n"
    assert readme_commands(text) == ["a", "b", "python -m x"]


def test_install_pins_match_the_environment():
    """``pip install -e .`` (and ``.[test]``) installs exactly the pinned versions this environment runs."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wrong = {}
    for line in project["dependencies"] + project["optional-dependencies"]["test"]:
        requirement = Requirement(line)
        assert [s.operator for s in requirement.specifier] == ["=="], f"{line} is not pinned"
        if not requirement.specifier.contains(version(requirement.name)):  # 2.13.0+cpu satisfies ==2.13.0
            wrong[requirement.name] = (str(requirement.specifier), version(requirement.name))
    assert not wrong, f"pinned vs installed: {wrong}"


# --- a project copy that simulated Set02 and trained one small model ---------------------------------------------

def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    return {**env, "OMP_NUM_THREADS": "1", **extra}


def _run(command: list[str], cwd: Path, timeout: float = 300, **env: str) -> str:
    done = subprocess.run(command, cwd=cwd, env=_env(**env), capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"{command} failed:\n{done.stdout[-2000:]}\n{done.stderr[-4000:]}"
    return done.stdout


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> dict:
    """The small forms of the README's main command, run in a copy of the project."""
    project = tmp_path_factory.mktemp("readme")
    shutil.copytree(ROOT / "conf", project / "conf", ignore=shutil.ignore_patterns("local"))
    (project / "conf/local").mkdir()
    (project / "conf/local/mlflow.yml").write_text(f"server:\n  mlflow_tracking_uri: sqlite:///{project}/mlflow.db\n")
    for name in ("pyproject.toml", ".telemetry", "data/01_raw/paper_tables.json"):
        (project / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / name, project / name)
    (project / "src").mkdir()  # the package itself is imported from the installed project
    _run(["kedro", "run", "--pipelines=simulate", "--params", "simulate.generate=[Set02]"], project)
    _run(["kedro", "run", "--pipelines=train", "--env", "quick", "--params", SMALL_TRAIN], project)
    with open(project / "data/07_model_output/train/results.csv") as f:
        results = list(csv.DictReader(f))
    return {"project": project, "results": results, "uri": f"sqlite:///{project}/mlflow.db"}


@pytest.mark.slow
def test_kedro_run_simulate_then_train(trained):
    project, results = trained["project"], trained["results"]
    assert (project / "data/01_raw/OverheadSimIntenseye/Set02").is_dir()
    assert not (project / "data/01_raw/OverheadSimIntenseye/Set01").exists()
    assert [(r["set"], r["arch"], r["status"]) for r in results] == [("Set02", "XS", "ok")]
    assert (project / "data/08_reporting/train/table4.md").read_text().strip()


@pytest.mark.slow
def test_mlflow_runs_list(trained):
    out = _run(["mlflow", "runs", "list", "--experiment-id", "1"], trained["project"],
               MLFLOW_TRACKING_URI=trained["uri"])
    (result,) = trained["results"]
    assert re.search(rf"{result['run_name']}\s+{result['run_id']}", out), out


BOXES = [[600.0 + 40 * i, 300.0, 700.0 + 40 * i, 420.0] for i in range(3)]  # well inside Set02's 1920x1080


@pytest.mark.slow
def test_mlflow_models_predict(trained, tmp_path):
    boxes = tmp_path / "boxes.csv"
    boxes.write_text("x_l,y_t,x_r,y_b\n" + "".join(",".join(map(str, b)) + "\n" for b in BOXES))
    out = tmp_path / "pred.json"
    run_id = trained["results"][0]["model_run_id"]
    _run(["mlflow", "models", "predict", "-m", f"runs:/{run_id}/model", "-i", str(boxes), "-t", "csv",
          "--env-manager", "local", "-o", str(out)], trained["project"], MLFLOW_TRACKING_URI=trained["uri"])
    predictions = json.loads(out.read_text())["predictions"]
    assert len(predictions) == 3 and all(set(p) == {"proj_x", "proj_y"} for p in predictions)


def _free_port() -> int:
    """A free loopback port below 49152 (kedro-viz refuses higher ones)."""
    for _ in range(100):
        port = random.randint(20000, 49000)
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise RuntimeError("no free port")


@contextmanager
def _server(command: list[str], cwd: Path, url: str, log: Path, timeout: float = 180, **env: str):
    """Start a server, wait (bounded) until ``url`` answers 200, yield, then stop its whole process group."""
    with open(log, "w") as out:
        proc = subprocess.Popen(command, cwd=cwd, env=_env(**env), stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)
    try:
        deadline = time.monotonic() + timeout
        while True:
            assert proc.poll() is None, f"{command[:3]} exited:\n{log.read_text()[-4000:]}"
            try:
                with urllib.request.urlopen(url, timeout=5) as response:
                    if response.status == 200:
                        break
            except OSError:
                pass
            assert time.monotonic() < deadline, f"{url} did not answer in {timeout} s:\n{log.read_text()[-4000:]}"
            time.sleep(1)
        yield
    finally:
        _stop(proc)


def _stop(proc: subprocess.Popen) -> None:
    """End a process started in its own session, and its children: SIGTERM, then SIGKILL after 20 s."""
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=20)


def _get_json(url: str, data: dict | None = None):
    body = None if data is None else json.dumps(data).encode()
    request = urllib.request.Request(url, data=body, headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=30) as response:
        return json.loads(response.read())


@pytest.mark.slow
def test_mlflow_models_serve(trained, tmp_path):
    port, run_id = _free_port(), trained["results"][0]["model_run_id"]
    with _server(["mlflow", "models", "serve", "-m", f"runs:/{run_id}/model", "--env-manager", "local",
                  "-h", "127.0.0.1", "-p", str(port)], trained["project"], f"http://127.0.0.1:{port}/ping",
                 tmp_path / "serve.log", MLFLOW_TRACKING_URI=trained["uri"]):
        answer = _get_json(f"http://127.0.0.1:{port}/invocations",
                           {"dataframe_split": {"columns": ["x_l", "y_t", "x_r", "y_b"], "data": BOXES}})
    assert len(answer["predictions"]) == 3


@pytest.mark.slow
def test_mlflow_ui(trained, tmp_path):
    port = _free_port()
    with _server(["mlflow", "ui", "--backend-store-uri", trained["uri"], "--host", "127.0.0.1", "--port", str(port)],
                 trained["project"], f"http://127.0.0.1:{port}/health", tmp_path / "ui.log"):
        experiments = _get_json(f"http://127.0.0.1:{port}/api/2.0/mlflow/experiments/search",
                                {"max_results": 10})["experiments"]
    assert "overproj_pipeline" in {e["name"] for e in experiments}


@pytest.mark.slow
def test_kedro_viz_serves_both_pipelines(trained, tmp_path):
    port = _free_port()
    api = f"http://127.0.0.1:{port}/api"
    with _server(["kedro", "viz", "run", "--no-browser", "--host", "127.0.0.1", "--port", str(port)],
                 trained["project"], f"{api}/main", tmp_path / "viz.log"):
        pipelines = {p["id"] for p in _get_json(f"{api}/main")["pipelines"]}
        tasks = {name: {n["name"] for n in _get_json(f"{api}/pipelines/{name}")["nodes"] if n["type"] == "task"}
                 for name in ("simulate", "train")}
    assert {"simulate", "train"} <= pipelines
    assert "simulate_sets" in tasks["simulate"], tasks
    assert {"build_run_specs", "preprocess", "train", "evaluate", "report"} <= tasks["train"], tasks


@pytest.mark.slow
def test_bench_simulate(tmp_path):
    out = _run([sys.executable, "-m", "overproj_pipeline.tools.bench", "simulate", "--set", "Set02", "--repeats", "1"],
               tmp_path)
    assert re.fullmatch(r"seconds=\d+(\.\d+)?", out.strip().splitlines()[-1]), out


@pytest.mark.slow
def test_bench_train(tmp_path):
    out = _run([sys.executable, "-m", "overproj_pipeline.tools.bench", "train", "--arch", "XS", "--runs", "2",
                "--epochs", "2"], tmp_path)
    assert re.fullmatch(r"ms_per_model_epoch=\d+(\.\d+)?", out.strip().splitlines()[-1]), out


@pytest.mark.slow
def test_bench_train_busy(tmp_path):
    out = _run([sys.executable, "-m", "overproj_pipeline.tools.bench", "train", "--arch", "XS", "--runs", "2",
                "--epochs", "2", "--busy", "1"], tmp_path).strip().splitlines()
    assert sum(line.startswith("competitor pid") for line in out) == 1, out
    assert re.fullmatch(r"ms_per_model_epoch=\d+(\.\d+)?", out[-1]), out


def _results(project: Path) -> list[dict]:
    with open(project / "data/07_model_output/train/results.csv") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_rerun_evaluation_only(trained):
    """``--from-nodes=train.evaluate`` re-evaluates the stored checkpoints: same numbers, no training."""
    project = trained["project"]
    before = _results(project)
    checkpoints = {p: p.stat().st_mtime_ns for p in (project / "data/06_models/train").glob("*.pt")}
    _run(["kedro", "run", "--pipelines=train", "--env", "quick", "--params", SMALL_TRAIN,
          "--from-nodes=train.evaluate"], project)
    after = _results(project)
    assert checkpoints and {p: p.stat().st_mtime_ns for p in checkpoints} == checkpoints  # nothing retrained
    keys = ["run_name", "test_acc", "test_ME", "test_MXE", "test_MME", "model_run_id"]
    assert [{k: r[k] for k in keys} for r in after] == [{k: r[k] for k in keys} for r in before]


@pytest.mark.slow
def test_reuse_false_trains_again(trained):
    project = trained["project"]
    _run(["kedro", "run", "--pipelines=train", "--env", "quick", "--params", SMALL_TRAIN], project)
    assert all(r["reused_from"] for r in _results(project)), "a second identical run reuses every model"
    _run(["kedro", "run", "--pipelines=train", "--env", "quick", "--params", f"{SMALL_TRAIN},reuse=false"], project)
    rows = _results(project)
    assert not any(r["reused_from"] for r in rows) and all(r["model_run_id"] == r["run_id"] for r in rows)


@pytest.mark.slow
def test_params_list_of_seeds(trained):
    """A list with commas in ``--params`` (the project's ``run`` command; Kedro's own splits it, kedro #2552)."""
    project = trained["project"]
    _run(["kedro", "run", "--pipelines=train", "--env", "quick", "--params", f"{SMALL_TRAIN},train.grid.seed=[0,1]"],
         project)
    with open(project / "data/07_model_output/train/results.csv") as f:
        assert sorted(int(r["seed"]) for r in csv.DictReader(f)) == [0, 1]


@pytest.mark.slow
def test_kedro_run_an_ablation(trained):
    project = trained["project"]
    small = ("ablation_deviations.epochs=2,ablation_deviations.grid.set=[Set02],ablation_deviations.grid.arch=[XS],"
             "ablation_deviations.grid.mode=[no_dev]")
    _run(["kedro", "run", "--pipelines=ablation_deviations", "--env", "quick", "--params", small], project)
    tables = project / "data/08_reporting/ablation_deviations"
    assert (tables / "table6c.md").read_text().startswith("## Table 6c")
    assert not (tables / "table6a.md").exists()  # no proj_dev runs in the narrowed grid: skipped, not empty


@pytest.mark.slow
def test_kedro_run_qualitative_then_report(trained):
    project = trained["project"]
    _run(["kedro", "run", "--pipelines=qualitative"], project)
    assert sorted(p.name for p in (project / "data/08_reporting/qualitative/figures").glob("*.png")) == [
        "fig18_Set02.png", "fig21_Set02.png"]
    _run(["kedro", "run", "--pipelines=report", "--env", "quick", "--params",
          f"{SMALL_TRAIN},report.experiments=[train]"], project)
    md = (project / "data/08_reporting/report.md").read_text()
    assert "1 of 1 runs of the grid found in MLflow" in md
    assert "report/figures/qualitative.fig18_Set02.png" in md
    assert (project / "data/08_reporting/report/figures/qualitative.fig18_Set02.png").is_file()
    table4 = (project / "data/08_reporting/report/tables/train.table4.csv").read_text()
    assert "Set02,XS,acc" in table4 and "CRI only" in table4


@pytest.mark.slow
def test_fidelity_results_readme(tmp_path):
    """The README's generated sections, rebuilt from a copy of the committed results: a hand-edited cell reverts."""
    shutil.copytree(ROOT / "results", tmp_path / "results")
    (tmp_path / "data/01_raw").mkdir(parents=True)
    shutil.copy(ROOT / "data/01_raw/paper_tables.json", tmp_path / "data/01_raw/paper_tables.json")
    text = (ROOT / "README.md").read_text()
    (tmp_path / "README.md").write_text(text.replace("| Set01 | .882 (.891) |", "| Set01 | .900 (.891) |"))
    out = _run([sys.executable, "-m", "overproj_pipeline.tools.fidelity_results", "readme"], tmp_path)
    assert "generated sections updated" in out and (tmp_path / "README.md").read_text() == text


@pytest.mark.slow
def test_dask_scheduler_and_workers_train_a_grid(trained, tmp_path):
    """The README's two terminals (``dask scheduler``, ``dask worker``) and a run on them: the local runner's metrics."""
    project, port = trained["project"], _free_port()
    address = f"tcp://127.0.0.1:{port}"
    commands = {"scheduler": ["dask", "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                "worker": ["dask", "worker", address, "--nworkers", "-1", "--nthreads", "1", "--no-dashboard"]}
    procs = []
    try:
        for name, command in commands.items():
            with open(tmp_path / f"{name}.log", "w") as log:
                procs.append(subprocess.Popen(command, cwd=project, env=_env(), stdout=log, stderr=subprocess.STDOUT,
                                              start_new_session=True))
        _run(["kedro", "run", "--pipelines=train", "--env", "dask", "--params",
              f"{SMALL_TRAIN},reuse=false,train.dask.scheduler_address={address}"], project)
    finally:
        for proc in reversed(procs):
            _stop(proc)
    assert "Receive client connection" in (tmp_path / "scheduler.log").read_text()
    keep = ("run_name", "status", "test_acc", "test_ME", "best_epoch")
    assert [{k: r[k] for k in keep} for r in _results(project)] == [{k: r[k] for k in keep} for r in trained["results"]]
