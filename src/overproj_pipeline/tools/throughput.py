"""Command line of the inference-speed measurement (paper Table 12).

``python -m overproj_pipeline.tools.throughput --arch XS --batch 65536`` times the ``train`` checkpoints in
``data/`` and prints Table 12.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from overproj_pipeline.reporting.table12 import table12_markdown
from overproj_pipeline.throughput.measure import measure
from overproj_pipeline.throughput.settings import CPU_BACKENDS, CUDA_BACKENDS, SERVE, Throughput, config
from overproj_pipeline.throughput.timing import select


def _lazy_files(folder: Path, suffix: str, read: Callable[[Path], Any]) -> dict[str, Callable[[], Any]]:
    files = sorted(folder.rglob(f"*{suffix}"))
    return {str(p.relative_to(folder).with_suffix("")): (lambda p=p: read(p)) for p in files}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m overproj_pipeline.tools.throughput", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--arch", nargs="+", default=["XS"])
    parser.add_argument("--batch", nargs="+", type=int, default=[65536])
    parser.add_argument("--backends", nargs="+", default=list(CPU_BACKENDS + CUDA_BACKENDS))
    parser.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--set", default="Set01")
    parser.add_argument("--experiment", default="train")
    parser.add_argument("--data", type=Path, default=Path("data"), help="the project's data folder")
    parser.add_argument("--serve", action="store_true", help="also time the served MLflow model (sqlite:///mlflow.db)")
    args = parser.parse_args(argv)
    where = Throughput().where.model_dump(exclude_none=True) | {"arch": args.arch, "set": [args.set]}
    cfg = config(
        {
            "where": where,
            "backends": args.backends,
            "batch_sizes": args.batch,
            "threads": args.threads,
            "warmup": args.warmup,
            "iterations": args.iterations,
            "rounds": args.rounds,
            "serve": {"enabled": args.serve},
        }
    )
    checkpoints = _lazy_files(
        args.data / "06_models" / args.experiment, ".pt", lambda p: torch.load(p, weights_only=True)
    )
    inputs = _lazy_files(
        args.data / "05_model_input" / args.experiment, ".npz", lambda p: dict(np.load(p, allow_pickle=False))
    )
    if args.serve:
        import mlflow

        mlflow.set_tracking_uri(os.environ.get("MLFLOW_TRACKING_URI", "sqlite:///mlflow.db"))
    table = measure(select(checkpoints, inputs, cfg.where.model_dump(exclude_none=True), args.experiment), cfg)
    paper = (
        json.loads((args.data / "01_raw" / "paper_tables.json").read_text())
        if (args.data / "01_raw" / "paper_tables.json").is_file()
        else {}
    )
    print(table12_markdown(table, paper))
    cpu_rows = table[(table["device"] == "cpu") & (table["backend"] != SERVE)]
    best = cpu_rows[cpu_rows["batch"] == cpu_rows["batch"].max()]["samples_per_ms"].max()
    print(f"samples_per_ms={best:.1f}")


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    main()
