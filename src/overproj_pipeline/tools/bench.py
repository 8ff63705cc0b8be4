"""Benchmarks: ``python -m overproj_pipeline.tools.bench simulate`` and ``... bench train --arch M``.

Each prints its measurements and, as its last line, ``<metric>=<float>``. ``bench train --busy N`` measures
while N competing multi-threaded PyTorch processes run (how training holds up on a shared machine);
``bench train --compare-lean`` also times a lean stock-PyTorch loop on the same runs, interleaved, and ends with
``ratio_to_lean=<float>`` (trainer / lean, medians).
"""

from __future__ import annotations

import argparse
import os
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
    arch: str,
    runs: int,
    epochs: int,
    threads: int | None = None,
    report_every: int = 0,
    env: str | None = None,
    one_stack: bool = False,
    compare_lean: bool = False,
    repeats: int = 1,
    lean_validate: bool = True,
) -> float:
    """ms per model-epoch for ``runs`` runs of Set01 both_dev (Table 3 hyperparameters), trained as one process of
    the pipeline trains them (stacks of at most ``max_runs_per_stack`` runs one after another; ``one_stack``: all
    as one stack). With ``compare_lean``, the lean stock-PyTorch loop (:func:`lean_training`) trains the same runs
    (same data, batch size, epochs, hyperparameters) in the same process, ``repeats`` times each, interleaved
    (trainer, lean, lean, trainer, ...); returns the ratio of the medians, trainer / lean."""
    from overproj_pipeline.core import cpu
    from overproj_pipeline.core.inputs import split_tables
    from overproj_pipeline.core.models import ARCHITECTURES
    from overproj_pipeline.core.preprocess import model_arrays
    from overproj_pipeline.core.simulation import simulate_set
    from overproj_pipeline.core.training.stacked import max_runs_per_stack, run_working_set_bytes
    from overproj_pipeline.tools.bench_training import benchmark_training, lean_training

    params = project_parameters(env)
    hp = hyperparameters(params, arch)
    poses = simulate_set(*simulated_set(params, "Set01"))["both_dev"]
    parts = split_tables(poses, "train")
    (X_train, Y_train), (X_val, Y_val) = model_arrays(parts["train"], True), model_arrays(parts["val"], True)
    options = {"batch_norm": hp.get("batch_norm", False), "dropout": hp.get("dropout", 0.0)}
    cap = runs if one_stack else max_runs_per_stack(ARCHITECTURES[arch], options)
    print(
        f"Set01 both_dev: {len(X_train)} train / {len(X_val)} val samples; {arch} {hp}; "
        f"{runs} runs x {epochs} epochs; {cpu.describe()}; --threads {threads}"
    )
    print(
        f"working set {run_working_set_bytes(ARCHITECTURES[arch], options) / (1 << 20):.1f} MiB per run; "
        f"stacks of at most {cap} runs{' (--one-stack)' if one_stack else ''}"
    )
    data = (X_train, Y_train, X_val, Y_val)

    def trainer() -> float:
        timing = benchmark_training(arch, runs, epochs, *data, hp, num_threads=threads, one_stack=one_stack)
        if report_every:
            for i, ms in enumerate(timing.block_ms_per_model_epoch(report_every)):
                print(
                    f"epochs {i * report_every + 1}-{min((i + 1) * report_every, epochs)}: {ms:.3f} ms per model-epoch"
                )
        return timing.ms_per_model_epoch

    def lean() -> float:
        return lean_training(
            arch, runs, epochs, *data, hp, num_threads=threads, validate=lean_validate
        ).ms_per_model_epoch

    if not compare_lean:
        times = [trainer() for _ in range(repeats)]
        if repeats > 1:
            print("trainer ms per model-epoch: " + ", ".join(f"{t:.2f}" for t in times))
        return statistics.median(times)
    got: dict[str, list[float]] = {"trainer": [], "lean": []}
    for i in range(repeats):  # ABBA order: a drift of the machine's speed hits both alike
        for name in ("trainer", "lean") if i % 2 == 0 else ("lean", "trainer"):
            got[name].append(trainer() if name == "trainer" else lean())
            print(f"repeat {i + 1} {name}: {got[name][-1]:.3f} ms per model-epoch", flush=True)
    med = {name: statistics.median(v) for name, v in got.items()}
    what = "train + validation + best copy" if lean_validate else "training steps only"
    print(f"trainer (median of {repeats}): {med['trainer']:.3f} ms per model-epoch")
    print(f"lean stock-PyTorch loop, {what} (median of {repeats}): {med['lean']:.3f} ms per model-epoch")
    print(f"ms_per_model_epoch={med['trainer']:.3f}")
    return med["trainer"] / med["lean"]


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


def bench_numerics(archs: list[str], runs: int, epochs: int, repeats: int) -> list[dict]:
    """``bench train`` for each architecture in native and in portable numerics, alternating in one sitting, each
    in a process of its own (numerics are chosen before torch loads): the median ms per model-epoch of each."""
    from overproj_pipeline.core import numerics

    base = {k: v for k, v in os.environ.items() if k not in numerics.PORTABLE_ENV and k != numerics.VAR}
    rows = []
    for arch in archs:
        times: dict[str, list[float]] = {"native": [], "portable": []}
        for _ in range(repeats):
            for mode in times:
                done = subprocess.run(
                    [sys.executable, "-m", "overproj_pipeline.tools.bench", "train", "--arch", arch]
                    + ["--runs", str(runs), "--epochs", str(epochs)],
                    env={**base, numerics.VAR: mode},
                    capture_output=True,
                    text=True,
                    check=True,
                )
                times[mode].append(float(done.stdout.strip().splitlines()[-1].split("=")[1]))
        native, portable = (statistics.median(times[m]) for m in ("native", "portable"))
        rows.append(
            {"arch": arch, "runs": runs, "native_ms": native, "portable_ms": portable, "ratio": portable / native}
        )
        print(f"{arch}: native {native:.3f}, portable {portable:.3f} ms per model-epoch, x{portable / native:.2f}")
    return rows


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
        "--one-stack", action="store_true", help="train all runs as one stack (not split by the cache budget)"
    )
    train.add_argument(
        "--compare-lean",
        action="store_true",
        help="also time a lean stock-PyTorch loop on the same runs, interleaved; last line ratio_to_lean=<float>",
    )
    train.add_argument("--lean-train-only", action="store_true", help="the lean loop without its per-epoch validation")
    train.add_argument(
        "--repeats", type=int, default=None, help="measurements of each (default 1; 3 with --compare-lean)"
    )
    train.add_argument(
        "--report-every",
        type=int,
        default=0,
        metavar="E",
        help="also print ms per model-epoch for every block of E epochs (drift check)",
    )
    num = sub.add_parser("numerics", help="native against portable numerics, side by side (ms per model-epoch)")
    num.add_argument("--archs", nargs="+", default=["XS", "M", "XL"])
    num.add_argument("--runs", type=int, default=8)
    num.add_argument("--epochs", type=int, default=10)
    num.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    if args.what == "numerics":
        bench_numerics(args.archs, args.runs, args.epochs, args.repeats)
        return
    if args.what == "simulate":
        print(f"seconds={bench_simulate(args.set, args.repeats, args.env):.4f}")
        return
    repeats = args.repeats if args.repeats is not None else 3 if args.compare_lean else 1
    if args.busy < 0 or args.runs < 1 or args.epochs < 1 or args.report_every < 0 or repeats < 1:
        parser.error("--busy and --report-every must be >= 0, --runs, --epochs and --repeats >= 1")
    with competitors(args.busy):
        value = bench_train(
            args.arch,
            args.runs,
            args.epochs,
            args.threads,
            args.report_every,
            args.env,
            one_stack=args.one_stack,
            compare_lean=args.compare_lean,
            repeats=repeats,
            lean_validate=not args.lean_train_only,
        )
    print(f"ratio_to_lean={value:.3f}" if args.compare_lean else f"ms_per_model_epoch={value:.3f}")


if __name__ == "__main__":
    main()
