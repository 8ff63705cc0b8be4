"""Benchmarks: ``python -m overproj_pipeline.tools.bench simulate`` and ``... bench train --arch M``.

Each prints its measurements and, as its last line, ``<metric>=<float>``. ``bench train --busy N`` measures
while N competing multi-threaded PyTorch processes run (how training holds up on a shared machine).
"""

from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]


def project_parameters(env: str | None = None) -> dict:
    """The parameters as the pipelines get them: the project's config loader and settings on its ``conf/``."""
    from kedro.framework.project import configure_project, settings

    configure_project("overproj_pipeline")
    loader = settings.CONFIG_LOADER_CLASS(
        conf_source=str(ROOT / settings.CONF_SOURCE), env=env, **settings.CONFIG_LOADER_ARGS
    )
    return loader["parameters"]


def simulated_set(params: dict, set_name: str) -> tuple[dict, int]:
    """One set's validated configuration (as the simulate pipeline passes it on) and its seed."""
    from overproj_pipeline.core.config import ConfigError, Simulate, validate
    from overproj_pipeline.pipelines.simulate.nodes import set_seed

    cfg = validate(Simulate, params.get("simulate"), "simulate")
    if set_name not in cfg.sets:
        raise ConfigError(f"simulate.sets has no set {set_name!r}; known: {', '.join(cfg.sets)}")
    return cfg.sets[set_name].model_dump(), set_seed(cfg.seed, set_name)


def hyperparameters(params: dict, arch: str) -> dict:
    """The preset of an architecture trained with MSE, every preset validated as the train pipeline does."""
    from overproj_pipeline.core.config import ConfigError, validate
    from overproj_pipeline.core.experiment import Hyperparameters, preset

    presets = {
        key: validate(Hyperparameters, value, f"hyperparameters.{key}")
        for key, value in (params.get("hyperparameters") or {}).items()
    }
    if arch not in presets and f"{arch}/mse" not in presets:
        raise ConfigError(f"hyperparameters has no preset for {arch!r}; known: {', '.join(presets)}")
    return preset(presets, arch, "mse").model_dump()


def bench_simulate(set_name: str, repeats: int, env: str | None = None) -> float:
    """Seconds to generate all four modes of one set (grid, visibility, deviations, split)."""
    from overproj_pipeline.core.simulation import simulate_set

    set_cfg, seed = simulated_set(project_parameters(env), set_name)
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        frames = simulate_set(set_cfg, seed)
        times.append(time.perf_counter() - start)
        print(f"run {i + 1}: {times[-1]:.3f} s, {len(frames['both_dev'])} poses per mode")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak_rss_mb={peak_mb:.0f} (whole process, imports included)")
    return statistics.median(times)


def bench_train(
    arch: str, runs: int, epochs: int, threads: int | None = None, report_every: int = 0, env: str | None = None
) -> float:
    """ms per model-epoch for ``runs`` runs of Set01 both_dev trained as one stack (Table 3 hyperparameters)."""
    from overproj_pipeline.core import cpu
    from overproj_pipeline.core.inputs import split_tables
    from overproj_pipeline.core.preprocess import model_arrays
    from overproj_pipeline.core.simulation import simulate_set
    from overproj_pipeline.core.training.bench_utils import benchmark_training

    params = project_parameters(env)
    hp = hyperparameters(params, arch)
    poses = simulate_set(*simulated_set(params, "Set01"))["both_dev"]
    parts = split_tables(poses, "train")
    (X_train, Y_train), (X_val, Y_val) = model_arrays(parts["train"], True), model_arrays(parts["val"], True)
    print(
        f"Set01 both_dev: {len(X_train)} train / {len(X_val)} val samples; {arch} {hp}; "
        f"{runs} runs x {epochs} epochs; {cpu.describe()}; --threads {threads}"
    )
    timing = benchmark_training(arch, runs, epochs, X_train, Y_train, X_val, Y_val, hp, num_threads=threads)
    if report_every:
        for i, ms in enumerate(timing.block_ms_per_model_epoch(report_every)):
            print(f"epochs {i * report_every + 1}-{min((i + 1) * report_every, epochs)}: {ms:.3f} ms per model-epoch")
    return timing.ms_per_model_epoch


COMPETITOR = """
import sys, torch
widths = [4, 64, 256, 1024, 256, 64, 2]
layers = []
for a, b in zip(widths, widths[1:]):
    layers += [torch.nn.Linear(a, b), torch.nn.ReLU()]
net = torch.nn.Sequential(*layers[:-1])
opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
x, y = torch.randn(64, 4), torch.randn(64, 2)
print("ready", torch.get_num_threads(), flush=True)
while True:
    loss = (net(x) - y).pow(2).mean()
    opt.zero_grad()
    loss.backward()
    opt.step()
"""


@contextmanager
def competitors(n: int):
    """``n`` busy processes for the duration of the block: each a multi-threaded PyTorch training loop with
    torch's default threading and the user's own OpenMP settings (like a second ``kedro run`` of old)."""
    from overproj_pipeline.core import cpu

    env = cpu.user_environment()
    procs = [
        subprocess.Popen([sys.executable, "-c", COMPETITOR], env=env, stdout=subprocess.PIPE, text=True)
        for _ in range(n)
    ]
    try:
        for p in procs:  # wait until each is importing nothing and training
            line = p.stdout.readline()
            if not line.startswith("ready"):
                raise RuntimeError(f"competitor process {p.pid} did not start (exit code {p.poll()})")
            print(
                f"competitor pid {p.pid}: torch threads {line.split()[1]}, "
                f"{cpu.WAIT_POLICY_VAR}={env.get(cpu.WAIT_POLICY_VAR, '(unset)')}"
            )
        yield procs
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m overproj_pipeline.tools.bench", description=__doc__)
    sub = parser.add_subparsers(dest="what", required=True)
    conf = argparse.ArgumentParser(add_help=False)
    conf.add_argument("--env", default=None, help="Kedro configuration environment (as kedro run --env)")
    sim = sub.add_parser("simulate", parents=[conf], help="time the simulator on one set, all four modes")
    sim.add_argument("--set", default="Set01")
    sim.add_argument("--repeats", type=int, default=5)
    train = sub.add_parser("train", parents=[conf], help="time the stacked trainer on Set01 both_dev")
    train.add_argument("--arch", default="M")
    train.add_argument("--runs", type=int, default=40)
    train.add_argument("--epochs", type=int, default=20)
    train.add_argument(
        "--busy",
        type=int,
        default=0,
        metavar="N",
        help="start N competing multi-threaded PyTorch processes during the measurement",
    )
    train.add_argument("--threads", type=int, default=None, help="training threads (default: the CPU policy)")
    train.add_argument(
        "--report-every",
        type=int,
        default=0,
        metavar="E",
        help="also print ms per model-epoch for every block of E epochs (drift check)",
    )
    args = parser.parse_args(argv)
    if args.what == "simulate":
        print(f"seconds={bench_simulate(args.set, args.repeats, args.env):.4f}")
        return
    if args.busy < 0 or args.runs < 1 or args.epochs < 1 or args.report_every < 0:
        parser.error("--busy and --report-every must be >= 0, --runs and --epochs >= 1")
    with competitors(args.busy):
        ms = bench_train(args.arch, args.runs, args.epochs, args.threads, args.report_every, args.env)
    print(f"ms_per_model_epoch={ms:.3f}")


if __name__ == "__main__":
    main()
