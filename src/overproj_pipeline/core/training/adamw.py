"""AdamW over a flat [K, P] parameter buffer with per-run lr, eps and weight decay.

Two implementations with one interface (``prepare_epoch``, ``step``, ``reset``, ``flush_tiny``):
:class:`VectorAdamW` (a few whole-buffer ops, for small nets) and :class:`FusedAdamW` (torch's fused AdamW with
one param group per run, for large nets). Both equal ``torch.optim.AdamW`` on each run alone.
"""

from __future__ import annotations

import numpy as np
import torch

BETA1, BETA2 = 0.9, 0.999
TINY_MOMENT = 1e-30  # Adam moments below this are zeroed once per epoch (see _zero_tiny)
_STEP_DTYPE = torch.float32  # torch.optim's fused AdamW keeps its step count as a float32 tensor
_FLT_MIN = float(torch.finfo(torch.float32).tiny)
# the largest float32 below TINY_MOMENT: |x| <= it  <=>  |x| < TINY_MOMENT for every float32 x
_BELOW_TINY = torch.nextafter(torch.tensor(TINY_MOMENT), torch.tensor(0.0)).item()


def _zero_tiny(*moments: torch.Tensor) -> None:
    """Zero Adam moments below TINY_MOMENT in place.

    Moments of parameters whose gradient is exactly zero (dead ReLUs) decay geometrically and would reach
    the subnormal range, where CPU arithmetic is ~30x slower. Called once per epoch; a moment of 1e-30
    cannot go subnormal within one epoch, and its update (m / (sqrt(v) + eps), eps >= 1e-12) is far below float32 resolution of any weight.

    One in-place pass per tensor: ``hardshrink`` with the largest float32 below TINY_MOMENT zeroes exactly the
    elements with ``|x| < TINY_MOMENT`` (NaN and everything else kept bit for bit), as
    ``t.masked_fill_(t.abs() < TINY_MOMENT, 0)`` did, without its two temporaries (~15x faster on an XL row).
    """
    for t in moments:
        torch.hardshrink(t, _BELOW_TINY, out=t)


class VectorAdamW:
    """AdamW on the flat [K, P] buffer with per-run lr/eps/weight decay, as a few whole-buffer ops.

    Each step applies torch's single-tensor AdamW update (same operations, factors in float64 cast to
    float32). Runs that do not step get neutral factors (decay 1, lerp weight 0, beta2 factor 1, step 0),
    so their parameters and moments stay unchanged.
    """

    def __init__(self, flat, gflat, eps, weight_decay) -> None:
        self.p, self.g = flat, gflat
        self.m, self.v = torch.zeros_like(flat), torch.zeros_like(flat)
        self.denom, self.tmp = torch.empty_like(flat), torch.empty_like(flat)  # reused: no per-step allocation
        self.eps = torch.tensor(eps, dtype=torch.float32).view(-1, 1)
        self.wd = np.asarray(weight_decay, np.float64)

    def prepare_epoch(self, lr: np.ndarray, t0: np.ndarray, active: np.ndarray, beta1=None) -> None:
        """lr [S, K] per step, t0 [K] steps already taken, active [S, K] bool; beta1 [S, K] (None: fixed)."""
        n = t0[None, :] + np.arange(1, lr.shape[0] + 1)[:, None]
        b1 = BETA1 if beta1 is None else beta1  # torch corrects the bias with the current beta1: 1 - beta1 ** t
        bc1, bc2 = 1 - b1**n, 1 - BETA2**n
        f = np.stack(
            [
                np.where(active, 1 - lr * self.wd, 1.0),
                np.where(active, 1 - b1, 0.0),
                np.where(active, BETA2, 1.0),
                np.where(active, bc2**0.5, 1.0),
                np.where(active, -lr / bc1, 0.0),
            ],
            axis=1,
        )
        self.table = torch.from_numpy(f.astype(np.float32)).unsqueeze(-1)  # [S, 5, K, 1]

    def step(self, s: int) -> None:
        decay, w1, b2, bc2_sqrt, neg_step = self.table[s]
        p, g, m, v = self.p, self.g, self.m, self.v
        p.mul_(decay)
        m.lerp_(g, w1)
        v.mul_(b2).addcmul_(g, g, value=1 - BETA2)
        # sqrt is ~20x slower on exact zeros/denormals (dead units); clamping to FLT_MIN changes denom
        # by <= 1e-19 / bc2_sqrt, invisible next to eps (and where v == 0, m == 0 so no update anyway)
        denom = torch.clamp_min(v, _FLT_MIN, out=self.denom).sqrt_().div_(bc2_sqrt).add_(self.eps)
        p.addcdiv_(torch.mul(m, neg_step, out=self.tmp), denom)

    def reset(self, k: int) -> None:
        self.m[k] = 0
        self.v[k] = 0

    def flush_tiny(self) -> None:
        _zero_tiny(self.m, self.v)


class FusedAdamW:
    """torch.optim.AdamW(fused=True) with one param group per run (row k of the flat buffer), called directly.

    Each step of an active run is the one kernel call ``torch.optim.AdamW.step`` makes for that run's group,
    ``torch._fused_adamw_`` on its row, gradient, moments and float32 step counter (incremented by 1 first, as
    the optimizer does), with the same Python-float lr, beta1, beta2, weight decay and eps, so the numbers are
    bit for bit those of ``torch.optim.AdamW(fused=True)`` (``tests/test_stack_split.py`` checks this);
    without the optimizer's per-step bookkeeping (grouping, state look-ups), about a quarter millisecond a step.
    A run that does not step is not touched.
    """

    def __init__(self, flat, gflat, eps, weight_decay) -> None:
        self.rows = [flat[k] for k in range(len(flat))]
        self.grows = [gflat[k] for k in range(len(flat))]
        # one tensor per run, as the optimizer's state would hold them
        self.exp_avg = [torch.zeros_like(r, memory_format=torch.preserve_format) for r in self.rows]
        self.exp_avg_sq = [torch.zeros_like(r, memory_format=torch.preserve_format) for r in self.rows]
        self.state_step = [torch.zeros((), dtype=_STEP_DTYPE) for _ in self.rows]
        self.eps = [float(e) for e in eps]
        self.wd = [float(w) for w in weight_decay]

    def prepare_epoch(self, lr: np.ndarray, t0: np.ndarray, active: np.ndarray, beta1=None) -> None:
        self.lr, self.active = lr.tolist(), active.tolist()
        self.beta1 = None if beta1 is None else beta1.tolist()

    def step(self, s: int) -> None:
        lr, active = self.lr[s], self.active[s]
        beta1 = None if self.beta1 is None else self.beta1[s]
        for k, on in enumerate(active):
            if on:
                step = self.state_step[k]
                step.add_(1)
                torch._fused_adamw_(
                    [self.rows[k]],
                    [self.grows[k]],
                    [self.exp_avg[k]],
                    [self.exp_avg_sq[k]],
                    [],
                    [step],
                    amsgrad=False,
                    lr=lr[k],
                    beta1=BETA1 if beta1 is None else beta1[k],
                    beta2=BETA2,
                    weight_decay=self.wd[k],
                    eps=self.eps[k],
                    maximize=False,
                    grad_scale=None,
                    found_inf=None,
                )

    def reset(self, k: int) -> None:
        """Run k is frozen: it takes no further steps (its moments are never read again)."""

    def flush_tiny(self) -> None:
        _zero_tiny(*self.exp_avg, *self.exp_avg_sq)
