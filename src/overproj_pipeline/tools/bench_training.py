"""Timing helpers for the stacked trainer: a benchmark stack and the lean reference loop it is compared with
(``python -m overproj_pipeline.tools.bench train``)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from overproj_pipeline.core.metrics import ACC_SHARE
from overproj_pipeline.core.models import ARCHITECTURES, OverProjNet
from overproj_pipeline.core.training.adamw import BETA1, BETA2
from overproj_pipeline.core.training.losses import LOSS_POWERS
from overproj_pipeline.core.training.schedules import CYCLED_BETA1, one_cycle_beta1, step_lr
from overproj_pipeline.core.training.stacked import (
    RunConfig,
    StackedTrainer,
    max_runs_per_stack,
    stack_chunks,
    torch_threads,
)


def synthetic_set(n_train: int = 298, n_val: int = 747, seed: int = 0):
    """Random data of Set01's shapes: normalised boxes [n, 4] -> projection near the box bottom [n, 2]."""
    rng = np.random.default_rng(seed)

    def make(n):
        x0, y0 = rng.uniform(0.0, 0.8, n), rng.uniform(0.0, 0.8, n)
        w, h = rng.uniform(0.02, 0.2, n), rng.uniform(0.02, 0.2, n)
        X = np.stack([x0, y0, x0 + w, y0 + h], 1)
        Y = np.stack([x0 + w / 2, y0 + h + 0.05 * h], 1) + rng.normal(0, 0.002, (n, 2))
        return X.astype(np.float32), Y.astype(np.float32)

    return (*make(n_train), *make(n_val))


@dataclass
class TrainingTiming:
    """Wall time of a benchmark stack: setup (building the stack) and every epoch (training + validation)."""

    runs: int
    setup_s: float
    epoch_s: list[float]

    @property
    def ms_per_model_epoch(self) -> float:
        """Everything, setup included, per run and epoch."""
        return (self.setup_s + sum(self.epoch_s)) * 1e3 / (self.runs * len(self.epoch_s))

    def block_ms_per_model_epoch(self, block: int) -> list[float]:
        """ms per model-epoch of consecutive blocks of ``block`` epochs (a drift check over long runs)."""
        return [
            sum(self.epoch_s[i : i + block]) * 1e3 / (self.runs * len(self.epoch_s[i : i + block]))
            for i in range(0, len(self.epoch_s), block)
        ]


def benchmark_training(
    arch: str,
    runs: int,
    epochs: int,
    X_train,
    Y_train,
    X_val,
    Y_val,
    hp: dict,
    num_threads: int | None = None,
    one_stack: bool = False,
    stack_bytes: int | None = None,
) -> TrainingTiming:
    """Train ``runs`` seeds of one configuration, timing the setup and each epoch.

    The runs are trained as one process of the pipeline trains them: in stacks of at most
    :func:`~overproj_pipeline.core.training.stacked.max_runs_per_stack` runs (the per-worker cache share, or
    ``stack_bytes``), one stack after another; ``one_stack`` trains them all as one stack instead. ``setup_s`` is
    the time to build the stacks, ``epoch_s[e]`` the time of epoch e summed over the stacks.
    ``hp`` holds batch_size, lr, scheduler, eps, weight_decay and optionally loss, batch_norm, dropout.
    ``num_threads`` as in :class:`StackedTrainer` (None: the project's CPU policy).
    """
    configs = [
        RunConfig(
            seed=s,
            lr=hp["lr"],
            eps=hp["eps"],
            weight_decay=hp["weight_decay"],
            X_train=X_train,
            Y_train=Y_train,
            X_val=X_val,
            Y_val=Y_val,
        )
        for s in range(runs)
    ]
    options = {
        "loss": hp.get("loss", "mse"),
        "epochs": epochs,
        "batch_norm": hp.get("batch_norm", False),
        "dropout": hp.get("dropout", 0.0),
        "num_threads": num_threads,
    }
    cap = runs if one_stack else max_runs_per_stack(ARCHITECTURES[arch], options, stack_bytes)
    setup, times = 0.0, [0.0] * epochs
    for chunk in stack_chunks(runs, cap):
        start = time.perf_counter()
        trainer = StackedTrainer(
            [configs[i] for i in chunk], ARCHITECTURES[arch], hp["batch_size"], hp["scheduler"], **options
        )
        setup += time.perf_counter() - start
        for e in range(epochs):
            t0 = time.perf_counter()
            trainer.fit_epoch()
            times[e] += time.perf_counter() - t0
    return TrainingTiming(runs, setup, times)


def lean_training(
    arch: str,
    runs: int,
    epochs: int,
    X_train,
    Y_train,
    X_val,
    Y_val,
    hp: dict,
    num_threads: int | None = None,
    validate: bool = True,
    models: list | None = None,
) -> TrainingTiming:
    """The same training in a lean single-run loop of stock PyTorch, for comparison: ``runs`` seeds one after another.

    Per run: torch's default initialisation (as the trainer's), per epoch a fresh ``randperm`` and batches of
    ``hp["batch_size"]`` gathered by index; forward with ``addmm`` + ``relu_``, the loss gradient and backward by
    hand (``mm``, ``threshold_backward``, ``sum``), one ``torch._fused_adamw_`` call over all parameters per step
    with the scheduler's lr (and cycled beta1) of that step; with ``validate`` (default) the validation forward
    (``addmm``), its loss and accuracy every epoch and a copy of the best weights, as the trainer does. Not done:
    masking, NaN checks, the trainer's once-per-epoch zeroing of tiny moments, history. Nets without BatchNorm or
    dropout only; ``reduce_on_plateau`` keeps its base lr. ``setup_s`` covers building the net. ``models``, if
    given, receives each run's final weights as an OverProjNet (a check that the loop trains what the trainer does).
    """
    if hp.get("batch_norm") or hp.get("dropout"):
        raise ValueError("the lean loop has no BatchNorm or dropout")
    power, B = LOSS_POWERS[hp.get("loss", "mse")], int(hp["batch_size"])
    X, Y = (
        torch.from_numpy(np.ascontiguousarray(X_train, np.float32)),
        torch.from_numpy(np.ascontiguousarray(Y_train, np.float32)),
    )
    Xv, Yv = (
        torch.from_numpy(np.ascontiguousarray(X_val, np.float32)),
        torch.from_numpy(np.ascontiguousarray(Y_val, np.float32)),
    )
    n, n_out = len(X), Y.shape[1]
    steps_per_epoch = -(-n // B)
    total = epochs * steps_per_epoch
    t = np.arange(total)
    lrs = step_lr(hp["scheduler"], hp["lr"], t, total).tolist() if hp["scheduler"] != "reduce_on_plateau" else None
    beta1s = one_cycle_beta1(t, total).tolist() if hp["scheduler"] in CYCLED_BETA1 else [BETA1] * total
    setup, times = 0.0, [0.0] * epochs
    with torch_threads(num_threads if num_threads is not None else 1), torch.no_grad():
        for seed in range(runs):
            start = time.perf_counter()
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                model = OverProjNet(ARCHITECTURES[arch])
            linears = [m for m in model.net if isinstance(m, torch.nn.Linear)]
            W = [m.weight.detach().clone() for m in linears]
            b = [m.bias.detach().clone() for m in linears]
            gW, gb = [torch.zeros_like(w) for w in W], [torch.zeros_like(x) for x in b]
            params, grads = W + b, gW + gb
            exp_avg, exp_avg_sq = [torch.zeros_like(p) for p in params], [torch.zeros_like(p) for p in params]
            state_steps = [torch.zeros((), dtype=torch.float32) for _ in params]
            best = [p.clone() for p in params]
            best_acc, best_loss = -1.0, float("inf")
            gen = torch.Generator().manual_seed(seed)
            step = 0
            setup += time.perf_counter() - start
            for e in range(epochs):
                t0 = time.perf_counter()
                perm = torch.randperm(n, generator=gen)
                for i in range(0, n, B):
                    rows = perm[i : i + B]
                    h, acts = X[rows], []
                    for li in range(len(W)):
                        acts.append(h)
                        h = torch.addmm(b[li], h, W[li].t())
                        if li < len(W) - 1:
                            h.relu_()
                    d = h.sub_(Y[rows])
                    scale = power / (len(rows) * n_out)
                    dz = d.mul_(scale) if power == 2 else (d * d).mul_(d).mul_(scale)
                    for li in range(len(W) - 1, -1, -1):
                        torch.mm(dz.t(), acts[li], out=gW[li])
                        torch.sum(dz, 0, out=gb[li])
                        if li > 0:
                            dz = torch.ops.aten.threshold_backward.default(torch.mm(dz, W[li]), acts[li], 0.0)
                    torch._foreach_add_(state_steps, 1)
                    lr = lrs[step] if lrs is not None else hp["lr"]
                    torch._fused_adamw_(
                        params,
                        grads,
                        exp_avg,
                        exp_avg_sq,
                        [],
                        state_steps,
                        amsgrad=False,
                        lr=lr,
                        beta1=beta1s[step],
                        beta2=BETA2,
                        weight_decay=float(hp["weight_decay"]),
                        eps=float(hp["eps"]),
                        maximize=False,
                        grad_scale=None,
                        found_inf=None,
                    )
                    step += 1
                if validate:
                    h = Xv
                    for li in range(len(W)):
                        h = torch.addmm(b[li], h, W[li].t())
                        if li < len(W) - 1:
                            h.relu_()
                    d = h.sub_(Yv)
                    loss = float(d.abs().pow_(power).mean())
                    acc = float((d.square().sum(1).sqrt() <= ACC_SHARE).double().mean())
                    if acc > best_acc or (acc == best_acc and loss < best_loss):
                        best_acc, best_loss = acc, loss
                        torch._foreach_copy_(best, params)
                times[e] += time.perf_counter() - t0
            if models is not None:
                for m, w, bias in zip(linears, W, b):
                    m.weight.copy_(w)
                    m.bias.copy_(bias)
                models.append(model.eval())
    return TrainingTiming(runs, setup, times)
