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


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m overproj_pipeline.bench", description=__doc__)
    sub = parser.add_subparsers(dest="what", required=True)
    sim = sub.add_parser("simulate", help="time the simulator on one set, all four modes")
    sim.add_argument("--set", default="Set01")
    sim.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    if args.what == "simulate":
        print(f"seconds={bench_simulate(args.set, args.repeats):.4f}")


if __name__ == "__main__":
    main()
