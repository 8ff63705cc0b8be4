"""Benchmarks: ``python -m overproj_pipeline.bench simulate`` and ``... bench train --arch M``.

Each prints its measurements and, as its last line, ``<metric>=<float>``.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]


def _simulate_params() -> dict:
    return yaml.safe_load((ROOT / "conf/base/parameters_simulate.yml").read_text())["simulate"]


def bench_simulate(set_name: str, repeats: int) -> float:
    """Seconds to generate all four modes of one set (grid, visibility, deviations, split)."""
    from overproj_pipeline.pipelines.simulate.nodes import set_seed
    from overproj_pipeline.simulation import simulate_set

    params = _simulate_params()
    set_cfg, seed = params["sets"][set_name], set_seed(params["seed"], set_name)
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        frames = simulate_set(set_cfg, seed)
        times.append(time.perf_counter() - start)
        print(f"run {i + 1}: {times[-1]:.3f} s, {len(frames['both_dev'])} poses per mode")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak_rss_mb={peak_mb:.0f} (whole process, imports included)")
    return statistics.median(times)


def bench_train(arch: str, runs: int, epochs: int) -> float:
    """ms per model-epoch for ``runs`` runs of Set01 both_dev trained as one stack (Table 3 hyperparameters)."""
    from overproj_pipeline.grid import split_tables
    from overproj_pipeline.pipelines.simulate.nodes import set_seed
    from overproj_pipeline.preprocess import model_arrays
    from overproj_pipeline.simulation import simulate_set
    from overproj_pipeline.training.bench_utils import benchmark_training

    params = _simulate_params()
    poses = simulate_set(params["sets"]["Set01"], set_seed(params["seed"], "Set01"))["both_dev"]
    parts = split_tables(poses, "train")
    (X_train, Y_train), (X_val, Y_val) = model_arrays(parts["train"], True), model_arrays(parts["val"], True)
    hp = yaml.safe_load((ROOT / "conf/base/parameters.yml").read_text())["hyperparameters"][arch]
    print(f"Set01 both_dev: {len(X_train)} train / {len(X_val)} val samples; {arch} {hp}; "
          f"{runs} runs x {epochs} epochs, torch threads={__import__('torch').get_num_threads()}")
    return benchmark_training(arch, runs, epochs, X_train, Y_train, X_val, Y_val, hp)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m overproj_pipeline.bench", description=__doc__)
    sub = parser.add_subparsers(dest="what", required=True)
    sim = sub.add_parser("simulate", help="time the simulator on one set, all four modes")
    sim.add_argument("--set", default="Set01")
    sim.add_argument("--repeats", type=int, default=5)
    train = sub.add_parser("train", help="time the stacked trainer on Set01 both_dev")
    train.add_argument("--arch", default="M")
    train.add_argument("--runs", type=int, default=40)
    train.add_argument("--epochs", type=int, default=20)
    args = parser.parse_args(argv)
    if args.what == "simulate":
        print(f"seconds={bench_simulate(args.set, args.repeats):.4f}")
    else:
        print(f"ms_per_model_epoch={bench_train(args.arch, args.runs, args.epochs):.3f}")


if __name__ == "__main__":
    main()
