"""optuna-dashboard (the ``dashboard`` extra) on the sweep's journal, started and stopped as docs/pipelines.md says
in a script: it lists the studies the journal holds, with their trials and best values, shows a trial told while it
runs, writes nothing to the journal, and ``kill -- -$!`` ends its whole process group (master and worker)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time
import urllib.request
from pathlib import Path

import optuna
import pytest
from optuna.distributions import FloatDistribution
from optuna.trial import TrialState

from overproj_pipeline.tuning.settings import DEFAULT_STORAGE
from overproj_pipeline.tuning.storage import open_storage
from tests.helpers import ROOT
from tests.helpers.servers import free_port, subprocess_env

optuna.logging.set_verbosity(optuna.logging.WARNING)

# docs/pipelines.md's commands, run as they stand but on a free port
FOREGROUND = f"optuna-dashboard {DEFAULT_STORAGE} --host 127.0.0.1 --port 8080"
START = f"setsid {FOREGROUND} > dashboard.log 2>&1 &"
STOP = "kill -- -$!"
# study -> the values of its trials in order (None: a failed trial)
STUDIES = {"XS": [0.5, 0.7, None, 0.6], "M/mhoe": [0.8, 0.9]}
SPACE = {"lr": FloatDistribution(1e-4, 1e-1, log=True)}


def _tell(study, value: float | None) -> None:
    trial = study.ask(SPACE)
    if value is None:
        study.tell(trial, state=TrialState.FAIL)
    else:
        study.tell(trial, value)


def _stat(stat: Path) -> tuple[str, int]:
    """A process's state and process group, from ``/proc/<pid>/stat``."""
    state, _ppid, group = stat.read_text().rsplit(")", 1)[1].split()[:3]
    return state, int(group)


def _alive(pid: int) -> bool:
    with contextlib.suppress(OSError):
        return _stat(Path(f"/proc/{pid}/stat"))[0] not in ("Z", "X")
    return False


def _group(pgid: int) -> list[int]:
    """The live (not zombie) processes of process group ``pgid``."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError):
            state, group = _stat(stat)
            if group == pgid and state not in ("Z", "X"):
                found.append(int(stat.parent.name))
    return found


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=10) as response:
        assert response.status == 200, url
        return json.load(response)


def _detail(api: str, study_id: int) -> dict:
    return _get(f"{api}/studies/{study_id}")


def _until(check, timeout: float, what: str, log: Path | None = None):
    """``check()``'s first truthy result, polled every 0.2 s for at most ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        with contextlib.suppress(OSError):
            if result := check():
                return result
        tail = log.read_text()[-4000:] if log and log.exists() else ""
        assert time.monotonic() < deadline, f"{what} after {timeout} s; dashboard.log:\n{tail}"
        time.sleep(0.2)


def test_docs_give_these_commands():
    doc = (ROOT / "docs/pipelines.md").read_text()
    for command in ('pip install -e ".[dashboard]"', f"`{FOREGROUND}`", f"`{START}`", f"`{STOP}`"):
        assert command in doc, f"docs/pipelines.md no longer gives {command}"


@pytest.mark.slow
@pytest.mark.process
def test_dashboard_lists_the_sweeps_studies(tmp_path):
    journal = tmp_path / DEFAULT_STORAGE
    storage = open_storage(str(journal))  # the sweep's own storage: a JournalFileBackend journal
    for name, values in STUDIES.items():
        study = optuna.create_study(storage=storage, study_name=name, direction="maximize")
        for value in values:
            _tell(study, value)
    written = journal.read_bytes()
    port, log = free_port(), tmp_path / "dashboard.log"
    api = f"http://127.0.0.1:{port}/api"
    started = subprocess.run(
        ["bash", "-c", f"{START.replace('8080', str(port))}\necho $!"],
        cwd=tmp_path,
        env=subprocess_env(),
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
    )
    pid = int(started.stdout.split()[-1])
    try:

        def answers():
            assert _alive(pid), f"optuna-dashboard exited:\n{log.read_text()[-4000:]}"
            return _get(f"{api}/studies")

        listed = _until(answers, 60, f"{api}/studies did not answer", log)
        assert os.getpgid(pid) == pid, "setsid did not give optuna-dashboard a process group of its own"
        served_by = _group(pid)
        ids = {s["study_name"]: s["study_id"] for s in listed["study_summaries"]}
        assert sorted(ids) == sorted(STUDIES), listed
        for name, values in STUDIES.items():
            detail = _detail(api, ids[name])
            assert detail["name"] == name and detail["directions"] == ["maximize"]
            assert [t["state"] for t in detail["trials"]] == ["Fail" if v is None else "Complete" for v in values]
            assert [t.get("values") for t in detail["trials"]] == [None if v is None else [v] for v in values]
            assert [t["values"] for t in detail["best_trials"]] == [[max(v for v in values if v is not None)]]
        assert journal.read_bytes() == written, "the dashboard wrote to the journal it only shows"

        # a worker of a running sweep tells a new best trial: the dashboard shows it (it caches trial lists 2 s)
        _tell(optuna.load_study(study_name="XS", storage=open_storage(str(journal))), 0.95)
        xs = _until(
            lambda: len((d := _detail(api, ids["XS"]))["trials"]) > len(STUDIES["XS"]) and d,
            20,
            "the trial told while the dashboard ran did not show",
            log,
        )
        assert [t.get("values") for t in xs["trials"]][-1] == [0.95] and len(xs["trials"]) == len(STUDIES["XS"]) + 1
        assert [t["values"] for t in xs["best_trials"]] == [[0.95]]
    finally:
        subprocess.run(["bash", "-c", STOP.replace("$!", str(pid))], timeout=30)
        with contextlib.suppress(AssertionError):
            _until(lambda: not _group(pid), 20, "")
        left = _group(pid)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(pid, signal.SIGKILL)  # whatever the recipe left, so that no server outlives the test
    assert len(served_by) >= 2, f"optuna-dashboard served from no child process (gunicorn): {served_by}"
    assert not left, f"{STOP} left processes of optuna-dashboard running: {left}"
    with pytest.raises(OSError):
        urllib.request.urlopen(f"{api}/studies", timeout=5)
