"""Regression with power on any machine: cheap probes whose numbers move with real changes and barely with the CPU.

The ``ci`` profile's metrics come from hundreds of epochs, after which other CPU kernels give other numbers, so on a
machine whose fingerprint differs from the baseline's they can only be compared with wide tolerances. The probes
here keep the signal and drop that noise:

- **identical data everywhere**: a small committed set (``--data``, by default ``tests/regression/probe_data.csv``:
  298 train, 300 val, 300 test poses of Set01 both_dev), so no CPU-dependent simulation feeds the training probes;
- **short, paired training**: each preset (read from the project's parameters, so a changed preset is a changed
  probe) trains :data:`EPOCHS` epochs with the seeds :data:`SEEDS`; the same seed on the same data diverges only at
  rounding level across kernels in so few epochs, while a changed learning rate, batch size, scheduler, dropout or
  target moves the whole trajectory. Statistics per seed: the validation loss after epochs 5, 10 and 20, the test
  mean pixel error and the mean signed test error in x and y (pixels). All are continuous: an accuracy is not one,
  because a single validation sample near the threshold flips under other kernels (seen: XL's best validation
  accuracy moved by 1/300 under ``MKL_CBWR=COMPATIBLE`` with ``ATEN_CPU_CAPABILITY=default``);
- **an invariant**: the checkpoint kept is the epoch of best validation accuracy (lowest validation loss among
  ties), checked on :data:`CHECKPOINT_EPOCHS`-epoch runs (a count of violations, 0 on every machine);
- **the simulator**: each set simulated on a coarse grid, the spread of its box and projection deviations (a
  distribution over thousands of poses: a few poses that flip visibility on another CPU barely move it).

:func:`compare` is exact when the baseline's fingerprint equals this machine's; otherwise each statistic's largest
deviation over the seeds must stay below its threshold, :data:`SAFETY` times the largest deviation measured under
the calibration kernels (:data:`CALIBRATION`), at least the floor of its kind. ``python -m
overproj_pipeline.tools.power measure`` reruns the whole measurement: the baseline, the calibration, the injected
changes (:data:`CHANGES`) and the controls (:data:`CONTROLS`), each in a process of its own, and writes the baseline
(``--baseline``, by default ``tests/regression/power_baseline.json``) and the table (``--csv``, by default
``results/regression/power.csv``). Every path is an argument, relative to the working folder (the project's root).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from overproj_pipeline.tools import bench, regression

# where the committed files live, relative to the project's root: the command line's defaults
PROBE_DATA = Path("tests/regression/probe_data.csv")
BASELINE = Path("tests/regression/power_baseline.json")
POWER_CSV = Path("results/regression/power.csv")
SEEDS = (0, 1, 2, 3)
EPOCHS = 20
LOSS_EPOCHS = (5, 10, 20)
CHECKPOINT_EPOCHS = 150
SIM_Z_COUNT = 6  # depths of the coarse simulation grid (the sets' own x, height and rotation ranges)
SAFETY = 10.0
# A statistic's kind: how its deviation is measured (relative to the baseline, or absolute) and its floor.
FLOORS = {"relative": 1e-4, "absolute_px": 1e-3}
FLOORS |= {"count": 0.0}  # accuracies: a share of a fixed test set, moved only by a whole sample
KINDS = {"val_loss": "relative", "test_ME": "relative", "signed": "absolute_px", "test_acc": "count"}
KINDS |= {"test_MXE": "relative", "test_MME": "relative", "test_MME_ref": "relative"}
KINDS |= {"bbox_sigma": "relative", "proj_sigma": "relative"}
PORTABLE = {"OVERPROJ_NUMERICS": "portable"}  # the probes' numerics: the same numbers on every x86-64 CPU
# "another machine" for the changes: the settings that change which machine code numpy, OpenBLAS, MKL and glibc run
# here, in portable numerics (the ci profile's test uses the same ones). Portable numerics now pin numpy's dispatch
# themselves (core/numerics.PORTABLE_ENV replaces this NPY_DISABLE_CPU_FEATURES), so numpy's part is the same here.
STAND_IN = PORTABLE | {
    "NPY_DISABLE_CPU_FEATURES": "X86_V3",
    "OPENBLAS_CORETYPE": "Prescott",
    "MKL_ENABLE_INSTRUCTIONS": "SSE4_2",
    "GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX",
}
# the thresholds of the tolerance path, kept for native numerics: native runs under other MKL and ATen kernels
CALIBRATION = {
    "mkl_compatible": {"OVERPROJ_NUMERICS": "native", "MKL_CBWR": "COMPATIBLE"},
    "aten_default": {"OVERPROJ_NUMERICS": "native", "ATEN_CPU_CAPABILITY": "default"},
}
CONTROLS = {
    "exact rerun": PORTABLE,
    "numpy at its X86_V2 baseline": PORTABLE | {"NPY_DISABLE_CPU_FEATURES": "X86_V3"},
    "OpenBLAS Prescott kernel": PORTABLE | {"OPENBLAS_CORETYPE": "Prescott"},
    "MKL_ENABLE_INSTRUCTIONS=SSE4_2": PORTABLE | {"MKL_ENABLE_INSTRUCTIONS": "SSE4_2"},
    "glibc without its AVX2 and FMA variants": PORTABLE | {"GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX"},
    "all of them (the stand-in)": STAND_IN,
}


# --- the probes ---------------------------------------------------------------------------------------------------


def make_probe_data(params: dict) -> pd.DataFrame:
    """The committed probe set: Set01 both_dev's train split and the first 300 poses of its val and test splits."""
    from overproj_pipeline.core.inputs import split_tables
    from overproj_pipeline.core.preprocess import BOX, PROJ
    from overproj_pipeline.core.simulation import simulate_set

    cfg, seed = bench.simulated_set(params, "Set01")
    parts = split_tables(simulate_set(cfg, seed, modes=("both_dev",))["both_dev"], "train")
    keep = ["split", *BOX, *PROJ, "width", "height"]
    frames = [parts["train"], parts["val"].iloc[:300], parts["test"].iloc[:300]]
    return pd.concat([f[keep] for f in frames], ignore_index=True)


def _probe_specs(params: dict) -> list[dict]:
    """The training probes: every preset of the project (with MSE, and M with MHOE), and M with the smallest
    dropout of the regularisation ablation's grid."""
    from overproj_pipeline.core.config import validate
    from overproj_pipeline.core.experiment import Hyperparameters, validate_experiment

    presets = {
        k: validate(Hyperparameters, v, f"hyperparameters.{k}").model_dump()
        for k, v in params["hyperparameters"].items()
    }
    specs = []
    for key, hp in presets.items():
        arch, _, loss = key.partition("/")
        specs.append({"name": key, "arch": arch, "loss": loss or "mse", "hp": hp, "dropout": 0.0})
    reg = validate_experiment("ablation_regularization", params["ablation_regularization"])
    dropouts = sorted({d for g in reg.grid for d in g.dropout if d > 0})
    if dropouts:
        specs.append(
            {
                "name": "M/dropout",
                "arch": "M",
                "loss": "mse",
                "hp": presets["M"],
                "dropout": dropouts[0],
            }
        )
    return specs


def _arrays(data: pd.DataFrame) -> dict:
    from overproj_pipeline.core.preprocess import BOX, PROJ, model_arrays

    out = {}
    for split in ("train", "val", "test"):
        part = data[data["split"] == split]
        out[f"X_{split}"], out[f"Y_{split}"] = model_arrays(part, True)
        out[f"boxes_{split}"], out[f"proj_{split}"] = part[BOX].to_numpy(), part[PROJ].to_numpy()
    out["width"], out["height"] = int(data["width"].iloc[0]), int(data["height"].iloc[0])
    return out


def _train(spec: dict, arrays: dict, epochs: int):
    from overproj_pipeline.core import metrics
    from overproj_pipeline.core.models import ARCHITECTURES
    from overproj_pipeline.core.training.stacked import RunConfig, StackedTrainer

    hp = spec["hp"]
    data = {k: arrays[k] for k in ("X_train", "Y_train", "X_val", "Y_val")}
    runs = [RunConfig(seed, hp["lr"], hp["eps"], hp["weight_decay"], **data) for seed in SEEDS]
    trainer = StackedTrainer(
        runs,
        ARCHITECTURES[spec["arch"]],
        hp["batch_size"],
        hp["scheduler"],
        loss=spec["loss"],
        epochs=epochs,
        dropout=spec["dropout"],
        acc_threshold=metrics.ACC_SHARE,
        num_threads=None,
    )
    return trainer.fit()


def training_probes(params: dict, data: pd.DataFrame) -> dict[str, list[float]]:
    """``{probe/statistic: one value per seed}`` of every training probe."""
    from overproj_pipeline.core import metrics
    from overproj_pipeline.core.evaluation import predict

    arrays, stats = _arrays(data), {}
    arrays["camera"] = dict(params["simulate"]["sets"]["Set01"]["camera"])  # the probe set's camera (MME, MME_ref)
    for spec in _probe_specs(params):
        results = _train(spec, arrays, EPOCHS)
        name = spec["name"]
        for e in LOSS_EPOCHS:
            stats[f"{name}/val_loss@{e}"] = [float(r.history.set_index("epoch").loc[e, "val_loss"]) for r in results]
        predicted = [predict(r.model, arrays["boxes_test"], arrays["width"], arrays["height"], True) for r in results]
        errors = [p[2] - arrays["proj_test"] for p in predicted]
        outputs = [p[1] for p in predicted]
        true, (w, h) = arrays["proj_test"], (arrays["width"], arrays["height"])
        scores = [  # every reported metric, as the pipeline computes it (core.metrics.METRICS)
            metrics.all_scores(
                metrics.Predictions(e + true, true, arrays["X_test"], out, arrays["Y_test"], w, h, arrays["camera"])
            )
            for e, out in zip(errors, outputs)
        ]
        for m in scores[0]:
            stats[f"{name}/test_{m}"] = [s[m] for s in scores]
        signed = [metrics.signed_errors(e + true, true) for e in errors]
        stats[f"{name}/signed_x"] = [s[0] for s in signed]
        stats[f"{name}/signed_y"] = [s[1] for s in signed]
    return stats


def checkpoint_violations(params: dict, data: pd.DataFrame) -> list[str]:
    """Runs whose kept checkpoint is not the epoch of best validation accuracy (lowest loss among ties)."""
    spec = next(s for s in _probe_specs(params) if s["name"] == "XS")
    bad = []
    for seed, r in zip(SEEDS, _train(spec, _arrays(data), CHECKPOINT_EPOCHS)):
        h = r.history
        ties = h[h["val_acc"] == h["val_acc"].max()]
        expected = int(ties.loc[ties["val_loss"].idxmin(), "epoch"])
        if r.best_epoch != expected:
            bad.append(f"XS seed {seed}: kept epoch {r.best_epoch}, best validation accuracy at epoch {expected}")
    return bad


def simulator_probes(params: dict) -> dict[str, list[float]]:
    """``{<set>/bbox_sigma, <set>/proj_sigma: [value]}``: the spread of each set's deviations on a coarse grid."""
    from overproj_pipeline.core.preprocess import BOX, PROJ
    from overproj_pipeline.core.simulation import simulate_set

    stats = {}
    for name in params["simulate"]["sets"]:
        cfg, seed = bench.simulated_set(params, name)
        cfg["grid"]["z"]["count"] = SIM_Z_COUNT
        frames = simulate_set(cfg, seed, modes=("no_dev", "bbox_dev", "proj_dev"))
        base = frames["no_dev"]
        stats[f"{name}/bbox_sigma"] = [float((frames["bbox_dev"][BOX] - base[BOX]).to_numpy().std())]
        stats[f"{name}/proj_sigma"] = [float((frames["proj_dev"][PROJ] - base[PROJ]).to_numpy().std())]
    return stats


def run_probes(data: pd.DataFrame, params: dict | None = None) -> dict:
    """Every probe on this machine, on the probe ``data`` (:func:`read_probe_data`): ``{"stats": {name: [values]},
    "violations": [...], "fingerprint": ...}``."""
    params = params or bench.project_parameters(None)
    start = time.perf_counter()
    stats = {**training_probes(params, data), **simulator_probes(params)}
    violations = checkpoint_violations(params, data)
    return {
        "stats": stats,
        "violations": violations,
        "fingerprint": regression.fingerprint(),
        "seconds": time.perf_counter() - start,
    }


def read_probe_data(path: Path) -> pd.DataFrame:
    """The probe set at ``path`` (``make-data`` writes it); a missing file is an error naming it."""
    if not Path(path).is_file():
        raise FileNotFoundError(
            f"{path}: no probe data (write it with `python -m overproj_pipeline.tools.power make-data`)"
        )
    return pd.read_csv(path)


# --- the comparison -----------------------------------------------------------------------------------------------


def stat_kind(name: str) -> str:
    stat = name.rsplit("/", 1)[1].split("@")[0]
    return KINDS["signed"] if stat.startswith("signed") else KINDS[stat]


def deviation(name: str, base: list[float], now: list[float]) -> float:
    """The largest deviation over the seeds, relative to the baseline's value or absolute (by the statistic's kind)."""
    b, n = np.asarray(base, float), np.asarray(now, float)
    if b.shape != n.shape:
        return float("inf")
    d = np.abs(n - b)
    if stat_kind(name) == "relative":
        d = d / np.maximum(np.abs(b), 1e-12)
    d = np.where(np.isnan(b) & np.isnan(n), 0.0, d)
    return float(np.nan_to_num(d, nan=np.inf).max())


def thresholds(baseline: dict, calibrations: list[dict]) -> dict[str, float]:
    """Each statistic's threshold: :data:`SAFETY` x its largest deviation under the calibration runs, at least the
    floor of its kind."""
    out = {}
    for name, base in baseline["stats"].items():
        worst = max((deviation(name, base, c["stats"].get(name, [])) for c in calibrations), default=0.0)
        out[name] = max(SAFETY * worst, FLOORS[stat_kind(name)])
    return out


def compare(baseline: dict, now: dict, exact: bool | None = None) -> dict:
    """The verdict on ``now`` against ``baseline`` (with its ``thresholds``): exact when the fingerprints match
    (or ``exact`` says so), else within the thresholds. ``failures`` names each check, statistic, threshold and the
    seeds behind it; ``worst`` is the statistic nearest (or furthest past) its threshold."""
    if exact is None:
        mode = regression.comparison_mode(baseline["fingerprint"], now["fingerprint"])
        exact = mode in ("exact", "portable")
    failures, worst = [], {"name": None, "statistic": 0.0, "threshold": 0.0, "ratio": -1.0}
    for name, base in baseline["stats"].items():
        value = deviation(name, base, now["stats"].get(name, []))
        limit = 0.0 if exact else baseline["thresholds"][name]
        if exact and stat_kind(name) == "relative":
            limit = regression.PORTABLE_RTOL  # two portable runs: floats equal to 1e-12 relative (bit for bit here)
        ratio = value / limit if limit else (np.inf if value else 0.0)
        if ratio > worst["ratio"]:
            worst = {"name": name, "statistic": value, "threshold": limit, "ratio": ratio}
        if value > limit:
            seeds = "set" if "sigma" in name else f"seeds {list(SEEDS)}"
            failures.append(
                f"{name}: largest {'relative ' if stat_kind(name) == 'relative' else ''}deviation {value:.3g} over "
                f"{seeds} > threshold {limit:.3g} ({'exact' if exact else 'other fingerprint'}; baseline {base}, "
                f"now {now['stats'].get(name)})"
            )
    for v in now["violations"]:
        failures.append(f"checkpoint rule: {v} (threshold: no violation)")
    if now["violations"]:
        worst = {
            "name": "checkpoint rule",
            "statistic": float(len(now["violations"])),
            "threshold": 0.0,
            "ratio": np.inf,
        }
    return {"exact": exact, "caught": bool(failures), "failures": failures, "worst": worst}


# --- the measurement ----------------------------------------------------------------------------------------------


def _patch_lr(factor: float, put=setattr) -> None:
    from overproj_pipeline.core.training import stacked

    init = stacked.StackedTrainer.__init__

    def patched(self, runs, *args, **kwargs):
        runs = [stacked.RunConfig(**{**r.__dict__, "lr": r.lr * factor}) for r in runs]
        init(self, runs, *args, **kwargs)

    put(stacked.StackedTrainer, "__init__", patched)


def _patch_ct_shift(px: float, put=setattr) -> None:
    from overproj_pipeline.core import preprocess

    encode = preprocess.encode_targets

    def shifted(boxes, proj, width, height, transform):
        targets = encode(boxes, proj, width, height, transform)
        if transform:
            targets = (targets + np.float32(px / preprocess.diagonal(width, height))).astype(np.float32)
        return targets

    put(preprocess, "encode_targets", shifted)


def _patch_checkpoint_by_loss(put=setattr) -> None:
    """The best checkpoint chosen by validation loss alone (the trainer's selection rule swapped)."""
    from overproj_pipeline.core.training import stacked

    def better(self, val_loss, val_acc):
        return val_loss < self.best_loss

    put(stacked.StackedTrainer, "better", better)


def _wrap(module, name: str, make, put=setattr) -> None:
    """Replace ``module.name`` by ``make(original)``."""
    put(module, name, make(getattr(module, name)))


def _metric_change(name: str):
    """A change to how one reported metric is computed (core/metrics.py), as a ``put``-taking patch."""
    from overproj_pipeline.core import metrics

    def pixel(key, fn):
        def patch(put=setattr):
            changed = replace(metrics.METRICS[key], compute=lambda p: float(fn(p.errors)))
            put(metrics, "METRICS", {**metrics.METRICS, key: changed})

        return patch

    def no_distortion(original):
        return lambda pred, true, camera_cfg: original(pred, true, {**camera_cfg, "k1": 0.0, "k2": 0.0})

    def floor_lookup(original):
        return lambda t, x, w, h: np.floor(original(t, x, w, h) - 0.5)

    def flipped(original):
        return lambda pred, true: tuple(-v for v in original(pred, true))

    return {
        "acc": lambda put=setattr: put(metrics, "ACC_SHARE", metrics.ACC_SHARE * 1.1),
        "ME": pixel("ME", np.median),
        "MXE": pixel("MXE", lambda e: np.percentile(e, 99)),
        "MME": lambda put=setattr: _wrap(metrics, "metric_error", no_distortion, put),
        "MME_ref": lambda put=setattr: _wrap(metrics, "reference_lookup_pixels", floor_lookup, put),
        "signed": lambda put=setattr: _wrap(metrics, "signed_errors", flipped, put),
    }[name]


PRESETS = ("XS", "S", "M", "L", "XL", "linear", "M/mhoe")


def _preset_change(preset: str, key: str, value) -> Callable[[dict], None]:
    def change(params: dict) -> None:
        hp = params["hyperparameters"][preset]
        hp[key] = value(hp[key])

    return change


def unmoved_reason(params: dict, change: str) -> str:
    """Why a change moves no number, where the arithmetic says so (else a plain statement)."""
    for preset in PRESETS:
        if change == f"{preset} weight decay x 1.1":
            hp = params["hyperparameters"][preset]
            step = float(hp["lr"]) * float(hp["weight_decay"]) * 1.1
            if step < 2.0**-25:
                return (
                    f"decoupled decay multiplies the weights by 1 - lr*wd = 1 - {step:.2g} at most, which is 1.0 in "
                    "float32 (below half its last bit, 2^-25) before and after the change"
                )
    return "no probe statistic moved on this machine"


def _set_param(params: dict, path: str, value) -> None:
    node = params
    *head, last = path.split(".")
    for key in head:
        node = node[int(key)] if isinstance(node, list) else node[key]
    node[last] = value


def _dropout_012(params: dict) -> None:
    grids = params["ablation_regularization"]["grid"]
    for grid in grids if isinstance(grids, list) else [grids]:
        if "dropout" in grid:
            grid["dropout"] = [0.12 if d == 0.1 else d for d in grid["dropout"]]


# name -> (what it does to the code, what it does to the parameters); a code change takes a setattr-like ``put``
CHANGES: dict[str, tuple[Callable[..., None] | None, Callable[[dict], None] | None]] = {
    "learning rate x 1.1 (the trainer)": (lambda put=setattr: _patch_lr(1.1, put), None),
    "M batch size 8 -> 16": (None, lambda p: _set_param(p, "hyperparameters.M.batch_size", 16)),
    "XS scheduler one-cycle -> time-based decay": (
        None,
        lambda p: _set_param(p, "hyperparameters.XS.scheduler", "time_based_decay"),
    ),
    "CT target shifted by 1 px": (lambda put=setattr: _patch_ct_shift(1.0, put), None),
    "dropout 0.10 -> 0.12 (the dropout runs)": (None, _dropout_012),
    "best checkpoint by validation loss": (_patch_checkpoint_by_loss, None),
    "Set03 annotation sigma x 1.2": (
        None,
        lambda p: _set_param(
            p, "simulate.sets.Set03.sigma", {k: v * 1.2 for k, v in p["simulate"]["sets"]["Set03"]["sigma"].items()}
        ),
    ),
    "accuracy threshold x 1.1 (test_acc)": (_metric_change("acc"), None),
    "ME as the median error (test_ME)": (_metric_change("ME"), None),
    "MXE as the 99th percentile (test_MXE)": (_metric_change("MXE"), None),
    "MME without the lens distortion (test_MME)": (_metric_change("MME"), None),
    "MME_ref lookup by floor, not round (test_MME_ref)": (_metric_change("MME_ref"), None),
    "signed error as truth minus prediction": (_metric_change("signed"), None),
}
for _p in PRESETS:  # every preset: one step of batch size, and weight decay x 1.1
    CHANGES[f"{_p} batch size x 2"] = (None, _preset_change(_p, "batch_size", lambda b: int(b) * 2))
    CHANGES[f"{_p} weight decay x 1.1"] = (None, _preset_change(_p, "weight_decay", lambda w: float(w) * 1.1))


def probe_main(change: str | None, out: Path, data: Path) -> None:
    """One probe run in this process on the probe set at ``data``, with ``change`` applied (a key of
    :data:`CHANGES`); writes ``out``."""
    params = bench.project_parameters(None)
    if change:
        code, config = CHANGES[change]
        if code:
            code()
        if config:
            config(params)
    result = run_probes(read_probe_data(data), params)
    out.write_text(json.dumps(result))


def _run(change: str | None, env: dict, tmp: Path, tag: str, data: Path) -> dict:
    """One probe process (``change`` under ``env``); a finished result of the same change and environment already in
    ``tmp`` (a ``--work`` folder of an interrupted measurement) is read instead."""
    out = tmp / f"{tag}.json"
    if out.is_file():
        kept = json.loads(out.read_text())
        if kept.get("run") == {"change": change, "env": env}:
            return kept
    partial = out.with_suffix(".partial")
    command = [
        sys.executable,
        "-m",
        "overproj_pipeline.tools.power",
        "probe",
        "--out",
        str(partial),
        "--data",
        str(data),
    ]
    if change:
        command += ["--change", change]
    from overproj_pipeline.core import numerics

    drop = {*regression.NUMERIC_ENV, *numerics.PORTABLE_ENV, numerics.VAR, *STAND_IN}
    clean = {k: v for k, v in os.environ.items() if k not in drop}
    done = subprocess.run(command, env={**clean, **env}, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"probe run {tag} failed:\n{done.stderr[-4000:]}")
    result = json.loads(partial.read_text()) | {"run": {"change": change, "env": env}}
    partial.write_text(json.dumps(result))
    partial.replace(out)
    return result


def measure(data: Path, baseline_path: Path, csv_path: Path, jobs: int = 2, work: Path | None = None) -> pd.DataFrame:
    """The whole measurement on the probe set at ``data``: baseline, calibration, every change (same machine and the
    stand-in) and control, ``jobs`` probe processes at a time; writes ``baseline_path`` and ``csv_path``. With
    ``work``, each probe's result is kept there and a rerun after an interruption reuses the finished ones."""
    data = Path(data).resolve()  # the probe processes may start elsewhere
    from concurrent.futures import ThreadPoolExecutor

    runs = {"baseline": (None, PORTABLE)}
    runs |= {f"cal-{name}": (None, env) for name, env in CALIBRATION.items()}
    for i, name in enumerate(CHANGES):
        runs |= {f"change{i}": (name, PORTABLE), f"change{i}-other": (name, STAND_IN)}
    runs |= {f"control{i}": (None, env) for i, env in enumerate(CONTROLS.values())}
    started = time.time()
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(jobs) as pool:
        folder = Path(work) if work else Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        futures = {tag: pool.submit(_run, change, env, folder, tag, data) for tag, (change, env) in runs.items()}
        done = {tag: f.result() for tag, f in futures.items()}
    done = {tag: {k: v for k, v in r.items() if k != "run"} for tag, r in done.items()}
    baseline = done["baseline"]
    baseline["thresholds"] = thresholds(baseline, [done[f"cal-{name}"] for name in CALIBRATION])
    baseline |= {"calibration": CALIBRATION, "safety": SAFETY, "floors": FLOORS}
    rows, params = [], bench.project_parameters(None)
    for i, name in enumerate(CHANGES):
        same = compare(baseline, done[f"change{i}"], exact=True)
        other = compare(baseline, done[f"change{i}-other"])
        unmoved = not same["caught"] and done[f"change{i}"]["stats"] == baseline["stats"]
        rows.append(_row("change", name, same, other, unmoved_reason(params, name) if unmoved else None))
    for i, (name, env) in enumerate(CONTROLS.items()):
        same = compare(baseline, done[f"control{i}"], exact=True) if env == PORTABLE else None
        rows.append(_row("control", name, same, compare(baseline, done[f"control{i}"])))
    baseline["measured"] = {
        "minutes": round((time.time() - started) / 60, 1),
        "jobs": jobs,
        "stand_in": STAND_IN,
        "date": time.strftime("%Y-%m-%d", time.gmtime()),
    }
    Path(baseline_path).write_text(json.dumps(baseline, indent=1) + "\n")
    table = pd.DataFrame(rows)
    Path(csv_path).parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(csv_path, index=False)
    return table


NO_NUMBER_MOVED = "no number moved"


def _row(kind: str, name: str, same: dict | None, other: dict, unmoved: str | None = None) -> dict:
    """One row of power.csv; a change that moves no number says so (and why, in ``statistic``)."""
    w = other["worst"]
    return {
        "kind": kind,
        "name": name,
        "caught_same_fingerprint": NO_NUMBER_MOVED if unmoved else ("n/a" if same is None else same["caught"]),
        "caught_other_fingerprint": NO_NUMBER_MOVED if unmoved else other["caught"],
        "statistic": unmoved or f"{w['name']}: {w['statistic']:.4g}",
        "threshold": f"{w['threshold']:.4g}",
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m overproj_pipeline.tools.power", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    meas = sub.add_parser("measure", help="rerun the whole power measurement; writes the baseline and power.csv")
    meas.add_argument("--jobs", type=int, default=2, help="probe processes at a time")
    meas.add_argument("--work", type=Path, default=None, help="keep each probe's result here (a rerun resumes)")
    meas.add_argument("--csv", type=Path, default=POWER_CSV, help=f"the table to write (default {POWER_CSV})")
    probe = sub.add_parser("probe", help="run the probes once here (optionally with one injected change)")
    probe.add_argument("--out", type=Path, required=True)
    probe.add_argument("--change", choices=list(CHANGES), default=None)
    make = sub.add_parser("make-data", help="write the probe set from the simulator")
    check = sub.add_parser("check", help="compare this machine's probes with the committed baseline")
    for command in (meas, probe, make, check):
        command.add_argument("--data", type=Path, default=PROBE_DATA, help=f"the probe set (default {PROBE_DATA})")
    for command in (meas, check):
        command.add_argument("--baseline", type=Path, default=BASELINE, help=f"the baseline (default {BASELINE})")
    args = parser.parse_args(argv)
    if args.command == "measure":
        print(measure(args.data, args.baseline, args.csv, args.jobs, args.work).to_markdown(index=False))
    elif args.command == "probe":
        probe_main(args.change, args.out, args.data)
    elif args.command == "make-data":
        make_probe_data(bench.project_parameters(None)).to_csv(args.data, index=False, float_format="%.17g")
        print(args.data)
    else:
        verdict = compare(json.loads(args.baseline.read_text()), run_probes(read_probe_data(args.data)))
        print("\n".join(verdict["failures"]) or f"no regression ({'exact' if verdict['exact'] else 'thresholds'})")
        raise SystemExit(1 if verdict["caught"] else 0)


if __name__ == "__main__":
    main()
