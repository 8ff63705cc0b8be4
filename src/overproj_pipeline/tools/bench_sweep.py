"""Benchmark of the sweep: trials per minute for several trials per round against one, and for worker processes
sharing one study."""

from __future__ import annotations

import json

import numpy as np


def bench_sweep(
    arch: str, n_trials: int, epochs: int, parallel: list[int], pruning: bool, workers: int = 1, env: str | None = None
) -> list[dict]:
    """Trials per minute of one study on Set01 both_dev (generated in memory), for each ``parallel_trials`` in
    ``parallel`` at the same budget (``n_trials`` x ``epochs``); ``workers`` processes share a journal file."""
    import os
    import subprocess
    import sys
    import tempfile

    from overproj_pipeline.core import cpu
    from overproj_pipeline.tools import bench
    from overproj_pipeline.tuning.settings import validate_sweep

    params = bench.project_parameters(env)
    base = {
        **params["sweep"],
        "studies": [arch],
        "n_trials": n_trials,
        "epochs": epochs,
        "pruning": {**params["sweep"]["pruning"], "enabled": pruning},
    }
    print(
        f"{arch}, {n_trials} trials x {epochs} epochs, pruning {'on' if pruning else 'off'}, {workers} worker(s) "
        f"of {validate_sweep(base).threads} thread(s); {cpu.describe()}",
        flush=True,
    )
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        data = os.path.join(tmp, "set01.npz")
        np.savez(data, **_bench_data(params))
        for p in parallel:
            cfg = {**base, "parallel_trials": p, "storage": os.path.join(tmp, f"p{p}.journal")}
            procs = [
                subprocess.Popen(
                    [sys.executable, "-c", BENCH_WORKER, json.dumps({**cfg, "worker": w}), data],
                    stdout=subprocess.PIPE,
                    text=True,
                )
                for w in range(workers)
            ]
            outputs = [proc.communicate()[0] for proc in procs]
            if any(proc.returncode != 0 for proc in procs):
                raise RuntimeError("a benchmark worker failed; its traceback is above")
            spans = [json.loads(out.strip().splitlines()[-1]) for out in outputs]  # imports not counted
            seconds = max(end for _, end in spans) - min(start for start, _ in spans)
            row = {
                "parallel_trials": p,
                "workers": workers,
                "seconds": seconds,
                "trials_per_minute": 60 * n_trials / seconds,
            }
            print(", ".join(f"{k}={v:.2f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
            rows.append(row)
    return rows


def _bench_data(params: dict) -> dict:
    from overproj_pipeline.core.inputs import split_tables
    from overproj_pipeline.core.preprocess import model_arrays
    from overproj_pipeline.core.simulation import simulate_set
    from overproj_pipeline.tools import bench

    parts = split_tables(simulate_set(*bench.simulated_set(params, "Set01"))["both_dev"], "train")
    (X_train, Y_train), (X_val, Y_val) = model_arrays(parts["train"], True), model_arrays(parts["val"], True)
    return {"X_train": X_train, "Y_train": Y_train, "X_val": X_val, "Y_val": Y_val}


BENCH_WORKER = """
import json, sys, time, numpy as np
from overproj_pipeline.tuning import settings as sweep_settings
from overproj_pipeline.tuning import storage, sweep
cfg = sweep_settings.validate_sweep(json.loads(sys.argv[1]))
with np.load(sys.argv[2]) as data:
    arrays = {k: data[k] for k in data.files}
start = time.time()
sweep.run_study(storage.open_storage(cfg.storage), cfg, cfg.studies[0], arrays, "bench")
print(json.dumps([start, time.time()]))
"""


def main(argv: list[str] | None = None) -> None:
    """``python -m overproj_pipeline.tools.bench_sweep bench``: trials per minute, several trials per round vs one."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m overproj_pipeline.tools.bench_sweep", description=main.__doc__)
    sub = parser.add_subparsers(dest="what", required=True)
    bench = sub.add_parser("bench", help="one study on Set01 both_dev, same budget for each --parallel")
    bench.add_argument("--arch", default="M")
    bench.add_argument("--trials", type=int, default=32)
    bench.add_argument("--epochs", type=int, default=50)
    bench.add_argument("--parallel", type=int, nargs="+", default=[1, 16], help="trials asked per round")
    bench.add_argument("--workers", type=int, default=1, help="worker processes sharing the study")
    bench.add_argument("--no-pruning", action="store_true")
    bench.add_argument("--env", default=None, help="Kedro configuration environment")
    args = parser.parse_args(argv)
    if min(args.trials, args.epochs, args.workers, *args.parallel) < 1:
        parser.error("--trials, --epochs, --workers and --parallel must be >= 1")
    rows = bench_sweep(args.arch, args.trials, args.epochs, args.parallel, not args.no_pruning, args.workers, args.env)
    print(f"speedup={rows[-1]['trials_per_minute'] / rows[0]['trials_per_minute']:.3f}")


if __name__ == "__main__":
    main()
