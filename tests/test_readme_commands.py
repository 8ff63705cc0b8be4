"""Every command in the ``bash`` blocks of README.md and of every Markdown file under docs/ is exercised here, in a
small form (one set, a few epochs)."""

from __future__ import annotations

import ast
import contextlib
import csv
import json
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
import tomllib
import urllib.request
from importlib.metadata import version
from pathlib import Path

import mlflow
import pandas as pd
import pytest
from packaging.requirements import Requirement

from overproj_pipeline.tracking import store as mlflow_store
from tests.helpers import commands
from tests.helpers.servers import (
    POLL_S as _POLL_S,
    free_port as _free_port,
    server as _server,
    stop as _stop,
    subprocess_env as _env,
)

# one worker runs this module, so that its module fixtures are built once (pytest-xdist --dist loadgroup)
pytestmark = pytest.mark.xdist_group("readme_project")

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]  # every file whose bash blocks are tested
SMALL_TRAIN = "train.epochs=2,train.grid.set=[Set02],train.grid.arch=[XS]"
PROGRESS = {"OVERPROJ_PROGRESS_S": "0.001"}  # seconds between two progress lines of a stack

# Command of a bash block (README.md, docs/**/*.md) -> the test below that runs its small form (None: the test
# command itself; "<file>::<test>": a test of another file).
COVERED_BY = {
    "pip install -e .": "test_install_pins_match_the_environment",
    "kedro run --pipelines=simulate": "test_kedro_run_simulate_then_train",
    "kedro run --pipelines=train --env quick": "test_kedro_run_simulate_then_train",
    'pip install -e ".[test]"': "test_install_pins_match_the_environment",
    "python -m pytest": None,
    "kedro run --pipelines=simulate --params simulate.generate=[Set01]": "test_kedro_run_simulate_then_train",
    "kedro viz run --no-browser --host 127.0.0.1 --port 4141": "test_kedro_viz_serves_both_pipelines",
    "setsid kedro viz run --no-browser --host 127.0.0.1 --port 4141 > viz.log 2>&1 &": "test_kedro_viz_serves_both_pipelines",
    "kill -- -$!": "test_kedro_viz_serves_both_pipelines",
    "kedro run --pipelines=train --env quick --params train.grid.seed=[0,1,2]": "test_params_list_of_seeds",
    "mlflow ui --backend-store-uri sqlite:///mlflow.db --workers 1": "test_mlflow_ui",
    "MLFLOW_TRACKING_URI=sqlite:///mlflow.db mlflow runs list --experiment-id 1": "test_mlflow_runs_list",
    "mlflow models predict -m runs:/<model_run_id>/model -i boxes.csv -t csv --env-manager local": "test_mlflow_models_predict",
    "mlflow models serve -m runs:/<model_run_id>/model --env-manager local": "test_mlflow_models_serve",
    'mlflow models serve -m "models:/overproj-Set01@champion" --env-manager local -h 127.0.0.1': "tests/test_serving_checks.py::test_the_served_champion_answers_zones_and_bad_requests_with_the_reason_and_no_server_paths",
    "kedro run --pipelines=train --from-nodes=train.evaluate": "test_rerun_evaluation_only",
    "kedro run --pipelines=train --env quick --params reuse=false": "test_reuse_false_trains_again",
    "kedro run --pipelines=ablation_deviations --env quick": "test_kedro_run_an_ablation",
    "kedro run --pipelines=qualitative": "test_kedro_run_qualitative_then_report",
    "kedro run --pipelines=report --env quick": "test_kedro_run_qualitative_then_report",
    "python -m overproj_pipeline.tools.bench simulate": "test_bench_simulate",
    "python -m overproj_pipeline.tools.bench train --arch M --runs 40 --epochs 20": "test_bench_train",
    "python -m overproj_pipeline.tools.bench train --arch XL --runs 4 --epochs 10 --busy 1": "test_bench_train_busy",
    "python -m overproj_pipeline.tools.bench numerics --archs XS M XL --runs 4 --epochs 10 --repeats 3": (
        "test_bench_numerics"
    ),
    "python -m overproj_pipeline.tools.fidelity_results readme": "test_fidelity_results_readme",
    # docs/distributed.md: a certificate authority and a certificate, then a TLS scheduler, workers and a run on them
    "mkdir -p conf/local/tls": "test_dask_scheduler_and_workers_train_a_grid",
    'openssl req -x509 -newkey rsa:3072 -nodes -days 365 -subj "/CN=overproj dask CA" '
    "-keyout conf/local/tls/ca-key.pem -out conf/local/tls/ca.pem": "test_dask_scheduler_and_workers_train_a_grid",
    'openssl req -newkey rsa:3072 -nodes -subj "/CN=overproj dask" -keyout conf/local/tls/dask-key.pem '
    "-out conf/local/tls/dask.csr": "test_dask_scheduler_and_workers_train_a_grid",
    "openssl x509 -req -in conf/local/tls/dask.csr -CA conf/local/tls/ca.pem -CAkey conf/local/tls/ca-key.pem "
    "-CAcreateserial -days 365 -out conf/local/tls/dask.pem": "test_dask_scheduler_and_workers_train_a_grid",
    "dask scheduler --host <scheduler-host> --port 8786 --protocol tls --tls-ca-file conf/local/tls/ca.pem "
    "--tls-cert conf/local/tls/dask.pem --tls-key conf/local/tls/dask-key.pem --dashboard-address 127.0.0.1:8787": "test_dask_scheduler_and_workers_train_a_grid",
    "dask worker tls://<scheduler-host>:8786 --host <worker-host> --nworkers -1 --nthreads 1 "
    "--tls-ca-file conf/local/tls/ca.pem --tls-cert conf/local/tls/dask.pem --tls-key conf/local/tls/dask-key.pem "
    "--dashboard-address 127.0.0.1:0": "test_dask_scheduler_and_workers_train_a_grid",
    'kedro run --pipelines=train --env dask --params "dask.scheduler_address=tls://<scheduler-host>:8786,'
    'dask.tls={ca_file: conf/local/tls/ca.pem, cert: conf/local/tls/dask.pem, key: conf/local/tls/dask-key.pem}"': "test_dask_scheduler_and_workers_train_a_grid",
    # docs/experiments.md
    "kedro run --pipelines=ablation_xs_dropout --env quick": "tests/pipelines/test_experiment_registry.py::test_the_worked_example_trains_and_writes_its_tables_and_figure",
    # docs/own_camera.md
    'kedro run --pipelines=sweep --env quick --params "annotation_sets=[MyCam],sweep.set=MyCam,'
    'sweep.study_prefix=MyCam-"': "test_own_camera_walkthrough",
    'kedro run --pipelines=own_camera --env quick --params "annotation_sets=[MyCam],own_camera.grid.set=[MyCam],'
    'hyperparameter_source=sweep"': "test_own_camera_walkthrough",
    "python -c \"import pandas as pd; print(pd.read_csv('data/07_model_output/own_camera/results.csv')"
    "[['run_name', 'test_acc', 'model_run_id']])\"": "test_own_camera_walkthrough",
    'mlflow models serve -m "models:/overproj-MyCam@champion" --env-manager local -h 127.0.0.1 -p 5001': "test_own_camera_walkthrough",
    "curl -s http://127.0.0.1:5001/invocations -H 'Content-Type: application/json' -d '{\"dataframe_split\": "
    '{"columns": ["x_l", "y_t", "x_r", "y_b"], "data": [[600, 300, 700, 420]]}}\'': "test_own_camera_walkthrough",
}


def readme_commands(text: str) -> list[str]:
    """The commands of the ``bash`` blocks: one per line and per ``&&``, comments dropped."""
    commands = []
    for block in re.findall(r"^```bash\n(.*?)^```", text, flags=re.S | re.M):
        for line in block.splitlines():
            line = re.sub(r"(^|\s)#.*$", "", line).strip()
            commands += [part.strip() for part in line.split(" && ") if part.strip()]
    return commands


def _test_exists(name: str) -> bool:
    """Whether the test ``name`` (of this file, or ``<file>::<test>``) exists; another file is parsed, not imported."""
    if "::" not in name:
        return callable(globals().get(name))
    path, test = name.split("::")
    tree = ast.parse((ROOT / path).read_text())
    return any(isinstance(n, ast.FunctionDef) and n.name == test for n in tree.body)


def doc_commands(name: str) -> list[str]:
    """The commands of the bash blocks of ``docs/<name>``."""
    return readme_commands((ROOT / "docs" / name).read_text())


def test_every_readme_command_has_a_test():
    where = {c: path.relative_to(ROOT) for path in DOCS for c in readme_commands(path.read_text())}
    untested = {c: str(f) for c, f in where.items() if c not in COVERED_BY}
    assert not untested, f"commands without a test (add them to COVERED_BY): {untested}"
    assert COVERED_BY.keys() - where.keys() == set(), "COVERED_BY lists commands no Markdown file has any more"
    missing = {c: t for c, t in COVERED_BY.items() if t is not None and not _test_exists(t)}
    assert not missing, f"no such test: {missing}"


def test_readme_commands_parser():
    text = (
        "x\n```bash\na && b   # c && d\n\n# only a comment\npython -m x   # columns x_l,y_t\n```\n```yaml\ne: 1\n```\n"
    )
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


def _run(command: list[str], cwd: Path, timeout: float = 300, **env: str) -> str:
    done = commands.run(command, cwd=cwd, env=_env(**env), timeout=timeout)
    assert done.returncode == 0, f"{command} failed:\n{done.stdout[-2000:]}\n{done.stderr[-4000:]}"
    return done.stdout


def _project_copy(project: Path) -> Path:
    """A copy of the project's conf/ and files in ``project``, with its own data/ and MLflow store."""
    shutil.copytree(ROOT / "conf", project / "conf", ignore=shutil.ignore_patterns("local"))
    (project / "conf/local").mkdir()
    (project / "conf/local/mlflow.yml").write_text(f"server:\n  mlflow_tracking_uri: sqlite:///{project}/mlflow.db\n")
    for name in ("pyproject.toml", ".telemetry", "data/01_raw/paper_tables.json"):
        (project / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / name, project / name)
    (project / "src").mkdir()  # the package itself is imported from the installed project
    return project


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> dict:
    """The small forms of the README's main command, run in a copy of the project."""
    project = _project_copy(tmp_path_factory.mktemp("readme"))
    _run(["kedro", "run", "--pipelines=simulate", "--params", "simulate.generate=[Set02]"], project)
    # a progress line after every epoch (the default: once a minute)
    log = _run(["kedro", "run", "--pipelines=train", "--env", "quick", "--params", SMALL_TRAIN], project, **PROGRESS)
    with open(project / "data/07_model_output/train/results.csv") as f:
        results = list(csv.DictReader(f))
    return {"project": project, "results": results, "uri": f"sqlite:///{project}/mlflow.db", "log": log}


@pytest.mark.slow
@pytest.mark.process
def test_kedro_run_simulate_then_train(trained):
    project, results = trained["project"], trained["results"]
    assert (project / "data/01_raw/OverheadSimIntenseye/Set02").is_dir()
    assert not (project / "data/01_raw/OverheadSimIntenseye/Set01").exists()
    assert [(r["set"], r["arch"], r["status"]) for r in results] == [("Set02", "XS", "ok")]
    assert (project / "data/08_reporting/train/table4.md").read_text().strip()


def test_the_readme_says_what_a_bare_kedro_run_does():
    """Kedro's ``__default__`` pipeline is ``simulate`` alone, as the README says (a bare ``kedro run`` trains nothing)."""
    from tests.helpers.pipelines import pipelines as registered

    pipelines = registered()
    assert set(pipelines["__default__"].nodes) == set(pipelines["simulate"].nodes)
    readme = " ".join((ROOT / "README.md").read_text().split())
    assert (
        "A bare `kedro run` (no `--pipelines`) runs Kedro's `__default__` pipeline, which is `simulate` alone" in readme
    )


def test_the_own_camera_page_states_the_sweep_budgets_of_conf():
    """docs/own_camera.md's quick and full sweep budgets are those of conf/quick and conf/base."""
    from tests.helpers.pipelines import params_of

    def budget(env):
        sweep = params_of(ROOT, {}, env)["parameters"]["sweep"]
        trials = (sweep["n_trials"], sweep["budgets"]["L"]["n_trials"], sweep["budgets"]["XL"]["n_trials"])
        return tuple(str(v) for v in (*trials, sweep["epochs"]))

    text = " ".join((ROOT / "docs/own_camera.md").read_text().split())
    stated = re.findall(r"(\d+) trials \(L (\d+), XL (\d+)\) of (\d+) epochs", text)
    assert stated == [budget("quick"), budget(None)]


@pytest.mark.slow
@pytest.mark.process
def test_a_piped_log_keeps_whole_lines_and_tells_the_progress(trained):
    """Output that is not a terminal gets one line per record (conf/logging.yml; rich wrapped it at ~50 characters),
    and a stack's training says its epochs done, the time elapsed and the time left."""
    log = trained["log"]
    whole = "0 of 1 runs reused (finished before with the same run key), 0 being trained by another process, 1 to train"
    assert whole in log, log[-3000:]
    assert re.search(r"stack 1/1 \(XS x1 mse\): epoch 1 of 2 \(50 %\), \d+ s elapsed, about \d+ s left", log), log


@pytest.mark.slow
@pytest.mark.process
def test_mlflow_runs_list(trained):
    out = _run(
        ["mlflow", "runs", "list", "--experiment-id", "1"], trained["project"], MLFLOW_TRACKING_URI=trained["uri"]
    )
    (result,) = trained["results"]
    assert re.search(rf"{result['run_name']}\s+{result['run_id']}", out), out


BOXES = [[600.0 + 40 * i, 300.0, 700.0 + 40 * i, 420.0] for i in range(3)]  # well inside Set02's 1920x1080


@pytest.mark.slow
@pytest.mark.process
def test_mlflow_models_predict(trained, tmp_path):
    boxes = tmp_path / "boxes.csv"
    boxes.write_text("x_l,y_t,x_r,y_b\n" + "".join(",".join(map(str, b)) + "\n" for b in BOXES))
    out = tmp_path / "pred.json"
    run_id = trained["results"][0]["model_run_id"]
    _run(
        [
            "mlflow",
            "models",
            "predict",
            "-m",
            f"runs:/{run_id}/model",
            "-i",
            str(boxes),
            "-t",
            "csv",
            "--env-manager",
            "local",
            "-o",
            str(out),
        ],
        trained["project"],
        MLFLOW_TRACKING_URI=trained["uri"],
    )
    predictions = json.loads(out.read_text())["predictions"]
    assert len(predictions) == 3 and all(set(p) == {"proj_x", "proj_y"} for p in predictions)


def _get_json(url: str, data: dict | None = None):
    body = None if data is None else json.dumps(data).encode()
    request = urllib.request.Request(url, data=body, headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=30) as response:
        return json.loads(response.read())


@pytest.mark.slow
@pytest.mark.process
def test_mlflow_models_serve(trained, tmp_path):
    port, run_id = _free_port(), trained["results"][0]["model_run_id"]
    with _server(
        [
            "mlflow",
            "models",
            "serve",
            "-m",
            f"runs:/{run_id}/model",
            "--env-manager",
            "local",
            "-h",
            "127.0.0.1",
            "-p",
            str(port),
        ],
        trained["project"],
        f"http://127.0.0.1:{port}/ping",
        tmp_path / "serve.log",
        MLFLOW_TRACKING_URI=trained["uri"],
    ):
        answer = _get_json(
            f"http://127.0.0.1:{port}/invocations",
            {"dataframe_split": {"columns": ["x_l", "y_t", "x_r", "y_b"], "data": BOXES}},
        )
    assert len(answer["predictions"]) == 3


@pytest.mark.slow
@pytest.mark.process
def test_mlflow_ui(trained, tmp_path):
    port = _free_port()
    with _server(
        [
            "mlflow",
            "ui",
            "--backend-store-uri",
            trained["uri"],
            "--workers",
            "1",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
        ],
        trained["project"],
        f"http://127.0.0.1:{port}/health",
        tmp_path / "ui.log",
    ):
        experiments = _get_json(f"http://127.0.0.1:{port}/api/2.0/mlflow/experiments/search", {"max_results": 10})[
            "experiments"
        ]
    assert "overproj_pipeline" in {e["name"] for e in experiments}


def _wait_for(url: str, pid: int, log: Path, timeout: float = 180) -> None:
    """Wait (bounded) until ``url`` answers 200 while process ``pid`` lives."""
    deadline = time.monotonic() + timeout
    while True:
        os.kill(pid, 0)  # ProcessLookupError: the server exited (see the log)
        try:
            with urllib.request.urlopen(url, timeout=5) as response:
                if response.status == 200:
                    return
        except OSError:
            pass
        assert time.monotonic() < deadline, f"{url} did not answer in {timeout} s:\n{log.read_text()[-4000:]}"
        time.sleep(_POLL_S)


def _group_ended(pgid: int, timeout: float = 30) -> bool:
    """Whether every process of group ``pgid`` ends within ``timeout`` seconds (a zombie counts as ended)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not [pid for pid, (_, group, _) in _processes().items() if group == pgid]:
            return True
        time.sleep(0.5)
    return False


def _processes() -> dict[int, tuple[int, int, str]]:
    """``{pid: (parent pid, process group, command)}`` of every live (not zombie) process, from /proc."""
    found = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
            cmdline = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:  # ended meanwhile
            continue
        state, ppid, pgrp = text[text.rindex(")") + 2 :].split()[:3]
        if state != "Z":
            found[int(stat.parent.name)] = (int(ppid), int(pgrp), cmdline.strip())
    return found


def _descendants(pid: int) -> dict[int, str]:
    """``{pid: command}`` of every live descendant of ``pid``."""
    processes, found, todo = _processes(), {}, [pid]
    while todo:
        parent = todo.pop()
        for child, (ppid, _, command) in processes.items():
            if ppid == parent and child not in found:
                found[child] = command
                todo.append(child)
    return found


def _port_closed(port: int) -> bool:
    """Whether nothing accepts a connection on 127.0.0.1:``port``."""
    with socket.socket() as s:
        s.settimeout(5)
        return s.connect_ex(("127.0.0.1", port)) != 0


@pytest.mark.slow
@pytest.mark.process
def test_kedro_viz_serves_both_pipelines(trained):
    """``kedro viz run`` serves both pipelines' graphs. Started as docs/pipelines.md starts it in a script
    (``setsid ... &``: a session and process group of its own), its documented ``kill -- -$!`` stops it and its
    children (multiprocessing's server and resource tracker): none of them is left, and nothing answers on the port.
    (Signalling the PID alone leaves the server child answering, orphaned.)"""
    start, stop = (
        next(c for c in doc_commands("pipelines.md") if c.startswith(prefix))
        for prefix in ("setsid kedro viz run", "kill -- -$!")
    )
    project, port = trained["project"], _free_port()
    api = f"http://127.0.0.1:{port}/api"
    pid = int(_run(["bash", "-c", f"{start.replace('4141', str(port))}\necho $!"], project).split()[-1])
    children: dict[int, str] = {}
    try:
        _wait_for(f"{api}/main", pid, project / "viz.log")
        children = _descendants(pid)
        assert os.getpgid(pid) == pid and os.getsid(pid) == pid, "setsid did not give kedro viz a group of its own"
        pipelines = {p["id"] for p in _get_json(f"{api}/main")["pipelines"]}
        tasks = {
            name: {n["name"] for n in _get_json(f"{api}/pipelines/{name}")["nodes"] if n["type"] == "task"}
            for name in ("simulate", "train")
        }
    finally:
        _run(["bash", "-c", stop.replace("$!", str(pid))], project)
        ended = _group_ended(pid)
        left = {p: c for p, c in _processes().items() if p in children or p == pid}
        for leftover in left:  # whatever the recipe left, so that no test process outlives the test
            with contextlib.suppress(ProcessLookupError):
                os.kill(leftover, signal.SIGKILL)
        if not ended:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pid, signal.SIGKILL)
    assert children, "kedro viz started no child process (its server)"
    assert ended and not left, f"kill -- -<pid> left processes of kedro viz running: {left}"
    assert _port_closed(port), f"something still answers on 127.0.0.1:{port} after kill -- -<pid>"
    assert {"simulate", "train"} <= pipelines
    assert "simulate_sets" in tasks["simulate"], tasks
    assert {"build_run_specs", "preprocess", "train", "evaluate", "report", "figures"} <= tasks["train"], tasks


@pytest.mark.slow
@pytest.mark.process
def test_bench_simulate(tmp_path):
    out = _run(
        [sys.executable, "-m", "overproj_pipeline.tools.bench", "simulate", "--set", "Set02", "--repeats", "1"],
        tmp_path,
    )
    assert re.fullmatch(r"seconds=\d+(\.\d+)?", out.strip().splitlines()[-1]), out


@pytest.mark.slow
@pytest.mark.process
def test_bench_train(tmp_path):
    out = _run(
        [
            sys.executable,
            "-m",
            "overproj_pipeline.tools.bench",
            "train",
            "--arch",
            "XS",
            "--runs",
            "2",
            "--epochs",
            "2",
        ],
        tmp_path,
    )
    assert re.fullmatch(r"ms_per_model_epoch=\d+(\.\d+)?", out.strip().splitlines()[-1]), out


@pytest.mark.slow
@pytest.mark.process
@pytest.mark.slow
@pytest.mark.process
def test_bench_numerics(tmp_path):
    """Native against portable numerics, each in its own process: one line per architecture with both times."""
    command = [sys.executable, "-m", "overproj_pipeline.tools.bench", "numerics", "--archs", "XS"]
    out = _run([*command, "--runs", "1", "--epochs", "1", "--repeats", "1"], tmp_path).strip().splitlines()
    (line,) = [x for x in out if x.startswith("XS:")]
    native, portable = (float(x) for x in re.findall(r"(?:native|portable) ([0-9.]+)", line))
    assert native > 0 and portable > 0 and f"x{portable / native:.2f}" in line, line


def test_bench_train_busy(tmp_path):
    out = (
        _run(
            [
                sys.executable,
                "-m",
                "overproj_pipeline.tools.bench",
                "train",
                "--arch",
                "XS",
                "--runs",
                "2",
                "--epochs",
                "2",
                "--busy",
                "1",
            ],
            tmp_path,
        )
        .strip()
        .splitlines()
    )
    assert sum(line.startswith("competitor pid") for line in out) == 1, out
    assert re.fullmatch(r"ms_per_model_epoch=\d+(\.\d+)?", out[-1]), out


def _results(project: Path, experiment: str = "train") -> list[dict]:
    with open(project / f"data/07_model_output/{experiment}/results.csv") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
@pytest.mark.process
def test_rerun_evaluation_only(trained):
    """``--from-nodes=train.evaluate`` re-evaluates the stored checkpoints: same numbers, no training."""
    project = trained["project"]
    before = _results(project)
    checkpoints = {p: p.stat().st_mtime_ns for p in (project / "data/06_models/train").glob("*.pt")}
    _run(
        ["kedro", "run", "--pipelines=train", "--env", "quick", "--params", SMALL_TRAIN, "--from-nodes=train.evaluate"],
        project,
    )
    after = _results(project)
    assert checkpoints and {p: p.stat().st_mtime_ns for p in checkpoints} == checkpoints  # nothing retrained
    keys = ["run_name", "test_acc", "test_ME", "test_MXE", "test_MME", "model_run_id"]
    assert [{k: r[k] for k in keys} for r in after] == [{k: r[k] for k in keys} for r in before]


@pytest.mark.slow
@pytest.mark.process
def test_reuse_false_trains_again(trained):
    project = trained["project"]
    _run(["kedro", "run", "--pipelines=train", "--env", "quick", "--params", SMALL_TRAIN], project)
    assert all(r["reused_from"] for r in _results(project)), "a second identical run reuses every model"
    _run(["kedro", "run", "--pipelines=train", "--env", "quick", "--params", f"{SMALL_TRAIN},reuse=false"], project)
    rows = _results(project)
    assert not any(r["reused_from"] for r in rows) and all(r["model_run_id"] == r["run_id"] for r in rows)


@pytest.mark.slow
@pytest.mark.process
def test_params_list_of_seeds(trained):
    """A list with commas in ``--params`` (the project's ``run`` command; Kedro's own splits it, kedro #2552)."""
    project = trained["project"]
    _run(
        ["kedro", "run", "--pipelines=train", "--env", "quick", "--params", f"{SMALL_TRAIN},train.grid.seed=[0,1]"],
        project,
    )
    with open(project / "data/07_model_output/train/results.csv") as f:
        assert sorted(int(r["seed"]) for r in csv.DictReader(f)) == [0, 1]


@pytest.mark.slow
@pytest.mark.process
def test_kedro_run_an_ablation(trained):
    project = trained["project"]
    small = (
        "ablation_deviations.epochs=2,ablation_deviations.grid.set=[Set02],ablation_deviations.grid.arch=[XS],"
        "ablation_deviations.grid.mode=[no_dev]"
    )
    _run(["kedro", "run", "--pipelines=ablation_deviations", "--env", "quick", "--params", small], project)
    tables = project / "data/08_reporting/ablation_deviations"
    assert (tables / "table6c.md").read_text().startswith("## Table 6c")
    assert not (tables / "table6a.md").exists()  # no proj_dev runs in the narrowed grid: skipped, not empty


@pytest.mark.slow
@pytest.mark.process
def test_kedro_run_qualitative_then_report(trained):
    project = trained["project"]
    _run(["kedro", "run", "--pipelines=qualitative"], project)
    assert sorted(p.name for p in (project / "data/08_reporting/qualitative/figures").glob("*.png")) == [
        "fig18_Set02.png",
        "fig21_Set02.png",
    ]
    _run(
        [
            "kedro",
            "run",
            "--pipelines=report",
            "--env",
            "quick",
            "--params",
            f"{SMALL_TRAIN},report.experiments=[train]",
        ],
        project,
    )
    md = (project / "data/08_reporting/report.md").read_text()
    assert "1 of 1 runs of the grid found in MLflow" in md
    assert "report/figures/qualitative.fig18_Set02.png" in md
    assert (project / "data/08_reporting/report/figures/qualitative.fig18_Set02.png").is_file()
    table4 = (project / "data/08_reporting/report/tables/train.table4.csv").read_text()
    assert "Set02,XS,acc" in table4 and "CRI only" in table4


@pytest.mark.slow
@pytest.mark.process
def test_fidelity_results_readme(tmp_path):
    """docs/results.md's generated sections, rebuilt from a copy of the committed results: a hand-edited cell
    reverts, and ``--check`` fails on the edited page and passes on the rebuilt one."""
    shutil.copytree(ROOT / "results", tmp_path / "results")
    shutil.copytree(ROOT / "conf/base", tmp_path / "conf/base")  # Figures 12-15 follow the experiment's layouts
    (tmp_path / "conf/local").mkdir()
    (tmp_path / "data/01_raw").mkdir(parents=True)
    shutil.copy(ROOT / "data/01_raw/paper_tables.json", tmp_path / "data/01_raw/paper_tables.json")
    text = (ROOT / "docs/results.md").read_text()
    (tmp_path / "docs").mkdir()
    train = pd.read_csv(ROOT / "results/paper_fidelity/train.csv").set_index("run_name")
    cell = f"| Set01 | {train.loc['XS-Set01-both_dev-s0', 'test_acc']:.3f} (.891) |".replace("0.", ".", 1)
    assert cell in text  # Table 4's XS cell of Set01, edited by hand below
    edited = cell.replace(cell[10:14], ".999" if cell[10:14] != ".999" else ".998")
    (tmp_path / "docs/results.md").write_text(text.replace(cell, edited))
    shutil.copy(ROOT / "docs/regression.md", tmp_path / "docs/regression.md")  # its power table is generated too
    command = [sys.executable, "-m", "overproj_pipeline.tools.fidelity_results", "readme"]
    stale = commands.run([*command, "--check"], cwd=tmp_path, env=_env())
    assert stale.returncode != 0 and "docs/results.md differs" in stale.stderr
    out = _run(command, tmp_path)
    # the rebuilt page is the committed one, which `--check` passes (tests/regression/test_committed_results.py)
    assert "generated sections updated" in out and (tmp_path / "docs/results.md").read_text() == text


DASK_COMMANDS = ("mkdir", "openssl", "dask scheduler", "dask worker", "kedro run --pipelines=train --env dask")


@pytest.mark.slow
@pytest.mark.process
def test_dask_scheduler_and_workers_train_a_grid(trained, tmp_path):
    """docs/distributed.md's commands, run as they stand on 127.0.0.1: the certificate authority and certificate
    (``openssl``), the TLS scheduler and workers (``dask scheduler``, ``dask worker``) and a run on them (the small
    grid): the local runner's metrics, over TLS."""
    project, port = trained["project"], _free_port()
    commands = [c for c in doc_commands("distributed.md") if c.startswith(DASK_COMMANDS)]
    assert len(commands) == 7, commands
    local = {
        "<scheduler-host>": "127.0.0.1",
        "<worker-host>": "127.0.0.1",
        ":8786": f":{port}",
        "--port 8786": f"--port {port}",
        "127.0.0.1:8787": "127.0.0.1:0",
    }
    for key, value in local.items():
        commands = [c.replace(key, value) for c in commands]
    *make_certificates, scheduler, worker, run = commands
    for command in make_certificates:
        _run(shlex.split(command), project)
    procs = []
    try:
        for name, command in (("scheduler", scheduler), ("worker", worker)):
            with open(tmp_path / f"{name}.log", "w") as log:
                procs.append(
                    subprocess.Popen(
                        shlex.split(command),
                        cwd=project,
                        env=_env(),
                        stdout=log,
                        stderr=subprocess.STDOUT,
                        start_new_session=True,
                    )
                )
        *run, params = shlex.split(run)
        _run([*run, f"{params},{SMALL_TRAIN},reuse=false"], project)
    finally:
        for proc in reversed(procs):
            _stop(proc)
    scheduler_log = (tmp_path / "scheduler.log").read_text()
    assert f"Scheduler at:     tls://127.0.0.1:{port}" in scheduler_log and "Receive client connection" in scheduler_log
    keep = ("run_name", "status", "test_acc", "test_ME", "best_epoch")
    assert [{k: r[k] for k in keep} for r in _results(project)] == [{k: r[k] for k in keep} for r in trained["results"]]


# --- docs/own_camera.md: annotation files -> sweep -> train -> serve ---------------------------------------------

SMALL_SWEEP = "sweep.studies=[XS],sweep.n_trials=2,sweep.parallel_trials=2,sweep.epochs=15"


@pytest.mark.slow
@pytest.mark.process
def test_own_camera_walkthrough(trained, tmp_path):
    """The walkthrough of docs/own_camera.md in a small form, in a project copy that has no simulated set: its
    Python block writes the annotation files of ``MyCam`` from a table of labels (here the labelled poses of the
    simulated Set02), a sweep of one study and a training of XS (2 epochs each) run on them, and the registered
    champion is served and asked for a projection and its zones with the page's own ``curl`` command."""
    doc = (ROOT / "docs/own_camera.md").read_text()
    commands = doc_commands("own_camera.md")
    project = _project_copy(tmp_path / "mycam")
    poses = pd.read_parquet(trained["project"] / "data/01_raw/OverheadSimIntenseye/Set02/both_dev/poses.parquet")
    columns = ["split", "x_l", "y_t", "x_r", "y_b", "proj_x", "proj_y", "width", "height"]
    poses.loc[poses["split"] != "unused", columns].to_csv(project / "labels.csv", index=False)

    (write_files,) = re.findall(r"^```python\n(.*?)^```", doc, flags=re.S | re.M)
    counts = _run([sys.executable, "-c", write_files], project)
    folder = project / "data/01_raw/annotations/MyCam"
    assert sorted(p.name for p in folder.iterdir()) == [f"coordinates_{s}.json" for s in ("test", "train", "val")]
    frame = next(iter(json.loads((folder / "coordinates_train.json").read_text()).values()))
    assert set(frame) == {"image_path", "image_dimensions", "objects", "any_labelled"} and "train" in counts

    sweep, train = (
        next(c for c in commands if c.startswith(f"kedro run --pipelines={name}")).split()
        for name in ("sweep", "own_camera")
    )
    _run([*sweep[:-1], sweep[-1].strip('"') + "," + SMALL_SWEEP], project)
    (best,) = (project / "data/06_models/sweep/best_hyperparameters.json").glob("*/best_hyperparameters.json")
    record = json.loads(best.read_text())
    assert set(record["hyperparameters"]) == {"XS"} and record["studies"]["XS"]["study_name"] == "MyCam-XS"
    _run([*train[:-1], train[-1].strip('"') + ",own_camera.grid.arch=[XS],own_camera.epochs=2"], project)
    (row,) = _results(project, "own_camera")
    assert (row["set"], row["arch"], row["status"]) == ("MyCam", "XS", "ok")
    assert row["run_name"] == "XS-MyCam-s0"  # an annotation set has no deviation modes: none in its run names
    # apart from the paper's grids: no output of `train`, no child run tagged experiment=train, titles without modes
    assert not [p for p in project.glob("data/*/train") if any(p.iterdir())]
    client = mlflow.MlflowClient(f"sqlite:///{project}/mlflow.db")
    store = [client.get_experiment_by_name("overproj_pipeline").experiment_id]
    assert client.search_runs(store, "tags.experiment = 'train'") == []
    assert [r.info.run_id for r in client.search_runs(store, "tags.experiment = 'own_camera'")] == [row["run_id"]]
    (sweep_run,) = client.search_runs(store, "tags.pipeline_names = \"['sweep']\"")
    assert sweep_run.info.status == "FINISHED" and sweep_run.data.tags.get("own_camera") == "true"
    previous = mlflow.get_tracking_uri()
    try:  # the report's Table 3 is never this sweep's
        mlflow.set_tracking_uri(f"sqlite:///{project}/mlflow.db")
        assert mlflow_store.pipeline_texts(store[0], "sweep", "tables") == ({}, "")
    finally:
        mlflow.set_tracking_uri(previous)
    tables = " ".join(p.read_text() for p in (project / "data/08_reporting/own_camera").glob("*.md"))
    assert "annotation set" in tables and "both_dev" not in tables, tables
    # the sweep's values are labelled as that sweep's: its set and its (small) budget
    assert "hyperparameters from sweep " in tables and " on MyCam, 2 trials of 15 epochs)" in tables, tables
    swept = json.loads(best.read_text())["hyperparameters"]["XS"]
    specs = pd.read_csv(project / "data/05_model_input/own_camera/run_specs.csv")
    assert specs.loc[0, "lr"] == pytest.approx(swept["lr"])  # the sweep's values, not Table 3's

    listing = next(c for c in commands if c.startswith("python -c"))
    assert row["model_run_id"] in _run(["bash", "-c", listing], project)
    serve = next(c for c in commands if c.startswith("mlflow models serve"))
    curl = next(c for c in commands if c.startswith("curl"))
    port = _free_port()
    serve = shlex.split(serve.replace("5001", str(port)))
    # no MLFLOW_TRACKING_URI: as the page says, MLflow finds the project's mlflow.db in the working folder
    with _server(serve, project, f"http://127.0.0.1:{port}/ping", tmp_path / "serve.log"):
        answer = json.loads(_run(["bash", "-c", curl.replace("5001", str(port))], project))
    (prediction,) = answer["predictions"]
    assert set(prediction) == {"proj_x", "proj_y", "zone_90_px", "zone_95_px"}
    assert all(v == v for v in prediction.values()) and 0 < prediction["zone_90_px"] <= prediction["zone_95_px"]
