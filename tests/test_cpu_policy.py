"""The CPU policy: passive OpenMP waiting set before torch loads, explicit thread counts, the busy benchmark."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch

from overproj_pipeline.core import cpu
from overproj_pipeline.core.training.stacked import RunConfig, StackedTrainer, train_stack
from overproj_pipeline.tools.bench_training import TrainingTiming, benchmark_training, synthetic_set

HP = {"batch_size": 16, "lr": 5.81e-3, "scheduler": "one_cycle", "eps": 1.43e-10, "weight_decay": 1.52e-5}


def _spin_count_seen_by_libgomp(code: str, env: dict) -> int:
    """How long idle OpenMP threads spin, as libgomp reports it at its start, in a fresh interpreter.

    0 means passive waiting; libgomp's default is 300000 and ACTIVE is far larger.
    """
    env = {**env, "OMP_DISPLAY_ENV": "VERBOSE"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    line = next(ln for ln in out.stderr.splitlines() if "GOMP_SPINCOUNT" in ln)
    return int(line.split("=")[1].strip().strip("'"))


@pytest.mark.slow
@pytest.mark.process
def test_package_import_makes_libgomp_wait_passively():
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    code = "import overproj_pipeline, torch; torch.ones(2, 2) @ torch.ones(2, 2)"
    assert _spin_count_seen_by_libgomp(code, env) == 0
    # without the package, libgomp keeps its default (spin, then sleep): the policy is ours, not the machine's
    assert _spin_count_seen_by_libgomp("import torch; torch.ones(2, 2) @ torch.ones(2, 2)", env) > 0


@pytest.mark.slow
@pytest.mark.process
def test_a_users_wait_policy_is_kept():
    env = {**os.environ, "OMP_WAIT_POLICY": "ACTIVE"}
    assert _spin_count_seen_by_libgomp("import overproj_pipeline, torch; torch.ones(1)", env) > 300000


def test_late_import_warns(monkeypatch):
    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    with pytest.warns(RuntimeWarning, match="torch was imported before overproj_pipeline"):
        cpu.set_wait_policy()  # torch is loaded in this test process
    assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE"


def test_user_environment_drops_only_our_policy(monkeypatch):
    monkeypatch.setattr(cpu, "_USER_WAIT_POLICY", None)
    monkeypatch.setenv("OMP_WAIT_POLICY", "PASSIVE")
    assert "OMP_WAIT_POLICY" not in cpu.user_environment()
    monkeypatch.setattr(cpu, "_USER_WAIT_POLICY", "ACTIVE")
    assert cpu.user_environment()["OMP_WAIT_POLICY"] == "ACTIVE"


def test_thread_and_worker_counts(monkeypatch):
    monkeypatch.delenv(cpu.THREADS_VAR, raising=False)
    monkeypatch.delenv(cpu.WORKERS_VAR, raising=False)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 3, 5})
    assert cpu.training_threads() == 1 and cpu.training_threads(4) == 4
    assert cpu.training_workers() == 3 and cpu.training_workers(1) == 1
    monkeypatch.setenv(cpu.THREADS_VAR, "2")
    monkeypatch.setenv(cpu.WORKERS_VAR, "5")
    assert cpu.training_threads() == 2 and cpu.training_workers() == 5
    monkeypatch.setenv(cpu.THREADS_VAR, "two")
    with pytest.raises(ValueError, match="OVERPROJ_NUM_THREADS must be a positive integer, got 'two'"):
        cpu.training_threads()
    with pytest.raises(ValueError, match="workers must be >= 1"):
        cpu.training_workers(0)


def test_stacks_train_single_threaded_unless_asked(monkeypatch):
    monkeypatch.delenv(cpu.THREADS_VAR, raising=False)
    X, Y, Xv, Yv = synthetic_set(20, 10)
    runs = [RunConfig(seed=0, lr=1e-3, eps=1e-8, weight_decay=0.0, X_train=X, Y_train=Y, X_val=Xv, Y_val=Yv)]
    assert StackedTrainer(runs, "XL", 8, "one_cycle").num_threads == 1
    assert StackedTrainer(runs, "XS", 8, "one_cycle", num_threads=2).num_threads == 2
    monkeypatch.setenv(cpu.THREADS_VAR, "3")
    assert StackedTrainer(runs, "XL", 8, "one_cycle").num_threads == 3


def _xl_runs(n: int) -> list[RunConfig]:
    X, Y, Xv, Yv = synthetic_set(120, 40)
    return [
        RunConfig(
            seed=s,
            lr=1e-3,
            eps=1e-8,
            weight_decay=1e-5,
            X_train=X[: 60 + 20 * s],
            Y_train=Y[: 60 + 20 * s],
            X_val=Xv,
            Y_val=Yv,
        )
        for s in range(n)
    ]


@pytest.mark.slow
@pytest.mark.process
def test_worker_processes_give_the_numbers_of_one_stack():
    """An XL stack split over two worker processes: every run's weights, history and best epoch as in one stack."""
    one = train_stack(_xl_runs(3), "XL", 8, "one_cycle", epochs=3, workers=1)
    two = train_stack(_xl_runs(3), "XL", 8, "one_cycle", epochs=3, workers=2)
    assert [r.best_epoch for r in one] == [r.best_epoch for r in two]
    for a, b in zip(one, two):
        assert all(torch.equal(p, q) for p, q in zip(a.model.state_dict().values(), b.model.state_dict().values()))
        assert a.history.equals(b.history) and a.steps == b.steps
    assert [r.steps for r in one] == [3 * 8, 3 * 10, 3 * 13]  # ceil(60/8), ceil(80/8), ceil(100/8) steps per epoch


def test_small_stacks_stay_in_process(monkeypatch):
    from overproj_pipeline.core.training import stacked

    def no_workers(jobs, on_progress=None):
        raise AssertionError("a small stack must not start worker processes")

    monkeypatch.setattr(stacked, "run_workers", no_workers)
    X, Y, Xv, Yv = synthetic_set(40, 20)
    runs = [
        RunConfig(seed=s, lr=1e-3, eps=1e-8, weight_decay=0.0, X_train=X, Y_train=Y, X_val=Xv, Y_val=Yv)
        for s in range(4)
    ]
    assert len(train_stack(runs, "M", 8, "one_cycle", epochs=1, workers=2)) == 4
    with pytest.raises(AssertionError, match="must not start worker"):  # while a large one does
        train_stack(_xl_runs(2), "XL", 8, "one_cycle", epochs=1, workers=2)


@pytest.mark.slow
@pytest.mark.process
def test_a_failing_worker_is_reported():
    from overproj_pipeline.core.training.workers import run_workers

    with pytest.raises(RuntimeError, match=r"training worker \(pid \d+\) failed with exit code 1"):
        run_workers([("not a job",)])


def test_benchmark_timing_covers_every_epoch():
    timing = benchmark_training("XS", 2, 5, *synthetic_set(40, 30), HP)
    assert len(timing.epoch_s) == 5 and timing.runs == 2
    total_ms = (timing.setup_s + sum(timing.epoch_s)) * 1e3
    assert timing.ms_per_model_epoch == pytest.approx(total_ms / 10)
    blocks = timing.block_ms_per_model_epoch(2)  # epochs 1-2, 3-4, 5
    assert len(blocks) == 3 and blocks[2] == pytest.approx(timing.epoch_s[4] * 1e3 / 2)


def test_block_means():
    t = TrainingTiming(runs=2, setup_s=1.0, epoch_s=[0.2, 0.4, 0.6])
    assert t.block_ms_per_model_epoch(2) == pytest.approx([150.0, 300.0])
    assert t.ms_per_model_epoch == pytest.approx(2200 / 6)


@pytest.mark.slow
@pytest.mark.process
def test_bench_busy_starts_and_stops_competitors():
    """``bench train --busy 1`` runs a default-threaded competitor and leaves no process behind."""
    out = subprocess.run(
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
            "3",
            "--busy",
            "1",
            "--report-every",
            "2",
        ],
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
        env={k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"},
    )
    lines = out.stdout.splitlines()
    competitor = next(ln for ln in lines if ln.startswith("competitor pid"))
    assert "OMP_WAIT_POLICY=(unset)" in competitor  # the competitor spins as a default-threaded process does
    assert "OMP_WAIT_POLICY=PASSIVE" in next(ln for ln in lines if ln.startswith("Set01"))  # the bench does not
    pid = int(competitor.split()[2].rstrip(":"))
    assert [ln.split(":")[0] for ln in lines if ln.startswith("epochs ")] == ["epochs 1-2", "epochs 3-3"]
    assert lines[-1].startswith("ms_per_model_epoch=") and float(lines[-1].split("=")[1]) > 0
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_a_progress_line_tells_epochs_elapsed_and_time_left(caplog):
    from overproj_pipeline.core.training.progress import Progress

    now = [0.0]
    progress = Progress("stack 5/5 (XL x5 mse)", 2000, every=60, clock=lambda: now[0])
    with caplog.at_level("INFO", logger="overproj_pipeline.core.training.progress"):
        for t, done in ((30, 0.2), (75, 0.25), (100, 0.3), (150, 0.75), (300, 1.0)):
            now[0] = t
            progress(done)
    assert caplog.messages == [
        "stack 5/5 (XL x5 mse): epoch 500 of 2000 (25 %), 1 min 15 s elapsed, about 3 min 45 s left",
        "stack 5/5 (XL x5 mse): epoch 1500 of 2000 (75 %), 2 min 30 s elapsed, about 50 s left",
    ]


@pytest.mark.slow
@pytest.mark.process
def test_a_stack_on_worker_processes_reports_its_progress():
    shares = []
    train_stack(_xl_runs(2), "XL", 8, "one_cycle", epochs=40, workers=2, on_progress=shares.append)
    assert shares and max(shares) > 0 and all(0 <= s <= 1 for s in shares), shares
