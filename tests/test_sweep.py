"""The sweep library: config errors, pruning inside a stack, stacked rounds, determinism, resume, stale trials."""

from __future__ import annotations

import copy
import datetime
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pandas as pd
import pytest
import torch

import overproj_pipeline  # noqa: F401  (first: sets the CPU policy before torch loads)
from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.core.presets import presets
from overproj_pipeline.core.training import RunConfig, StackedTrainer
from overproj_pipeline.tuning import (
    settings as sweep_settings,
    storage as sweep_storage,
    summary as sweep_report,
    sweep,
)
from tests.helpers import ROOT
from tests.helpers.sweep import DATA, HYPERBAND, SMALL, SPACE, toy_data

PAPER = json.loads((ROOT / "data/01_raw/paper_tables.json").read_text())
optuna.logging.set_verbosity(optuna.logging.WARNING)


def _cfg(**changes) -> sweep.Sweep:
    return sweep_settings.validate_sweep({**copy.deepcopy(SMALL), **changes})


def _trials(storage, name="XS"):
    return optuna.load_study(study_name=name, storage=storage).get_trials(deepcopy=False)


def _journal(path: Path):
    return sweep_storage.open_storage(str(path))


# --- the trainer's pruning hook ---------------------------------------------------------------------------------


@pytest.mark.parametrize("optimizer", ["vector", "fused"])
def test_a_pruned_run_is_frozen_and_the_others_stay_bit_identical(optimizer):
    runs = [
        RunConfig(10 + k, lr, 1e-8, 1e-4, *toy_data(40, k), *toy_data(20, 9 + k))
        for k, lr in enumerate((1e-3, 5e-3, 2e-3))
    ]

    def fit(on_epoch=None):
        return StackedTrainer(runs, "S", 8, "one_cycle", epochs=6, optimizer=optimizer).fit(on_epoch=on_epoch)

    def prune_second(trainer, val_acc):
        assert val_acc.shape == (3,)
        if trainer.epoch == 2:
            trainer.prune(1, "pruned at epoch 2")

    plain, pruned = fit(), fit(prune_second)
    assert [r.status for r in pruned] == ["ok", "pruned", "ok"] and pruned[1].reason == "pruned at epoch 2"
    assert list(pruned[1].history["epoch"]) == [1, 2] and pruned[1].best_epoch <= 2
    for k in (0, 2):
        for name, tensor in plain[k].model.state_dict().items():
            assert torch.equal(tensor, pruned[k].model.state_dict()[name]), name
        pd.testing.assert_frame_equal(plain[k].history, pruned[k].history, check_exact=True)


# --- configuration ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "change, message",
    [
        ({"n_trials": None}, "sweep.n_trials is missing"),
        ({"studies": ["M", "XXL"]}, "sweep.studies.1 must be an architecture"),
        ({"studies": ["M/mae"]}, "sweep.studies.0 must be an architecture"),
        ({"studies": ["M", "M"]}, "sweep.studies lists a study twice"),
        ({"epochs": 0}, "sweep.epochs must be greater than or equal to 1"),
        ({"trials": 5}, "sweep.trials is not a known parameter"),
        (
            {"search_space": {**SPACE, "lr": {"low": 1e-3, "high": 5.0, "log": True}}},
            "sweep.search_space.lr.high must be less than or equal to 1",
        ),
        (
            {"search_space": {**SPACE, "eps": {"low": 1e-8, "high": 1e-12}}},
            "sweep.search_space.eps low (1e-08) must be",
        ),
        (
            {"search_space": {**SPACE, "weight_decay": {"low": 0.0, "high": 1e-4, "log": True}}},
            "sweep.search_space.weight_decay a log-uniform range needs low > 0",
        ),
        (
            {"search_space": {**SPACE, "scheduler": {"choices": ["one_cycle", "cosine"]}}},
            "sweep.search_space.scheduler.choices.1 must be",
        ),
        (
            {"search_space": {**SPACE, "batch_size": {"choices": [0]}}},
            "sweep.search_space.batch_size.choices.0 must be",
        ),
        ({"pruning": {"pruner": "asha"}}, "sweep.pruning.pruner must be 'hyperband', 'successive_halving', 'median'"),
        ({"pruning": {"report_every": 0}}, "sweep.pruning.report_every must be greater than or equal to 1"),
        ({"pruning": {"report_every": -5}}, "sweep.pruning.report_every must be greater than or equal to 1"),
        ({"pruning": {"report_every": 31}}, "sweep.pruning.report_every (31) must be at most sweep.epochs (30)"),
        (
            {"pruning": {"pruner": "hyperband", "report_every": 4, "min_epochs": 10}},
            "sweep.pruning.min_epochs (10) must be a multiple of sweep.pruning.report_every (4)",
        ),
        (
            {"pruning": {"pruner": "hyperband", "report_every": 5, "min_epochs": 30}},
            "sweep.pruning.min_epochs (30) must be below sweep.epochs (30)",
        ),
        ({"pruning": {"min_epoch": 10}}, "sweep.pruning.min_epoch is not a known parameter"),
        ({"n_trials": 4, "parallel_trials": 8}, "sweep.n_trials (4) is smaller than one round of study 'XS' "),
        (
            {"budgets": {"XS": {"n_trials": 2}}},
            "sweep.budgets.XS.n_trials (2) is smaller than one round of study 'XS' (sweep.parallel_trials = 8)",
        ),
        (
            {"budgets": {"XS": {"parallel_trials": 16}}},
            "sweep.n_trials (8) is smaller than one round of study 'XS' (sweep.budgets.XS.parallel_trials = 16)",
        ),
        ({"budgets": {"XXL": {"n_trials": 16}}}, "sweep.budgets.XXL: not a study; a study is an architecture"),
        ({"budgets": {"XS": {"trials": 16}}}, "sweep.budgets.XS.trials is not a known parameter"),
        ({"confirm": {"top_k": 0}}, "sweep.confirm.top_k must be greater than or equal to 1"),
    ],
)
def test_bad_config_names_its_sweep_key(change, message):
    with pytest.raises(ConfigError) as info:
        sweep_settings.validate_sweep({k: v for k, v in {**copy.deepcopy(SMALL), **change}.items() if v is not None})
    assert message in str(info.value)


def test_project_config_is_table3s_search_space_log_uniform_where_it_spans_decades():
    from overproj_pipeline.tools.bench import project_parameters

    cfg = sweep_settings.validate_sweep(project_parameters(None)["sweep"])
    merged = sweep_settings.validate_sweep(project_parameters("quick")["sweep"])
    paper = PAPER["table3_hyperparameters"]["search_space"]
    assert cfg.epochs == 5000 == project_parameters(None)["train"]["epochs"]  # trials on the real horizon
    assert cfg.pruning.pruner == "hyperband" and cfg.pruning.report_every == 50
    assert merged.n_trials < cfg.n_trials and merged.storage != cfg.storage
    assert cfg.studies == ["XS", "S", "M", "L", "XL", "M/mhoe", "linear"] and cfg.set == "Set01"
    space = cfg.search_space
    assert space.batch_size.choices == paper["batch_size"]
    for ours, theirs in (("lr", "lr"), ("eps", "adamw_eps"), ("weight_decay", "weight_decay")):
        dim = getattr(space, ours)
        assert [dim.low, dim.high] == paper[theirs] and dim.log == (dim.high / dim.low > 10), ours
    assert {s.split("_")[0] for s in space.scheduler.choices} == {"time", "reduce", "one"}


# --- studies ----------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_rounds_train_stacks_of_one_key_and_a_seeded_study_is_reproducible(monkeypatch):
    stacks = []
    train_round = sweep._train_round

    def spy(study, storage, key, trials, *args):
        stacks.append([tuple(t.params[k] for k in sweep.STACKED_HYPERPARAMETERS) for t in trials])
        return train_round(study, storage, key, trials, *args)

    monkeypatch.setattr(sweep, "_train_round", spy)
    first, second = optuna.storages.InMemoryStorage(), optuna.storages.InMemoryStorage()
    for storage in (first, second):
        sweep.run_study(storage, _cfg(n_trials=16), "XS", DATA, "digest")
    a, b = _trials(first), _trials(second)
    assert [(t.params, t.value, t.state) for t in a] == [(t.params, t.value, t.state) for t in b]
    assert len(a) == 16 and all(len(set(s)) == 1 for s in stacks) and max(map(len, stacks)) > 1
    assert sum(map(len, stacks)) == 32 and len(stacks) < 32
    states = {t.state.name for t in a}
    assert states <= {"COMPLETE", "PRUNED"} and "PRUNED" in states
    for t in a:  # the value told is the trial's best validation accuracy (or, pruned, its last report)
        assert t.intermediate_values and t.value in set(t.intermediate_values.values())
        assert t.state.name != "COMPLETE" or t.value == max(t.intermediate_values.values())
    unpruned = optuna.storages.InMemoryStorage()
    sweep.run_study(unpruned, _cfg(n_trials=16, pruning={"pruner": "none", "report_every": 1}), "XS", DATA, "digest")
    assert {t.state.name for t in _trials(unpruned)} == {"COMPLETE"}
    assert all(max(t.intermediate_values) == 30 for t in _trials(unpruned))


@pytest.mark.slow
def test_hyperband_prunes_at_its_rungs_and_trials_report_every_k_epochs():
    storage = optuna.storages.InMemoryStorage()
    cfg = _cfg(n_trials=12, epochs=60, parallel_trials=6, pruning=HYPERBAND)
    sweep.run_study(storage, cfg, "XS", DATA, "digest")
    trials = _trials(storage)
    assert len(trials) == 12
    for t in trials:  # every 5th epoch only: 12 values for a trial that ran its 60 epochs
        assert all(step % 5 == 0 for step in t.intermediate_values), t.intermediate_values
        values = [t.intermediate_values[e] for e in sorted(t.intermediate_values)]
        assert values == sorted(values)  # the best validation accuracy so far: never falls
    complete = [t for t in trials if t.state.name == "COMPLETE"]
    pruned = [t for t in trials if t.state.name == "PRUNED"]
    assert complete and pruned
    assert all(len(t.intermediate_values) == 12 and t.value == t.intermediate_values[60] for t in complete)
    assert {max(t.intermediate_values) for t in pruned} <= {10, 30}  # pruned at a rung, never in between


def test_the_best_is_chosen_on_the_mean_over_the_confirmation_seeds():
    study = optuna.create_study(direction="maximize")
    dist = sweep_settings.distributions(_cfg().search_space)
    for lr, value in ((1e-2, 0.90), (2e-2, 0.89), (3e-2, 0.70)):
        params = {"batch_size": 8, "lr": lr, "scheduler": "one_cycle", "eps": 1e-9, "weight_decay": 1e-6}
        study.add_trial(optuna.trial.create_trial(params=params, distributions=dist, value=value))
    cfg = _cfg(confirm={"top_k": 2, "seeds": [1, 2]})
    study.set_user_attr("confirm_0", {"seeds": [1, 2], "best_val_acc": [0.80, 0.82]})
    study.set_user_attr("confirm_1", {"seeds": [1, 2], "best_val_acc": [0.88, 0.87]})
    ranking = sweep.ranked(study, cfg)
    assert [r["trial"].number for r in ranking] == [1, 0]  # top 2 by value, then by their mean over 3 seeds
    assert ranking[0]["score"] == pytest.approx((0.89 + 0.88 + 0.87) / 3)
    assert sweep.best_hyperparameters(study, cfg)["lr"] == 2e-2
    assert sweep.best_hyperparameters(study, _cfg())["lr"] == 1e-2  # no confirmation: the best single trial
    stale = _cfg(confirm={"top_k": 2, "seeds": [1, 3]})  # recorded with other seeds: not a confirmation
    assert [r["values"] for r in sweep.ranked(study, stale)] == [[0.90], [0.89]]


@pytest.mark.slow
def test_confirmation_trains_the_top_trials_once_and_a_resume_trains_nothing(monkeypatch):
    storage = optuna.storages.InMemoryStorage()
    cfg = _cfg(n_trials=6, parallel_trials=6, confirm={"top_k": 2, "seeds": [3, 0, 4]})
    sweep.run_study(storage, cfg, "XS", DATA, "digest")
    study = optuna.load_study(study_name="XS", storage=storage)
    top = sweep.top_trials(study, 2)
    records = {k: v for k, v in study.user_attrs.items() if k.startswith("confirm_") and "claim" not in k}
    assert set(records) == {f"confirm_{t.number}" for t in top}
    assert all(r["seeds"] == [3, 4] and len(r["best_val_acc"]) == 2 for r in records.values())  # seed 0 is the trial's
    rerun = StackedTrainer(
        [RunConfig(3, top[0].params["lr"], top[0].params["eps"], top[0].params["weight_decay"], **DATA)],
        "XS",
        int(top[0].params["batch_size"]),
        top[0].params["scheduler"],
        epochs=cfg.epochs,
        acc_threshold=sweep.metrics.ACC_SHARE,
    ).fit()[0]
    assert records[f"confirm_{top[0].number}"]["best_val_acc"][0] == rerun.best_val_acc
    monkeypatch.setattr(sweep, "_confirm_trial", lambda *a: pytest.fail("a confirmed trial was trained again"))
    sweep.run_study(storage, cfg, "XS", DATA, "digest")


@pytest.mark.slow
def test_a_rerun_continues_the_study_without_replaying_parameters(tmp_path):
    storage = _journal(tmp_path / "s.journal")
    sweep.run_study(storage, _cfg(n_trials=6, parallel_trials=3), "XS", DATA, "digest")
    before = [t.params for t in _trials(storage)]
    sweep.run_study(storage, _cfg(n_trials=12, parallel_trials=3), "XS", DATA, "digest")
    after = _trials(storage)
    assert len(after) == 12 and [t.params for t in after[:6]] == before
    assert len({json.dumps(t.params, sort_keys=True) for t in after}) == 12
    fresh = optuna.storages.InMemoryStorage()
    sweep.run_study(fresh, _cfg(n_trials=6, parallel_trials=3), "XS", DATA, "digest")
    assert [t.params for t in _trials(fresh)] == before  # seeded: the same start, then no replay
    with pytest.raises(ConfigError, match=r"sweep.epochs: study .XS. in the storage was made with a horizon of 30 "):
        sweep.run_study(storage, _cfg(n_trials=13, epochs=5), "XS", DATA, "digest")
    with pytest.raises(ConfigError, match=r"sweep.pruning: study .XS. .* a resumed study keeps its pruner"):
        sweep.run_study(
            storage, _cfg(n_trials=13, pruning={**SMALL["pruning"], "warmup_epochs": 9}), "XS", DATA, "digest"
        )
    with pytest.raises(ConfigError, match=r"sweep.study_prefix: study .XS. .*\(data differ\)"):
        sweep.run_study(storage, _cfg(n_trials=13), "XS", DATA, "other data")


def _dead_pid() -> int:
    done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    return int(done.stdout)


@pytest.mark.process
def test_a_dead_workers_running_trial_is_failed_and_its_parameters_retried(tmp_path):
    storage, cfg = _journal(tmp_path / "s.journal"), _cfg(n_trials=4, parallel_trials=2)
    study = sweep_storage.open_study(storage, cfg, "XS", "digest")
    orphan = study.ask(sweep_settings.distributions(cfg.search_space))
    for attr, value in {
        "worker_host": os.uname().nodename,
        "worker_pid": _dead_pid(),
        "heartbeat": time.time(),
    }.items():
        orphan.set_user_attr(attr, value)
    alive = study.ask(sweep_settings.distributions(cfg.search_space))  # another host, fresh heartbeat: left alone
    alive.set_user_attr("worker_host", "elsewhere")
    alive.set_user_attr("heartbeat", time.time())
    sweep.run_study(storage, cfg, "XS", DATA, "digest")
    trials = {t.number: t for t in _trials(storage)}
    assert trials[orphan.number].state.name == "FAIL" and "stale" in trials[orphan.number].user_attrs
    assert trials[alive.number].state.name == "RUNNING"
    (retry,) = [t for t in trials.values() if t.user_attrs.get("retry_of") == orphan.number]
    assert retry.params == orphan.params and retry.state.name in ("COMPLETE", "PRUNED")
    assert sweep_storage.used_budget(optuna.load_study(study_name="XS", storage=storage)) == 4


@pytest.mark.process
def test_a_trial_left_unstamped_by_a_worker_killed_as_it_asked_is_failed_and_retried_before_the_study_ends(tmp_path):
    """A worker killed between asking a trial and stamping it leaves a RUNNING trial without owner or heartbeat:
    a later worker waits ``heartbeat_seconds`` for its stamp, then fails it, retries its parameters and ends with
    no trial RUNNING."""
    storage, cfg = _journal(tmp_path / "s.journal"), _cfg(n_trials=3, parallel_trials=3, heartbeat_seconds=1.0)
    study = sweep_storage.open_study(storage, cfg, "XS", "digest")
    bare = study.ask(sweep_settings.distributions(cfg.search_space))
    sweep.run_study(storage, cfg, "XS", DATA, "digest")
    trials = {t.number: t for t in _trials(storage)}
    assert trials[bare.number].state.name == "FAIL" and "stale" in trials[bare.number].user_attrs
    assert not [t for t in trials.values() if t.state.name in ("RUNNING", "WAITING")]
    (retry,) = [t for t in trials.values() if t.user_attrs.get("retry_of") == bare.number]
    assert retry.params == bare.params and retry.state.name in ("COMPLETE", "PRUNED")
    assert sweep_storage.used_budget(optuna.load_study(study_name="XS", storage=storage)) == 3


def test_heartbeats_decide_for_trials_of_other_hosts_and_for_unstamped_ones():
    now, cfg = time.time(), _cfg(grace_seconds=300, heartbeat_seconds=30)

    def trial(started=now, **attrs):
        frozen = optuna.trial.create_trial(state=optuna.trial.TrialState.RUNNING, user_attrs=attrs)
        frozen.datetime_start = datetime.datetime.fromtimestamp(started)
        return frozen

    assert sweep_storage._is_stale(trial(worker_host="elsewhere", heartbeat=now - 400), cfg, now)
    assert not sweep_storage._is_stale(trial(worker_host="elsewhere", heartbeat=now - 200), cfg, now)
    assert not sweep_storage._is_stale(
        trial(worker_host=os.uname().nodename, worker_pid=os.getpid(), heartbeat=0), cfg, now
    )
    assert sweep_storage._is_stale(trial(now - 40), cfg, now)  # never stamped: judged after heartbeat_seconds
    assert not sweep_storage._is_stale(trial(now - 20), cfg, now)
    assert sweep_storage._is_stale(trial(now - 40, worker_host="elsewhere"), cfg, now)


# --- results ----------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_best_hyperparameters_table3_and_plots():
    storage, cfg = optuna.storages.InMemoryStorage(), _cfg(n_trials=6, parallel_trials=6, studies=["XS", "M/mhoe"])
    for key in cfg.studies:
        sweep.run_study(storage, cfg, key, DATA, "digest")
    summary = sweep_report.studies_summary(storage, cfg)
    best = sweep_report.best_record(summary, cfg)
    xs = optuna.load_study(study_name="XS", storage=storage)
    assert best["hyperparameters"]["XS"] == {**xs.best_trial.params, "batch_size": int(xs.best_params["batch_size"])}
    assert list(summary["trials"]) == [6, 6] and best["studies"]["XS"]["best_value"] == xs.best_value
    markdown = sweep_report.table3_markdown(best, summary, PAPER)
    assert "| | XS | M/mhoe |" in markdown and "(5.81e-03)" in markdown and "(16)" in markdown
    assert f"{xs.best_value:.3f}" in markdown and "| Trials (complete / pruned / failed) | 6 (" in markdown
    images = sweep_report.study_plots(storage, cfg)
    assert set(images) == {"XS_history", "XS_importance", "M_mhoe_history", "M_mhoe_importance"}
    assert all(img.ndim == 3 and img.shape[2] == 3 and img.std() > 0 for img in images.values())


def test_presets_come_from_the_paper_or_the_latest_sweep():
    paper = {"M": {"lr": 1e-3}}
    assert presets("paper", paper, {"v/best": lambda: {}}) == (paper, "paper")
    versions = {
        "2026-01-02T00.00.00.000Z/best_hyperparameters": lambda: {"hyperparameters": {"M": {"lr": 2e-3}}},
        "2026-01-01T00.00.00.000Z/best_hyperparameters": lambda: {"hyperparameters": {"M": {"lr": 9e-3}}},
    }
    assert presets("sweep", paper, versions) == ({"M": {"lr": 2e-3}}, "sweep 2026-01-02T00.00.00.000Z")
    with pytest.raises(ConfigError, match="no sweep has finished: run `kedro run --pipelines=sweep`"):
        presets("sweep", paper, {})
    with pytest.raises(ConfigError, match="hyperparameter_source must be 'paper' or 'sweep', got 'table3'"):
        presets("table3", paper, versions)


def test_a_grid_takes_the_latest_sweep_made_for_its_sets_not_another_sets():
    """The own camera's sweep (newer) serves its grids only; the paper's Set01 sweep serves every simulated set; a
    grid no sweep was made for is refused, naming the sweeps found. The label names the set and the budget."""

    def record(lr, swept, trials=16, epochs=50):
        return lambda: {
            "hyperparameters": {"M": {"lr": lr}},
            "sweep": {"set": swept, "n_trials": trials, "epochs": epochs},
        }

    versions = {
        "2026-01-01T00.00.00.000Z/best_hyperparameters": record(1e-3, "Set01", 96, 5000),
        "2026-01-02T00.00.00.000Z/best_hyperparameters": record(2e-3, "MyCam"),
    }
    mine = ["MyCam"]
    assert presets("sweep", {}, versions, ["Set02", "Set03"], mine) == (
        {"M": {"lr": 1e-3}},
        "sweep 2026-01-01T00.00.00.000Z on Set01, 96 trials of 5000 epochs",
    )
    assert presets("sweep", {}, versions, ["MyCam"], mine) == (
        {"M": {"lr": 2e-3}},
        "sweep 2026-01-02T00.00.00.000Z on MyCam, 16 trials of 50 epochs",
    )
    with pytest.raises(
        ConfigError,
        match=r"no sweep was made for OtherCam: the sweeps found are 2026-01-02.* on MyCam; "
        r"2026-01-01.* on Set01\. Run `kedro run --pipelines=sweep",
    ):
        presets("sweep", {}, versions, ["OtherCam"], [*mine, "OtherCam"])


# --- a killed worker --------------------------------------------------------------------------------------------

WORKER = """
import sys, numpy as np, optuna
from overproj_pipeline.tuning import settings as sweep_settings
from overproj_pipeline.tuning import storage as sweep_storage
from overproj_pipeline.tuning import sweep
sys.path.insert(0, sys.argv[3])
from tests.helpers.sweep import DATA, HYPERBAND, SMALL
cfg = sweep_settings.validate_sweep(
    {**SMALL, "n_trials": 12, "epochs": int(sys.argv[2]), "parallel_trials": 4, "pruning": HYPERBAND}
)
sweep.run_study(sweep_storage.open_storage(sys.argv[1]), cfg, "XS", DATA, "digest")
"""


@pytest.mark.slow
@pytest.mark.process
def test_sigkill_mid_study_then_a_rerun_finishes_it(tmp_path):
    path = tmp_path / "s.journal"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    worker = subprocess.Popen([sys.executable, "-c", WORKER, str(path), "150", str(ROOT)], env=env)
    try:
        deadline = time.time() + 600  # imports alone take minutes on a loaded machine
        while time.time() < deadline:
            states = [t.state.name for t in _trials(_journal(path))] if path.exists() else []
            if "COMPLETE" in states and "RUNNING" in states:
                break
            assert worker.poll() is None, "the worker ended before it could be killed"
            time.sleep(0.2)
        else:
            pytest.fail("the worker never had a finished and a running trial at once")
    finally:
        worker.send_signal(signal.SIGKILL)
        worker.wait()
    before = {t.number: t for t in _trials(_journal(path))}
    killed = [n for n, t in before.items() if t.state.name == "RUNNING"]
    storage = _journal(path)
    sweep.run_study(storage, _cfg(n_trials=12, epochs=150, parallel_trials=4, pruning=HYPERBAND), "XS", DATA, "digest")
    trials = _trials(storage)
    assert killed and not [t for t in trials if t.state.name in ("RUNNING", "WAITING")]
    for n, t in before.items():  # the pruner's state: what finished before the kill is kept as it was
        if t.state.name in ("COMPLETE", "PRUNED"):
            kept = trials[n]
            assert (kept.state, kept.value, kept.system_attrs) == (t.state, t.value, t.system_attrs)
    assert any(k.startswith("completed_rung_") for t in trials for k in t.system_attrs)
    assert all(step % 5 == 0 for t in trials for step in t.intermediate_values)
    counted = [t for t in trials if "stale" not in t.user_attrs]
    assert len(counted) == 12 and all(t.state.name in ("COMPLETE", "PRUNED") for t in counted)
    assert len({json.dumps(t.params, sort_keys=True) for t in counted}) == 12
    assert sorted(t.user_attrs["retry_of"] for t in trials if "retry_of" in t.user_attrs) == killed


# --- two workers on one PostgreSQL study ------------------------------------------------------------------------


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def postgres_url():
    """A PostgreSQL server of its own (Debian's `postgresql` binaries, run as user postgres when we are root) on
    127.0.0.1, stopped afterwards; skipped, saying why, where none can be started. Password authentication
    (scram-sha-256, a random password made here) for every connection, TCP and socket: no local user connects as the
    superuser without the password."""
    import glob
    import secrets
    import shutil
    import tempfile

    try:
        import pg8000  # noqa: F401  (the driver of the storage URL)
    except ImportError:
        pytest.skip("PostgreSQL test skipped: the pg8000 driver is not installed (pip install pg8000)")
    found = shutil.which("pg_ctl") or next(iter(sorted(glob.glob("/usr/lib/postgresql/*/bin/pg_ctl"))[-1:]), None)
    if not found:
        pytest.skip("PostgreSQL test skipped: no server binaries (apt-get install postgresql)")
    bindir = Path(os.path.realpath(found)).parent
    as_user = ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []
    root = Path(tempfile.mkdtemp(prefix="overproj-pg-"))
    password, pwfile = secrets.token_urlsafe(24), root / "pwfile"
    pwfile.write_text(password + "\n")
    pwfile.chmod(0o600)
    if as_user:
        shutil.chown(root, "postgres")
        shutil.chown(pwfile, "postgres")
    port, db = _free_port(), root / "db"
    try:
        subprocess.run(
            [*as_user, bindir / "initdb", "-D", db, "-U", "postgres", "--auth=scram-sha-256", f"--pwfile={pwfile}"],
            check=True,
            capture_output=True,
            timeout=120,
        )
        pwfile.unlink()
        subprocess.run(
            [
                *as_user,
                bindir / "pg_ctl",
                "-D",
                db,
                "-l",
                root / "log",
                "-w",
                "-o",
                f"-p {port} -k {root} -c listen_addresses=127.0.0.1",
                "start",
            ],
            check=True,
            capture_output=True,
            timeout=120,
        )
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired, OSError) as err:
        shutil.rmtree(root, ignore_errors=True)
        pytest.skip(f"PostgreSQL test skipped: the server could not be started ({err})")
    try:
        yield f"postgresql+pg8000://postgres:{password}@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run([*as_user, bindir / "pg_ctl", "-D", db, "-m", "immediate", "stop"], capture_output=True)
        shutil.rmtree(root, ignore_errors=True)


@pytest.mark.slow
@pytest.mark.process
def test_the_postgresql_server_wants_the_password(postgres_url):
    """scram-sha-256 on 127.0.0.1: psql without a password, and an empty or wrong one, are refused; the URL's connects,
    and every rule of pg_hba.conf (TCP and socket) asks for the password."""
    import glob
    import shutil

    import pg8000
    from sqlalchemy.engine import make_url

    url = make_url(postgres_url)
    psql = shutil.which("psql") or next(iter(sorted(glob.glob("/usr/lib/postgresql/*/bin/psql"))[-1:]), None)
    if psql:
        env = {k: v for k, v in os.environ.items() if not k.startswith("PG")}
        done = subprocess.run(
            [psql, "-w", "-h", "127.0.0.1", "-p", str(url.port), "-U", "postgres", "-c", "SELECT 1"],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert done.returncode != 0 and "password" in done.stderr, (done.returncode, done.stdout, done.stderr)
    for password in ("", "wrong"):
        with pytest.raises(pg8000.exceptions.DatabaseError, match="password authentication failed"):
            pg8000.connect(user="postgres", host="127.0.0.1", port=url.port, database="postgres", password=password)
    connection = pg8000.connect(
        user="postgres", host="127.0.0.1", port=url.port, database="postgres", password=url.password
    )
    try:
        assert [list(row) for row in connection.run("SHOW password_encryption")] == [["scram-sha-256"]]
        assert {row[0] for row in connection.run("SELECT auth_method FROM pg_hba_file_rules")} == {"scram-sha-256"}
    finally:
        connection.close()


PG_WORKER = """
import sys
from overproj_pipeline.tuning import settings as sweep_settings
from overproj_pipeline.tuning import storage as sweep_storage
from overproj_pipeline.tuning import sweep
sys.path.insert(0, sys.argv[3])
from tests.helpers.sweep import DATA, SMALL
cfg = sweep_settings.validate_sweep({**SMALL, "n_trials": 8, "parallel_trials": 2, "worker": int(sys.argv[2])})
sweep.run_study(sweep_storage.open_storage(sys.argv[1]), cfg, "XS", DATA, "digest")
"""


@pytest.mark.slow
@pytest.mark.process
def test_two_workers_share_a_postgresql_study(postgres_url):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    workers = [
        subprocess.Popen([sys.executable, "-c", PG_WORKER, postgres_url, str(w), str(ROOT)], env=env) for w in (0, 1)
    ]
    try:
        codes = [w.wait(timeout=900) for w in workers]
    finally:  # before the server stops
        for w in workers:
            w.kill()
    assert codes == [0, 0]
    trials = _trials(sweep_storage.open_storage(postgres_url))
    counted = [t for t in trials if not any(a in t.user_attrs for a in sweep_storage.UNCOUNTED)]
    assert len(counted) == 8 and all(t.state.name in ("COMPLETE", "PRUNED") for t in counted)
    assert {t.user_attrs["worker"] for t in counted} == {0, 1}
    assert len({json.dumps(t.params, sort_keys=True) for t in counted}) == 8
    assert all(t.state.name == "FAIL" for t in trials if t not in counted)


# --- the workers benchmark ----------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.process
@pytest.mark.parametrize("storage", ["journal", "postgresql"])
def test_the_workers_benchmark_in_a_small_form(storage, request, capsys):
    from overproj_pipeline.tools import bench_sweep

    url = request.getfixturevalue("postgres_url") if storage == "postgresql" else None
    # rounds of 60 epochs (seconds, not milliseconds): on a loaded machine one worker cannot take both rounds
    # before the other, released by the same barrier, asks for its own
    argv = ["bench", "--arch", "XS", "--trials", "4", "--epochs", "60", "--parallel", "2", "--workers", "1", "2"]
    argv += ["--pruner", "none", "--report-every", "30"] + (["--storage", url] if url else [])
    bench_sweep.main(argv)
    out = capsys.readouterr().out.strip().splitlines()
    rows = [dict(kv.split("=") for kv in line.split(", ")) for line in out if line.startswith("parallel_trials=")]
    assert [r["workers"] for r in rows] == ["1", "2"] and rows[0]["trials_by_worker"] == "4"
    shares = [int(n) for n in rows[1]["trials_by_worker"].split("/")]
    assert sum(shares) == 4 and min(shares) > 0  # both workers started together and took trials
    assert all(float(r["trials_per_minute"]) > 0 for r in rows)
    ratio = float(rows[1]["trials_per_minute"]) / float(rows[0]["trials_per_minute"])
    assert out[-1].startswith("speedup=") and float(out[-1].split("=")[1]) == pytest.approx(ratio, abs=2e-3)
    header = next(line for line in out if " trials x 60 epochs, none pruning" in line)
    assert ("storage postgresql+pg8000" if url else "storage journal file") in header
