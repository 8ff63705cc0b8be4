"""The zygote that forks the tests' ``kedro`` commands (tests/helpers/zygote.py): a forked command is a process of
its own that answers as a started one, and a command whose start would differ is started."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys

import pytest

from tests.helpers import commands, zygote
from tests.helpers.servers import subprocess_env

PROBE = [sys.executable, "-m", "tests.helpers.zygote", "--probe"]


@pytest.fixture(autouse=True)
def _forking(monkeypatch):
    """These tests are of the forking itself: on even where ``OVERPROJ_TEST_ZYGOTE=0`` turns it off for the rest."""
    monkeypatch.delenv(commands.SWITCH, raising=False)


@pytest.fixture
def probe_forked(monkeypatch):
    """The probe module may be forked (only ``kedro`` and the project's tools may, otherwise)."""
    monkeypatch.setattr(zygote, "MODULES", (*zygote.MODULES, "tests.helpers.zygote"))


def _plain(text: str) -> str:
    """Output without what differs between two runs of one command: the times of its log lines; and the warnings
    that imports show, which are in the zygote's log instead (tests/helpers/zygote.py)."""
    text = re.sub(r"\[\d\d/\d\d/\d\d \d\d:\d\d:\d\d\]", "[time]", text)
    return re.sub(r"^\[time\] WARNING .*?\(py\.warnings\)\n", "", text, flags=re.M | re.S)


@pytest.mark.process
def test_a_forked_kedro_command_answers_as_a_started_one(project):
    args = ["kedro", "run", "--pipelines=typo"]
    env = subprocess_env(COLUMNS="400")
    proc = commands.popen(args, cwd=project, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    assert isinstance(proc, zygote.ForkedProcess) and proc.wait(60) == 1
    forked = commands.run(args, cwd=project, env=env, timeout=60)
    started = subprocess.run(args, cwd=project, env=env, capture_output=True, text=True, timeout=120)
    assert (forked.returncode, _plain(forked.stderr)) == (started.returncode, _plain(started.stderr))
    assert _plain(forked.stdout) == _plain(started.stdout)
    assert "no pipeline named 'typo'" in forked.stderr and "logging configuration" in forked.stdout


@pytest.mark.process
def test_a_forked_command_has_its_own_pid_folder_arguments_and_call_time_environment(tmp_path, probe_forked):
    done = commands.run([*PROBE, "0"], cwd=tmp_path, env=subprocess_env(OVERPROJ_PROGRESS_S="0.5"), timeout=60)
    seen = json.loads(done.stdout.splitlines()[-1])  # after Kedro's line about its logging file
    assert done.returncode == 0 and seen["pid"] not in (commands.zygote().proc.pid, os.getpid())
    assert seen["cwd"] == str(tmp_path) and seen["argv"][1:] == ["--probe", "0"]
    assert seen["env"]["OVERPROJ_PROGRESS_S"] == "0.5" and "MLFLOW_TRACKING_URI" not in seen["env"]


@pytest.mark.process
def test_a_signal_ends_a_forked_command_as_it_ends_a_started_one(tmp_path, probe_forked):
    with open(tmp_path / "out", "w") as out:
        proc = commands.popen([*PROBE, "60"], cwd=tmp_path, env=subprocess_env(), stdout=out)
    assert isinstance(proc, zygote.ForkedProcess)
    with pytest.raises(subprocess.TimeoutExpired):
        proc.wait(0.5)
    assert proc.poll() is None
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(30) == -signal.SIGTERM and proc.poll() == -signal.SIGTERM
    with pytest.raises(subprocess.TimeoutExpired):  # run's timeout kills the command, as subprocess.run's does
        commands.run([*PROBE, "60"], cwd=tmp_path, env=subprocess_env(), timeout=0.5)


def test_a_command_whose_start_would_differ_is_started():
    z = commands.zygote()
    env = subprocess_env()
    assert z.accepts(["kedro", "run"], env) and z.accepts([sys.executable, "-m", "kedro", "run"], env)
    assert z.accepts(["kedro", "run"], {**env, "PYTEST_CURRENT_TEST": "another test", "COLUMNS": "400"})
    # read at import time: numerics, threads, Kedro's logging file; and commands that are not kedro or a tool
    for other in ({**env, "OVERPROJ_NUMERICS": "native"}, {**env, "OMP_NUM_THREADS": "2"}, {**env, "X": "1"}):
        assert not z.accepts(["kedro", "run"], other)
    assert not z.accepts([sys.executable, "-c", "pass"], env) and not z.accepts(["mlflow", "ui"], env)
    assert not z.accepts([sys.executable, "-m", "overproj_pipeline.tools.bench", "simulate"], env)  # no Kedro
    assert isinstance(commands.popen([sys.executable, "-c", "pass"], cwd=".", env=env), subprocess.Popen)


def test_a_changed_environment_gets_a_zygote_of_its_own(tmp_path, monkeypatch, probe_forked):
    """A variable set in this process after the zygote started (as a Kedro session sets MLflow's) gets a new
    zygote, so that the commands started with the new environment are forked again; the old one ends when the
    commands it forked have."""
    first = commands.zygote()
    with open(tmp_path / "out", "w") as out:
        running = commands.popen([*PROBE, "60"], cwd=tmp_path, env=subprocess_env(), stdout=out)
    monkeypatch.setenv("MLFLOW_DISABLE_TELEMETRY", "probe")
    second = commands.zygote()
    assert second is not first and second.accepts(["kedro", "run"], subprocess_env())
    assert not first.accepts(["kedro", "run"], subprocess_env())
    assert running.poll() is None and first.proc.poll() is None  # the old zygote stays while its command runs
    running.kill()
    assert running.wait(30) == -signal.SIGKILL
    commands.zygote()
    assert first.proc.poll() is not None  # and ends after
