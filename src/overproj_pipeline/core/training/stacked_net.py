"""Hand-written forward and backward of K OverProjNets whose parameters are rows of one flat [K, P] buffer.

Every layer is a strided ``[K, out, in]`` view of the buffer, so a layer of all runs is one batched matrix
product. No autograd: :meth:`StackedMLP.backward` writes all gradients into the matching ``gflat`` buffer.
Samples are masked, so runs with fewer real samples in a batch (padding rows) get exact per-run statistics.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch.nn.utils import vector_to_parameters

from ..models import OverProjNet

BN_EPS, BN_MOMENTUM = 1e-5, 0.1
DIRECT_GRAD_MIN_ELEMENTS = 1 << 14  # weight gradients of at least this many elements per run use bmm(out=)
_threshold_backward = torch.ops.aten.threshold_backward.default


class StackedMLP:
    """Stacked parameters of K OverProjNets plus hand-written training forward/backward and eval forward."""

    def __init__(self, models: Sequence[OverProjNet]) -> None:
        t = models[0]
        self.K, self.bn, self.dropout = len(models), t.batch_norm, t.dropout
        self.n_hidden = len(t.hidden)
        self.flat = torch.stack([torch.cat([p.detach().reshape(-1) for p in m.parameters()]) for m in models])
        self.gflat = torch.zeros_like(self.flat)
        bn_layers = [m for m in t.net if isinstance(m, torch.nn.BatchNorm1d)]
        bufs = [
            [
                b
                for bn in (x for x in m.net if isinstance(x, torch.nn.BatchNorm1d))
                for b in (bn.running_mean, bn.running_var)
            ]
            for m in models
        ]
        self.buf = torch.stack([torch.cat(b) for b in bufs]) if bn_layers else torch.zeros(self.K, 0)

        views = self._views(self.flat, t)
        linears = [i for i, m in enumerate(t.net) if isinstance(m, torch.nn.Linear)]
        self.W = [views[f"net.{i}.weight"] for i in linears]  # [K, out, in]
        self.Wt = [w.transpose(1, 2) for w in self.W]  # [K, in, out]
        self.b = [views.get(f"net.{i}.bias") for i in linears]  # [K, 1, out] or None (BN)
        bn_idx = [i for i, m in enumerate(t.net) if isinstance(m, torch.nn.BatchNorm1d)]
        self.gamma = [views[f"net.{i}.weight"] for i in bn_idx]
        self.beta = [views[f"net.{i}.bias"] for i in bn_idx]
        self.rm, self.rv, off = [], [], 0
        for bn in bn_layers:
            c = bn.num_features
            self.rm.append(self.buf[:, off : off + c].view(self.K, 1, c))
            self.rv.append(self.buf[:, off + c : off + 2 * c].view(self.K, 1, c))
            off += 2 * c
        gviews = self._views(self.gflat, t)
        self.gW = [gviews[f"net.{i}.weight"] for i in linears]
        self.gb = [gviews.get(f"net.{i}.bias") for i in linears]
        self.ggamma = [gviews[f"net.{i}.weight"] for i in bn_idx]
        self.gbeta = [gviews[f"net.{i}.bias"] for i in bn_idx]
        # bmm writes large gradients straight into their strided view; small ones are faster via a copy
        self.gW_direct = [w.shape[1] * w.shape[2] >= DIRECT_GRAD_MIN_ELEMENTS for w in self.W]

    @staticmethod
    def _views(flat: torch.Tensor, template: OverProjNet) -> dict[str, torch.Tensor]:
        """Per-parameter views of a flat [K, P] buffer: weights [K, out, in], vectors [K, 1, n]."""
        views, off = {}, 0
        for name, p in template.named_parameters():
            shape = tuple(p.shape) if p.dim() == 2 else (1, p.shape[0])
            views[name] = flat[:, off : off + p.numel()].view(len(flat), *shape)
            off += p.numel()
        return views

    # ---- training -------------------------------------------------------------------------------------
    def forward_train(self, x, mask, inv_cnt, mom, unbias, dmask):
        """Training-mode forward of a [K, B, n_in] batch; returns the output and the cache for backward."""
        acts, relus, bn_cache = [], [], []
        h = x
        for i in range(self.n_hidden):
            acts.append(h)
            z = torch.bmm(h, self.Wt[i])
            if self.bn:
                z, xhat, invstd = self._bn_train(z, i, mask, inv_cnt, mom, unbias)
                bn_cache.append((xhat, invstd))
            else:
                z.add_(self.b[i])
            h = z.relu_()
            relus.append(h)
        if dmask is not None:
            h = h * dmask
        acts.append(h)
        out = torch.bmm(h, self.Wt[-1]).add_(self.b[-1])
        return out, (acts, relus, bn_cache)

    def _bn_train(self, z, i, mask, inv_cnt, mom, unbias):
        """BatchNorm over each run's real samples (masked); updates that run's running statistics."""
        mean = (z * mask).sum(1, keepdim=True).mul_(inv_cnt)
        zc = z.sub_(mean)
        sq = zc * mask
        var = sq.mul_(sq).sum(1, keepdim=True).mul_(inv_cnt)
        invstd = (var + BN_EPS).rsqrt_()
        self.rm[i].lerp_(mean, mom)
        self.rv[i].lerp_(var.mul_(unbias), mom)
        xhat = zc.mul_(invstd)
        return torch.addcmul(self.beta[i], xhat, self.gamma[i]), xhat, invstd

    def backward(self, dout, cache, mask, inv_cnt, dmask) -> None:
        """Backpropagate d(loss)/d(out) [K, B, n_out]; writes all gradients into ``gflat``."""
        acts, relus, bn_cache = cache
        dz, dh = dout, None  # dh: gradient w.r.t. the current layer's input, set by the layer above
        for i in range(self.n_hidden, -1, -1):
            if i < self.n_hidden:  # hidden layer i: ReLU (and BN) backward first
                if dmask is not None and i == self.n_hidden - 1:
                    dh.mul_(dmask)
                dz = _threshold_backward(dh, relus[i], 0.0)
                if self.bn:
                    dz = self._bn_backward(dz, i, bn_cache[i], mask, inv_cnt)
            if self.gW_direct[i]:
                torch.bmm(dz.transpose(1, 2), acts[i], out=self.gW[i])
            else:
                self.gW[i].copy_(torch.bmm(dz.transpose(1, 2), acts[i]))
            if self.gb[i] is not None:
                torch.sum(dz, 1, keepdim=True, out=self.gb[i])
            if i > 0:
                dh = torch.bmm(dz, self.W[i])

    def _bn_backward(self, dy, i, cached, mask, inv_cnt):
        xhat, invstd = cached
        dbeta = torch.sum(dy, 1, keepdim=True, out=self.gbeta[i])
        dgamma = torch.sum(dy * xhat, 1, keepdim=True, out=self.ggamma[i])
        dz = (dy - dbeta * inv_cnt).sub_(xhat * (dgamma * inv_cnt))
        return dz.mul_(self.gamma[i] * invstd).mul_(mask)

    # ---- evaluation -----------------------------------------------------------------------------------
    @torch.no_grad()
    def forward_eval(self, x: torch.Tensor, bufs: Sequence[torch.Tensor] | None = None) -> torch.Tensor:
        """Eval-mode forward (running BN statistics, no dropout) of [K, N, n_in] inputs.

        ``bufs`` (from :meth:`eval_buffers`) receive the layer outputs, saving large allocations.
        """
        h = x
        for i in range(self.n_hidden + 1):
            z = torch.bmm(h, self.Wt[i]) if bufs is None else torch.bmm(h, self.Wt[i], out=bufs[i])
            if i == self.n_hidden:
                return z.add_(self.b[i])
            if self.bn:
                scale = (self.rv[i] + BN_EPS).rsqrt_().mul_(self.gamma[i])
                z.sub_(self.rm[i]).mul_(scale).add_(self.beta[i])
            else:
                z.add_(self.b[i])
            h = z.relu_()

    def eval_buffers(self, n: int) -> list[torch.Tensor]:
        """Output buffers of every layer for :meth:`forward_eval` on n samples per run."""
        return [torch.empty(self.K, n, w.shape[1]) for w in self.W]

    def load_into(self, model: OverProjNet, k: int, flat=None, buf=None, steps: int = 0) -> OverProjNet:
        """Copy run k's weights (from ``flat``/``buf``, default the current ones) into ``model``."""
        flat = self.flat if flat is None else flat
        buf = self.buf if buf is None else buf
        with torch.no_grad():
            vector_to_parameters(flat[k].clone(), model.parameters())
            off = 0
            for bn in (m for m in model.net if isinstance(m, torch.nn.BatchNorm1d)):
                c = bn.num_features
                bn.running_mean.copy_(buf[k, off : off + c])
                bn.running_var.copy_(buf[k, off + c : off + 2 * c])
                bn.num_batches_tracked.fill_(steps)
                off += 2 * c
        return model
