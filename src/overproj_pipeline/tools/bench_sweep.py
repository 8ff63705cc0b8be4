"""Benchmark of the sweep: trials per minute of one study, for several trials per round and for several worker
processes sharing the study (a journal file or an Optuna RDB URL such as PostgreSQL)."""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import numpy as np


def bench_sweep(
    arch: str,
    n_trials: int,
    epochs: int,
    parallel: list[int],
    workers: list[int],
    pruning: dict | None = None,
    storage: str | None = None,
    env: str | None = None,
) -> list[dict]:
    """Trials per minute of one study on Set01 both_dev (generated in memory) at the same budget (``n_trials`` x
    ``epochs``) for each ``parallel_trials`` in ``parallel`` and each number of worker processes in ``workers``.
    Each measurement has a study of its own: a fresh journal file (``storage`` None) or a fresh study name in the
    database ``storage``. ``pruning`` changes keys of the project's ``sweep.pruning``."""
    import os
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
        "budgets": {},
        "confirm": {"seeds": []},
        "pruning": {**params["sweep"]["pruning"], **(pruning or {})},
    }
    cfg = validate_sweep({**base, "parallel_trials": min(parallel)})
    print(
        f"{arch}, {n_trials} trials x {epochs} epochs, {cfg.pruning.pruner} pruning, reports every "
        f"{cfg.pruning.report_every} epochs, {cfg.threads} thread(s) per worker, storage "
        f"{'journal file' if storage is None else storage.split('://')[0]}; {cpu.describe()}",
        flush=True,
    )
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        data = os.path.join(tmp, "set01.npz")
        np.savez(data, **_bench_data(params))
        for p in parallel:
            for w in workers:
                tag = f"p{p}-w{w}"
                cfg = {**base, "parallel_trials": p}
                if storage is None:
                    cfg["storage"] = os.path.join(tmp, f"{tag}.journal")
                else:
                    cfg |= {"storage": storage, "study_prefix": f"bench-{uuid.uuid4().hex[:8]}-{tag}/"}
                rows.append(_measure(cfg, w, data, n_trials))
                row = rows[-1]
                print(", ".join(f"{k}={v:.2f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
    return rows


def _measure(cfg: dict, workers: int, data: str, n_trials: int) -> dict:
    import subprocess
    import sys

    barrier = Path(data).parent / f"barrier-{uuid.uuid4().hex[:8]}"
    barrier.mkdir()
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", BENCH_WORKER, json.dumps({**cfg, "worker": w}), data, str(barrier), str(workers)],
            stdout=subprocess.PIPE,
            text=True,
        )
        for w in range(workers)
    ]
    outputs = [proc.communicate()[0] for proc in procs]
    if any(proc.returncode != 0 for proc in procs):
        raise RuntimeError("a benchmark worker failed; its traceback is above")
    spans = [json.loads(out.strip().splitlines()[-1]) for out in outputs]  # from the common start: no imports
    seconds = max(s["end"] for s in spans) - min(s["start"] for s in spans)
    return {
        "parallel_trials": cfg["parallel_trials"],
        "workers": workers,
        "seconds": seconds,
        "trials_per_minute": 60 * n_trials / seconds,
        "trials_by_worker": "/".join(str(s["trials"]) for s in spans),
    }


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
from pathlib import Path
from overproj_pipeline.tuning import settings as sweep_settings
from overproj_pipeline.tuning import storage, sweep
cfg = sweep_settings.validate_sweep(json.loads(sys.argv[1]))
with np.load(sys.argv[2]) as data:
    arrays = {k: data[k] for k in data.files}
barrier, workers = Path(sys.argv[3]), int(sys.argv[4])
(barrier / str(cfg.worker)).touch()  # every worker imported and loaded: start together
while len(list(barrier.iterdir())) < workers:
    time.sleep(0.01)
start = time.time()
done = sweep.run_study(storage.open_storage(cfg.storage), cfg, cfg.studies[0], arrays, "bench")
print(json.dumps({"start": start, "end": time.time(), "trials": done["trials_run"]}))
"""


def main(argv: list[str] | None = None) -> None:
    """``python -m overproj_pipeline.tools.bench_sweep bench``: trials per minute of one study, for each number of
    trials per round (``--parallel``) and of worker processes (``--workers``) at the same budget."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m overproj_pipeline.tools.bench_sweep", description=main.__doc__)
    sub = parser.add_subparsers(dest="what", required=True)
    bench = sub.add_parser("bench", help="one study on Set01 both_dev, the same budget for every setting")
    bench.add_argument("--arch", default="M")
    bench.add_argument("--trials", type=int, default=32)
    bench.add_argument("--epochs", type=int, default=50)
    bench.add_argument("--parallel", type=int, nargs="+", default=[16], help="trials asked per round")
    bench.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker processes sharing the study")
    bench.add_argument("--pruner", default=None, help="sweep.pruning.pruner (default: the project's)")
    bench.add_argument("--report-every", type=int, default=None, help="sweep.pruning.report_every")
    bench.add_argument("--min-epochs", type=int, default=None, help="sweep.pruning.min_epochs")
    bench.add_argument("--storage", default=None, help="an Optuna RDB URL (default: a fresh journal file)")
    bench.add_argument("--env", default=None, help="Kedro configuration environment")
    args = parser.parse_args(argv)
    if min(args.trials, args.epochs, *args.workers, *args.parallel) < 1:
        parser.error("--trials, --epochs, --workers and --parallel must be >= 1")
    pruning = {
        k: v
        for k, v in {"pruner": args.pruner, "report_every": args.report_every, "min_epochs": args.min_epochs}.items()
        if v is not None
    }
    rows = bench_sweep(
        args.arch, args.trials, args.epochs, args.parallel, args.workers, pruning, args.storage, args.env
    )
    print(f"speedup={rows[-1]['trials_per_minute'] / rows[0]['trials_per_minute']:.3f}")


if __name__ == "__main__":
    main()
