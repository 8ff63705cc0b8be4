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
_FLT_MIN = float(torch.finfo(torch.float32).tiny)


def _zero_tiny(*moments: torch.Tensor) -> None:
    """Zero Adam moments below TINY_MOMENT in place.

    Moments of parameters whose gradient is exactly zero (dead ReLUs) decay geometrically and would reach
    the subnormal range, where CPU arithmetic is ~30x slower. Called once per epoch; a moment of 1e-30
    cannot go subnormal within one epoch, and its update (m / (sqrt(v) + eps), eps >= 1e-12) is far below float32 resolution of any weight.
    """
    for t in moments:
        t.masked_fill_(t.abs() < TINY_MOMENT, 0.0)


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
    """torch.optim.AdamW(fused=True) with one param group per run (row k of the flat buffer)."""

    def __init__(self, flat, gflat, eps, weight_decay) -> None:
        self.rows = [flat[k] for k in range(len(flat))]
        self.grows = [gflat[k] for k in range(len(flat))]
        groups = [
            {"params": [r], "lr": 0.0, "eps": float(e), "weight_decay": float(w)}
            for r, e, w in zip(self.rows, eps, weight_decay)
        ]
        self.opt = torch.optim.AdamW(groups, betas=(BETA1, BETA2), fused=True)

    def prepare_epoch(self, lr: np.ndarray, t0: np.ndarray, active: np.ndarray, beta1=None) -> None:
        self.lr, self.active = lr.tolist(), active.tolist()
        self.beta1 = None if beta1 is None else beta1.tolist()

    def step(self, s: int) -> None:
        lr, active = self.lr[s], self.active[s]
        for k, group in enumerate(self.opt.param_groups):
            if active[k]:
                group["lr"] = lr[k]
                if self.beta1 is not None:
                    group["betas"] = (self.beta1[s][k], BETA2)
                self.rows[k].grad = self.grows[k]
            else:
                self.rows[k].grad = None
        self.opt.step()

    def reset(self, k: int) -> None:
        self.rows[k].grad = None

    def flush_tiny(self) -> None:
        for state in self.opt.state.values():
            _zero_tiny(state["exp_avg"], state["exp_avg_sq"])
