"""Waiting for runs that other processes train: one whose process is gone is trained here, and the others are
still waited for (none is dropped)."""

from __future__ import annotations

from overproj_pipeline.core import runs


class Tracker:
    """Run "a" is still trained by another process; run "b"'s process is gone; nothing finished."""

    def find_finished(self, key):
        return None

    def find_running(self, key, before=None):
        return "run-a" if key == "key-a" else None

    def owner(self, run_id):
        return "process 1 on host"


def test_a_run_whose_process_is_gone_comes_back_with_those_still_trained_elsewhere(monkeypatch):
    monkeypatch.setattr(runs, "WAIT_POLL_S", 0.0)
    rows = {"a": {"run_name": "a"}, "b": {"run_name": "b"}}
    elsewhere = {"a": (rows["a"], "run-a"), "b": (rows["b"], "run-b")}
    reused, pending = runs._await_others(elsewhere, {"a": "key-a", "b": "key-b"}, Tracker(), {}, {})
    assert reused == {} and [r["run_name"] for r in pending] == ["b", "a"]  # b to train here, a still to settle
