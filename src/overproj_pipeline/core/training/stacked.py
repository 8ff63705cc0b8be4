"""Stacked trainer: K OverProjNet runs trained together in one process.

All runs of a stack share the architecture, batch size, scheduler type, loss, BatchNorm and dropout settings.
Each run keeps its own data, seed (initialisation and shuffling), learning rate, AdamW eps and weight decay,
lr schedule and best-validation-accuracy checkpoint; the arithmetic equals training each run on its own with
``torch.nn`` layers and ``torch.optim.AdamW``.

Implementation: the parameters of run k are row k of one flat ``[K, P]`` buffer (forward and backward by hand
in :mod:`.stacked_net`, AdamW in :mod:`.adamw`). Runs with fewer samples are padded with a zero row and masked:
a run that has no batch left in an epoch does not step (its parameters, AdamW state and step counter stay
untouched).

A run whose training loss becomes NaN/inf is detected at the end of the epoch (the per-step losses are kept,
so the reason names the exact step); it is then frozen: its parameters and BatchNorm statistics are reset
to its best checkpoint so far (initial weights if it has none) and it takes no further steps. A caller may freeze
a run the same way with :meth:`StackedTrainer.prune` (e.g. from ``fit(on_epoch=...)``, a hyperparameter search's
pruner); its status is then ``pruned``. Freezing a run never changes the numbers of the others.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import torch
from tqdm.auto import tqdm

from .. import cpu
from ..metrics import ACC_SHARE
from ..models import ARCHITECTURES, OverProjNet
from .adamw import FusedAdamW, VectorAdamW
from .losses import LOSS_POWERS
from .schedules import CYCLED_BETA1, SCHEDULERS, PlateauLR, one_cycle_beta1, step_lr
from .stacked_net import BN_MOMENTUM, StackedMLP
from .workers import run_workers

# Runs of at least this many parameters use torch's fused AdamW (XL), smaller ones the whole-buffer one. The choice
# depends on the run alone, never on the stack, so a run's numbers do not depend on which runs it trains with.
FUSED_ADAMW_MIN_PARAMS = 1 << 16
# Stacks of at least this many parameters in all (K * P) are split over worker processes (see train_stack).
PARALLEL_MIN_ELEMENTS = 1 << 20


@dataclass
class RunConfig:
    """One run of a stack: its seed, optimiser hyperparameters and data (float32 arrays [n, 4] / [n, 2])."""

    seed: int
    lr: float
    eps: float
    weight_decay: float
    X_train: np.ndarray
    Y_train: np.ndarray
    X_val: np.ndarray
    Y_val: np.ndarray


@dataclass
class RunResult:
    """Outcome of one run; ``model`` holds the best-validation weights (eval mode).

    ``best_epoch`` is 1-based; 0 means no epoch completed (``model`` then has the initial weights).
    ``history`` has one row per completed epoch: epoch, train_loss, val_loss, val_acc, lr (last lr used).
    """

    model: OverProjNet
    best_epoch: int
    best_val_acc: float
    best_val_loss: float
    history: pd.DataFrame
    status: str = "ok"
    reason: str | None = None
    steps: int = field(default=0)


@contextmanager
def torch_threads(n: int | None):
    """Temporarily run torch's intra-op pool with n threads (None: leave as is)."""
    old = torch.get_num_threads()
    if n is None or n == old:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _pad_stack(arrays: Sequence[np.ndarray], rows: int) -> torch.Tensor:
    """Stack [n_k, d] arrays into a zero-padded [K, rows, d] float32 tensor."""
    out = torch.zeros(len(arrays), rows, arrays[0].shape[1])
    for k, a in enumerate(arrays):
        out[k, : len(a)] = torch.from_numpy(a)
    return out


def _as_matrix(a, cols: int, what: str) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float32)
    if a.ndim != 2 or a.shape[1] != cols or len(a) == 0:
        raise ValueError(f"{what} must be a non-empty [n, {cols}] array, got shape {a.shape}")
    return a


class StackedTrainer:
    """Train K runs together; see the module docstring. ``fit()`` runs all epochs and returns results.

    ``optimizer``: "vector" (whole-buffer AdamW ops, for small nets), "fused" (torch's fused AdamW, one
    param group per run, for large nets) or "auto" (by the parameters per run). ``num_threads``: torch threads
    during training (default :func:`overproj_pipeline.core.cpu.training_threads`, i.e. 1); the previous count is
    restored afterwards. ``val_rows``: pad every run's validation set to at least this many rows (default: the
    longest of the stack). A run's validation loss is a float sum over the padded rows, so its last bits depend on
    that length (not on the other runs' values); a stack split into smaller ones passes the length of the whole.
    """

    def __init__(
        self,
        runs: Sequence[RunConfig],
        hidden: Sequence[int] | str,
        batch_size: int,
        scheduler: str,
        loss: str = "mse",
        epochs: int = 5000,
        batch_norm: bool = False,
        dropout: float = 0.0,
        acc_threshold: float = ACC_SHARE,
        optimizer: str = "auto",
        num_threads: int | None = None,
        val_rows: int | None = None,
    ) -> None:
        if not runs:
            raise ValueError("a stack needs at least one run")
        if scheduler not in SCHEDULERS:
            raise ValueError(f"unknown scheduler {scheduler!r}; valid: {', '.join(SCHEDULERS)}")
        if loss not in LOSS_POWERS:
            raise ValueError(f"unknown loss {loss!r}; valid: {', '.join(LOSS_POWERS)}")
        if batch_size < 1 or epochs < 1:
            raise ValueError("batch_size and epochs must be >= 1")
        if optimizer not in ("auto", "vector", "fused"):
            raise ValueError(f"unknown optimizer implementation {optimizer!r}; valid: auto, vector, fused")
        if isinstance(hidden, str):
            if hidden not in ARCHITECTURES:
                raise ValueError(f"unknown architecture {hidden!r}; valid: {', '.join(ARCHITECTURES)}")
            hidden = ARCHITECTURES[hidden]
        self.runs, self.K = list(runs), len(runs)
        self.hidden, self.batch_norm, self.dropout = tuple(hidden), batch_norm, dropout
        self.B, self.scheduler, self.power, self.epochs = batch_size, scheduler, LOSS_POWERS[loss], epochs
        self.acc_threshold = acc_threshold

        models = [self._new_model(r.seed) for r in self.runs]
        self.n_in, self.n_out = models[0].n_in, models[0].n_out
        self.net = StackedMLP(models)
        self._set_data(val_rows or 0)
        self.lr = np.array([r.lr for r in self.runs], np.float64)
        eps = [r.eps for r in self.runs]
        wd = [r.weight_decay for r in self.runs]
        if (self.lr <= 0).any() or min(eps) <= 0 or min(wd) < 0:
            raise ValueError("lr and eps must be > 0 and weight_decay >= 0")
        use_fused = optimizer == "fused" or (optimizer == "auto" and self.net.flat.shape[1] >= FUSED_ADAMW_MIN_PARAMS)
        self.opt = (FusedAdamW if use_fused else VectorAdamW)(self.net.flat, self.net.gflat, eps, wd)
        self.plateau = PlateauLR(self.lr) if scheduler == "reduce_on_plateau" else None
        self.num_threads = cpu.training_threads(num_threads)

        self.shuffle_gen = [torch.Generator().manual_seed(r.seed) for r in self.runs]
        self.dropout_gen = [torch.Generator().manual_seed(r.seed + 0x5EED) for r in self.runs]
        self.steps_done = np.zeros(self.K, np.int64)
        self.alive = np.ones(self.K, bool)
        self.pruned = np.zeros(self.K, bool)
        self.reasons: list[str | None] = [None] * self.K
        self.epoch = 0
        self.best_flat, self.best_buf = self.net.flat.clone(), self.net.buf.clone()
        self.best_epoch = np.zeros(self.K, np.int64)
        self.best_steps = np.zeros(self.K, np.int64)
        self.best_acc = np.full(self.K, -np.inf)
        self.best_loss = np.full(self.K, np.inf)
        self.last_lr = self.lr.copy()
        self._history: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

    def _new_model(self, seed: int) -> OverProjNet:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            return OverProjNet(self.hidden, batch_norm=self.batch_norm, dropout=self.dropout)

    def _set_data(self, val_rows: int = 0) -> None:
        xs = [_as_matrix(r.X_train, self.n_in, "X_train") for r in self.runs]
        ys = [_as_matrix(r.Y_train, self.n_out, "Y_train") for r in self.runs]
        xv = [_as_matrix(r.X_val, self.n_in, "X_val") for r in self.runs]
        yv = [_as_matrix(r.Y_val, self.n_out, "Y_val") for r in self.runs]
        for x, y, a, b in zip(xs, ys, xv, yv):
            if len(x) != len(y) or len(a) != len(b):
                raise ValueError("X and Y of a run must have the same number of samples")
        self.n_train = np.array([len(x) for x in xs])
        self.pad = int(self.n_train.max())  # index of an all-zero row shared by every run
        self.X, self.Y = _pad_stack(xs, self.pad + 1), _pad_stack(ys, self.pad + 1)
        self.steps_per_epoch = -(-self.n_train // self.B)
        self.total_steps = self.epochs * self.steps_per_epoch
        self.n_val = np.array([len(x) for x in xv])
        nv = max(int(self.n_val.max()), val_rows)
        self.Xv, self.Yv = _pad_stack(xv, nv), _pad_stack(yv, nv)
        self.val_mask = torch.arange(nv)[None, :] < torch.from_numpy(self.n_val)[:, None]
        self._kidx = torch.arange(self.K).view(1, self.K, 1)
        self._val_bufs: list[torch.Tensor] | None = None

    # ---- one epoch ------------------------------------------------------------------------------------
    def _epoch_lrs(self, S: int) -> np.ndarray:
        """Lr of every step of this epoch, [S, K]."""
        if self.plateau is not None:
            return np.repeat(self.plateau.lr[None, :], S, axis=0)
        return step_lr(self.scheduler, self.lr[None, :], self._epoch_steps(S), self.total_steps[None, :])

    def _epoch_steps(self, S: int) -> np.ndarray:
        """0-based index of every step of this epoch in each run's schedule, [S, K]."""
        t = self.steps_done[None, :] + np.arange(S)[:, None]
        return np.minimum(t, self.total_steps[None, :] - 1)

    def _epoch_beta1(self, S: int) -> np.ndarray | None:
        """AdamW's beta1 of every step of this epoch, [S, K], for a scheduler that cycles it (else None)."""
        if self.scheduler not in CYCLED_BETA1:
            return None
        return one_cycle_beta1(self._epoch_steps(S), self.total_steps[None, :])

    def _batch_indices(self, n_act: np.ndarray, S: int) -> torch.Tensor:
        """[S, K, B] sample indices: each stepping run's fresh randperm, padded with the zero row."""
        idx = torch.full((self.K, S * self.B), self.pad, dtype=torch.int64)
        for k in np.flatnonzero(n_act):
            perm = torch.randperm(int(self.n_train[k]), generator=self.shuffle_gen[k])[: n_act[k] * self.B]
            idx[k, : len(perm)] = perm
        return idx.view(self.K, S, self.B).transpose(0, 1)

    def _dropout_masks(self, n_act: np.ndarray, S: int) -> torch.Tensor | None:
        """[S, K, B, width] inverted-dropout masks, drawn from each run's own generator."""
        if self.dropout <= 0:
            return None
        masks = torch.zeros(S, self.K, self.B, self.hidden[-1])
        for k in np.flatnonzero(n_act):
            shape = (int(n_act[k]), self.B, self.hidden[-1])
            masks[: n_act[k], k] = torch.empty(shape).bernoulli_(1 - self.dropout, generator=self.dropout_gen[k])
        return masks.div_(1 - self.dropout)

    def train_epoch(self, step_limit: int | None = None) -> np.ndarray:
        """Train one epoch (each run at most until ``step_limit`` total steps); return per-run mean loss."""
        limit = np.iinfo(np.int64).max if step_limit is None else step_limit
        n_act = np.where(self.alive, np.clip(np.minimum(self.steps_per_epoch, limit - self.steps_done), 0, None), 0)
        S = int(n_act.max())
        self.epoch += 1
        if S == 0:
            return np.full(self.K, np.nan)
        idx = self._batch_indices(n_act, S)
        X, Y = self.X[self._kidx, idx], self.Y[self._kidx, idx]
        mask = (idx != self.pad).unsqueeze(-1).float()  # [S, K, B, 1]
        cnt = mask.sum(2, keepdim=True)  # [S, K, 1, 1]
        inv_cnt = 1.0 / cnt.clamp(min=1)
        gscale = inv_cnt * (self.power / self.n_out)
        mom = (cnt > 0).float() * BN_MOMENTUM
        unbias = torch.where(cnt > 1, cnt / (cnt - 1).clamp(min=1), torch.ones_like(cnt))
        dmasks = self._dropout_masks(n_act, S)
        active = np.arange(S)[:, None] < n_act[None, :]
        lrs = self._epoch_lrs(S)
        self.opt.prepare_epoch(lrs, self.steps_done, active, self._epoch_beta1(S))
        loss_sum = torch.zeros(S, self.K)
        net, power = self.net, self.power
        for s in range(S):
            mk, ic, dm = mask[s], inv_cnt[s], None if dmasks is None else dmasks[s]
            out, cache = net.forward_train(X[s], mk, ic, mom[s], unbias[s], dm)
            d = out.sub_(Y[s]).mul_(mk)
            if power == 2:
                torch.sum(d * d, (1, 2), out=loss_sum[s])
                dout = d.mul_(gscale[s])
            else:
                d2 = d * d
                torch.sum(d2 * d2, (1, 2), out=loss_sum[s])
                dout = d2.mul_(d).mul_(gscale[s])
            net.backward(dout, cache, mk, ic, dm)
            self.opt.step(s)
        self.opt.flush_tiny()
        self.steps_done += n_act
        self.last_lr = np.where(n_act > 0, lrs[np.maximum(n_act - 1, 0), np.arange(self.K)], self.last_lr)
        losses = (loss_sum * (inv_cnt.view(S, self.K) / self.n_out)).numpy().astype(np.float64)
        return self._check_losses(losses, n_act)

    def _check_losses(self, losses: np.ndarray, n_act: np.ndarray) -> np.ndarray:
        """Mean batch loss per run; freeze runs whose loss went non-finite."""
        mean = np.full(self.K, np.nan)
        for k in np.flatnonzero(n_act):
            row = losses[: n_act[k], k]
            bad = ~np.isfinite(row)
            if bad.any():
                s = int(np.argmax(bad))
                self._fail(k, f"loss became {row[s]} at epoch {self.epoch} step {s + 1}")
            else:
                mean[k] = row.mean()
        return mean

    def _fail(self, k: int, reason: str) -> None:
        self.alive[k] = False
        self.reasons[k] = reason
        self.net.flat[k] = self.best_flat[k]
        self.net.buf[k] = self.best_buf[k]
        self.opt.reset(k)

    def prune(self, k: int, reason: str) -> None:
        """Freeze run k at its best checkpoint (status ``pruned``); the other runs go on unchanged."""
        self._fail(k, reason)
        self.pruned[k] = True

    def train_steps(self, n_steps: int) -> None:
        """Take exactly ``n_steps`` optimizer steps per live run (no validation); for tests/benchmarks."""
        with torch_threads(self.num_threads):
            while (self.alive & (self.steps_done < n_steps)).any():
                self.train_epoch(step_limit=n_steps)

    @torch.no_grad()
    def validate(self) -> tuple[np.ndarray, np.ndarray]:
        """Validation loss and accuracy per run (eval mode)."""
        if self._val_bufs is None:
            self._val_bufs = self.net.eval_buffers(self.Xv.shape[1])
        d = self.net.forward_eval(self.Xv, self._val_bufs).sub_(self.Yv)
        vm = self.val_mask
        loss = (d.abs().pow_(self.power).sum(-1) * vm).sum(1) / (self.n_out * torch.from_numpy(self.n_val))
        hit = (d.square().sum(-1).sqrt() <= self.acc_threshold) & vm
        acc = hit.sum(1).double() / torch.from_numpy(self.n_val)
        return loss.double().numpy(), acc.numpy()

    def better(self, val_loss: np.ndarray, val_acc: np.ndarray) -> np.ndarray:
        """Per run, whether this epoch's checkpoint replaces the best: higher validation accuracy, or the same
        accuracy at a lower validation loss (the selection rule; the regression check's power test swaps it)."""
        return (val_acc > self.best_acc) | ((val_acc == self.best_acc) & (val_loss < self.best_loss))

    def end_epoch(self, train_loss: np.ndarray, val_loss: np.ndarray, val_acc: np.ndarray) -> None:
        """Record history, update best checkpoints and the plateau scheduler for the live runs."""
        live = self.alive.copy()
        self._history.append((self.epoch, live, train_loss, val_loss, val_acc, self.last_lr.copy()))
        improved = np.flatnonzero(live & self.better(val_loss, val_acc))
        if len(improved):
            for k in improved:  # row copies: no gather temporaries (XL rows are 2 MB each)
                self.best_flat[k].copy_(self.net.flat[k])
                self.best_buf[k].copy_(self.net.buf[k])
            self.best_acc[improved], self.best_loss[improved] = val_acc[improved], val_loss[improved]
            self.best_epoch[improved] = self.epoch
            self.best_steps[improved] = self.steps_done[improved]
        if self.plateau is not None:
            self.plateau.step(val_loss, active=live)

    def fit_epoch(self) -> np.ndarray:
        """Train one epoch, validate, and update the best checkpoints (under the trainer's thread count); returns
        this epoch's validation accuracy per run."""
        with torch_threads(self.num_threads):
            train_loss = self.train_epoch()
            val_loss, val_acc = self.validate()
            self.end_epoch(train_loss, val_loss, val_acc)
        return val_acc

    def fit(
        self,
        progress: bool = False,
        desc: str = "",
        on_epoch: Callable[[StackedTrainer, np.ndarray], None] | None = None,
    ) -> list[RunResult]:
        """Train up to ``epochs`` epochs with per-epoch validation; return one result per run.

        ``on_epoch(trainer, val_acc)`` is called after every epoch (it may :meth:`prune` runs).
        """
        with torch_threads(self.num_threads), tqdm(total=self.epochs, desc=desc, disable=not progress) as bar:
            while self.epoch < self.epochs and self.alive.any():
                val_acc = self.fit_epoch()
                if on_epoch is not None:
                    on_epoch(self, val_acc)
                bar.update(1)
                if progress:
                    bar.set_postfix(
                        best_val_acc=f"{self.best_acc.max():.4f}", failed=int((~self.alive).sum()), refresh=False
                    )
        return self.results()

    def current_model(self, k: int) -> OverProjNet:
        """Run k's current (not best) weights as a plain OverProjNet in eval mode."""
        return self.net.load_into(self._new_model(0), k, steps=int(self.steps_done[k])).eval()

    def history(self, k: int) -> pd.DataFrame:
        rows = [(e, tl[k], vl[k], va[k], lr[k]) for e, live, tl, vl, va, lr in self._history if live[k]]
        return pd.DataFrame(rows, columns=["epoch", "train_loss", "val_loss", "val_acc", "lr"])

    def results(self) -> list[RunResult]:
        out = []
        for k in range(self.K):
            model = self.net.load_into(
                self._new_model(0), k, self.best_flat, self.best_buf, steps=int(self.best_steps[k])
            ).eval()
            has_best = self.best_epoch[k] > 0
            out.append(
                RunResult(
                    model=model,
                    best_epoch=int(self.best_epoch[k]),
                    best_val_acc=float(self.best_acc[k]) if has_best else math.nan,
                    best_val_loss=float(self.best_loss[k]) if has_best else math.nan,
                    history=self.history(k),
                    status="ok" if self.alive[k] else "pruned" if self.pruned[k] else "failed",
                    reason=self.reasons[k],
                    steps=int(self.steps_done[k]),
                )
            )
        return out


def train_stack(
    runs: Sequence[RunConfig],
    hidden: Sequence[int] | str,
    batch_size: int,
    scheduler: str,
    *,
    progress: bool = False,
    desc: str = "",
    workers: int | None = None,
    stack_bytes: int | None = None,
    on_progress: Callable[[float], None] | None = None,
    **options,
) -> list[RunResult]:
    """Train a stack of runs and return one :class:`RunResult` per run, in order.

    ``options`` are those of :class:`StackedTrainer` (loss, epochs, batch_norm, dropout, acc_threshold, ...);
    ``hidden`` is a tuple of hidden widths or an architecture name of :data:`ARCHITECTURES`. A large stack (at
    least ``PARALLEL_MIN_ELEMENTS`` parameters in all) is split into ``workers`` sub-stacks (default
    :func:`overproj_pipeline.core.cpu.training_workers`: one per core) trained in single-threaded worker processes.
    Each process (this one for a small stack) trains its runs in stacks of at most :func:`max_runs_per_stack`
    runs, one after another: the bytes the optimizer touches every step (parameters, gradients, AdamW's two
    moments) of a stack stay within ``stack_bytes`` (default :func:`overproj_pipeline.core.cpu.stack_cache_bytes`
    for ``workers``: half the per-worker share of the L3 cache). A run's weights do not depend on the runs it
    trains with, and every stack pads the validation sets to the longest of its worker's part, as that part
    trained as one stack did, so this split changes no number (``tests/test_stack_split.py`` checks it bit for
    bit). (The split over workers pads per part: a validation loss can differ in its last bits from the one of
    the whole stack in one process when the runs' validation sets differ in size.)

    ``on_progress(done)`` is called with the share of the stack's training done (0 to 1): after every epoch here,
    about once a second from the workers (the slowest one's share), see :mod:`.progress`.
    """
    n_workers = cpu.training_workers(workers)
    budget = cpu.stack_cache_bytes(stack_bytes, n_workers)
    chunks = sub_stacks(len(runs), hidden, n_workers, options)
    if len(chunks) < 2:
        return _train_in_chunks(
            list(runs),
            hidden,
            batch_size,
            scheduler,
            options,
            budget,
            progress=progress,
            desc=desc,
            on_progress=on_progress,
        )
    jobs = [
        ([runs[i] for i in c], hidden, batch_size, scheduler, {**options, STACK_BYTES_OPTION: budget}) for c in chunks
    ]
    return [result for part in run_workers(jobs, on_progress) for result in part]


# A job's options may carry the stack budget to its worker under this key (it is not a StackedTrainer option).
STACK_BYTES_OPTION = "_stack_bytes"
#: fp32 copies of every parameter that each optimizer step reads and writes: weights, gradients, AdamW's two moments
WORKING_SET_COPIES = 4


def _param_count(hidden: Sequence[int] | str, options: dict) -> int:
    """Parameters of one run of this architecture (``options``: its batch_norm and dropout)."""
    template = OverProjNet(
        ARCHITECTURES[hidden] if isinstance(hidden, str) else hidden,
        batch_norm=options.get("batch_norm", False),
        dropout=options.get("dropout", 0.0),
    )
    return sum(p.numel() for p in template.parameters())


def run_working_set_bytes(hidden: Sequence[int] | str, options: dict | None = None) -> int:
    """Bytes one run's optimizer step touches: parameters, gradients and AdamW's two moments, float32
    (:data:`WORKING_SET_COPIES` x 4 bytes per parameter; XL: about 9 MB)."""
    return WORKING_SET_COPIES * 4 * _param_count(hidden, options or {})


def max_runs_per_stack(hidden: Sequence[int] | str, options: dict | None = None, stack_bytes: int | None = None) -> int:
    """Most runs of this architecture trained together in one process: as many as fit their working set
    (:func:`run_working_set_bytes`) into ``stack_bytes`` (default
    :func:`overproj_pipeline.core.cpu.stack_cache_bytes`), at least 1. On the 2-core, 32 MiB-L3 machine with two
    workers (a budget of 8 MiB each): XL 1, L 27, M 233.

    A stack's runs advance in lock-step, so every optimizer step touches the whole stack's working set; once that
    outgrows the cache, each step streams it from memory (measured: 4 XL runs as one stack, 36 MB, 113-124 ms per
    model-epoch; one run, 87)."""
    budget = cpu.stack_cache_bytes(stack_bytes)
    return max(1, budget // run_working_set_bytes(hidden, options))


def stack_chunks(n_runs: int, cap: int) -> list[list[int]]:
    """Run indices 0..n_runs-1 in consecutive, evenly sized groups of at most ``cap``."""
    parts = max(1, -(-n_runs // max(cap, 1)))
    return [c.tolist() for c in np.array_split(np.arange(n_runs), parts)]


def _share_done(on_progress: Callable[[float], None] | None, before: int, parts: int):
    """An ``on_epoch`` of :meth:`StackedTrainer.fit` that gives ``on_progress`` the share done of ``parts`` equal
    parts of which ``before`` are done (``None`` without ``on_progress``)."""
    if on_progress is None:
        return None
    return lambda trainer, _: on_progress((before + trainer.epoch / trainer.epochs) / parts)


def _train_in_chunks(
    runs: list[RunConfig],
    hidden,
    batch_size: int,
    scheduler: str,
    options: dict,
    stack_bytes: int | None = None,
    progress: bool = False,
    desc: str = "",
    on_progress: Callable[[float], None] | None = None,
) -> list[RunResult]:
    """Train ``runs`` in this process, in stacks of at most :func:`max_runs_per_stack` runs, one after another.

    Every stack pads the validation sets to the longest of all ``runs``, as one stack of them would: each run's
    numbers are then those of training ``runs`` as one stack, bit for bit (see :class:`StackedTrainer`).
    ``on_progress(done)``: the share of all their epochs done, after every epoch."""
    chunks = stack_chunks(len(runs), max_runs_per_stack(hidden, options, stack_bytes))
    if len(chunks) > 1:
        options = {**options, "val_rows": max(len(r.X_val) for r in runs)}
    out = []
    for i, c in enumerate(chunks, 1):
        part_desc = desc if len(chunks) == 1 else f"{desc} [{i}/{len(chunks)}]".lstrip()
        trainer = StackedTrainer([runs[j] for j in c], hidden, batch_size, scheduler, **options)
        out += trainer.fit(progress=progress, desc=part_desc, on_epoch=_share_done(on_progress, i - 1, len(chunks)))
    return out


def sub_stacks(n_runs: int, hidden: Sequence[int] | str, workers: int, options: dict) -> list[list[int]]:
    """The run indices of each worker's sub-stack: ``min(workers, n_runs)`` even parts for a large stack (at least
    ``PARALLEL_MIN_ELEMENTS`` parameters in all), else one part, the whole stack (``options`` as in train_stack).
    Each part is then trained in stacks of at most :func:`max_runs_per_stack` runs (:func:`train_part`)."""
    size = n_runs * _param_count(hidden, options)
    parts = min(workers, n_runs) if size >= PARALLEL_MIN_ELEMENTS else 1
    return [c.tolist() for c in np.array_split(np.arange(n_runs), max(parts, 1))]


def train_part(job: tuple, on_progress: Callable[[float], None] | None = None) -> list[RunResult]:
    """One sub-stack, ``(runs, hidden, batch_size, scheduler, options)``, as a worker process trains it: in
    stacks of at most :func:`max_runs_per_stack` runs (the budget: ``options[STACK_BYTES_OPTION]`` if the parent
    set it, else this machine's :func:`overproj_pipeline.core.cpu.stack_cache_bytes`), one after another."""
    runs, hidden, batch_size, scheduler, options = job
    options = dict(options)
    stack_bytes = options.pop(STACK_BYTES_OPTION, None)
    return _train_in_chunks(list(runs), hidden, batch_size, scheduler, options, stack_bytes, on_progress=on_progress)
