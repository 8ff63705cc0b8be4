"""Cheaper XL training without moving a bit: the direct fused AdamW and the one-pass moment flush against the code
they replaced, a run's numbers independent of its stack-mates, and stacks capped by their cache working set."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from overproj_pipeline.core import cpu
from overproj_pipeline.core.training import RunConfig, StackedTrainer, adamw, stacked, train_stack
from overproj_pipeline.core.training.stacked import (
    STACK_BYTES_OPTION,
    max_runs_per_stack,
    run_working_set_bytes,
    stack_chunks,
    train_part,
)
from overproj_pipeline.tools.bench_training import benchmark_training, lean_training, synthetic_set


# ---- the code the optimised path replaced, kept here as the reference ------------------------------------------
class ReferenceFusedAdamW:
    """The former FusedAdamW: torch.optim.AdamW(fused=True), one param group per run."""

    def __init__(self, flat, gflat, eps, weight_decay) -> None:
        self.rows = [flat[k] for k in range(len(flat))]
        self.grows = [gflat[k] for k in range(len(flat))]
        groups = [
            {"params": [r], "lr": 0.0, "eps": float(e), "weight_decay": float(w)}
            for r, e, w in zip(self.rows, eps, weight_decay)
        ]
        self.opt = torch.optim.AdamW(groups, betas=(adamw.BETA1, adamw.BETA2), fused=True)

    def prepare_epoch(self, lr, t0, active, beta1=None) -> None:
        self.lr, self.active = lr.tolist(), active.tolist()
        self.beta1 = None if beta1 is None else beta1.tolist()

    def step(self, s: int) -> None:
        lr, active = self.lr[s], self.active[s]
        for k, group in enumerate(self.opt.param_groups):
            if active[k]:
                group["lr"] = lr[k]
                if self.beta1 is not None:
                    group["betas"] = (self.beta1[s][k], adamw.BETA2)
                self.rows[k].grad = self.grows[k]
            else:
                self.rows[k].grad = None
        self.opt.step()

    def reset(self, k: int) -> None:
        self.rows[k].grad = None

    def flush_tiny(self) -> None:
        for state in self.opt.state.values():
            reference_zero_tiny(state["exp_avg"], state["exp_avg_sq"])


def reference_zero_tiny(*moments: torch.Tensor) -> None:
    for t in moments:
        t.masked_fill_(t.abs() < adamw.TINY_MOMENT, 0.0)


def _edge_values(n: int, seed: int) -> torch.Tensor:
    """float32 values over the whole exponent range, both signs, every neighbour of TINY_MOMENT, and specials."""
    g = torch.Generator().manual_seed(seed)
    exponent = torch.randint(-149, 128, (n,), generator=g).double()
    sign = torch.where(torch.rand(n, generator=g) < 0.5, -1.0, 1.0).double()
    x = (sign * (1 + torch.rand(n, generator=g, dtype=torch.float64)) * torch.pow(2.0, exponent)).float()
    tiny = torch.tensor(adamw.TINY_MOMENT, dtype=torch.float32).view(torch.int32)
    near = (torch.arange(-300, 300, dtype=torch.int32) + tiny).view(torch.float32)
    specials = torch.tensor([0.0, -0.0, float("nan"), float("inf"), -float("inf"), 1e-45, -1e-45, 1.1754944e-38])
    return torch.cat([near, -near, specials, x])


def test_zero_tiny_is_bitwise_the_masked_fill_it_replaced():
    for seed, offset in enumerate(range(5)):
        x = _edge_values(100_000, seed)[offset:]  # different alignments of the vectorised loop
        got, want = x.clone(), x.clone()
        adamw._zero_tiny(got)
        reference_zero_tiny(want)
        assert torch.equal(got.view(torch.int32), want.view(torch.int32))
        assert (want == 0).sum() > 600  # the neighbours below TINY_MOMENT were zeroed


@pytest.mark.parametrize("cycled", [False, True])
def test_fused_adamw_is_bitwise_torch_optim_adamw(cycled):
    """Direct torch._fused_adamw_ calls vs torch.optim.AdamW(fused=True): per-run lr/eps/wd, cycled beta1, runs
    that skip steps, tiny moments flushed."""
    K, P, S = 3, 70_001, 12
    g = torch.Generator().manual_seed(0)
    flat = torch.randn(K, P, generator=g)
    eps, wd = [1e-8, 7.14e-9, 1e-10], [2.66e-5, 0.0, 1e-2]
    new_p, ref_p = flat.clone(), flat.clone()
    new_g, ref_g = torch.zeros_like(flat), torch.zeros_like(flat)
    new, ref = adamw.FusedAdamW(new_p, new_g, eps, wd), ReferenceFusedAdamW(ref_p, ref_g, eps, wd)
    rng = np.random.default_rng(0)
    scale = torch.tensor([[1.0], [1e-8], [1e-4]])
    for epoch in range(3):
        lr = rng.uniform(1e-4, 1e-2, (S, K))
        active = rng.random((S, K)) < 0.8
        beta1 = rng.uniform(0.85, 0.95, (S, K)) if cycled else None
        new.prepare_epoch(lr, np.zeros(K, np.int64), active, beta1)
        ref.prepare_epoch(lr, np.zeros(K, np.int64), active, beta1)
        for s in range(S):
            grad = torch.randn(K, P, generator=g) * torch.rand(K, P, generator=g).lt(0.5)  # half exact zeros
            grad *= scale  # run 1's gradients as small as its eps: the eps term shows in its update
            new_g.copy_(grad)
            ref_g.copy_(grad)
            new.step(s)
            ref.step(s)
        new.flush_tiny()
        ref.flush_tiny()
        assert torch.equal(new_p, ref_p), epoch
    for k in range(K):
        state = ref.opt.state[ref.rows[k]]
        assert torch.equal(new.exp_avg[k], state["exp_avg"]) and torch.equal(new.exp_avg_sq[k], state["exp_avg_sq"])
        assert torch.equal(new.state_step[k], state["step"])


def _data(n, seed):
    rng = np.random.default_rng(seed)
    X = rng.random((n, 4), dtype=np.float32)
    Y = (0.5 * X[:, :2] + 0.3 * X[:, 2:] ** 2 + 0.01 * rng.standard_normal((n, 2))).astype(np.float32)
    return X, Y


def _runs(n=3):
    hps = [(1e-3, 1e-8, 1e-2), (5e-3, 1e-10, 0.0), (3e-4, 1e-6, 3e-5), (2e-3, 1e-9, 1e-4)]
    sizes, val_sizes = (40, 29, 61, 33), (20, 31, 17, 12)
    return [RunConfig(100 + k, *hps[k], *_data(sizes[k], k), *_data(val_sizes[k], 50 + k)) for k in range(n)]


def _same(a, b) -> bool:
    sa, sb = a.model.state_dict(), b.model.state_dict()
    return (
        all(torch.equal(sa[n], sb[n]) for n in sa)
        and a.history.equals(b.history)
        and (a.best_epoch, a.steps, a.status) == (b.best_epoch, b.steps, b.status)
    )


@pytest.mark.parametrize(
    "arch, options",
    [
        ("M", {"optimizer": "fused"}),
        ("M", {"optimizer": "fused", "batch_norm": True, "loss": "mhoe"}),
        ("M", {"optimizer": "vector", "dropout": 0.25}),
        ("XS", {}),
    ],
)
def test_trainer_is_bitwise_the_former_optimizer_and_flush(monkeypatch, arch, options):
    """The whole trainer with the optimised AdamW and flush vs the same trainer with the code they replaced."""
    runs = _runs()
    got = StackedTrainer(runs, arch, 8, "one_cycle_momentum", epochs=4, **options).fit()
    monkeypatch.setattr(stacked, "FusedAdamW", ReferenceFusedAdamW)
    monkeypatch.setattr(adamw, "_zero_tiny", reference_zero_tiny)
    want = StackedTrainer(runs, arch, 8, "one_cycle_momentum", epochs=4, **options).fit()
    assert all(_same(a, b) for a, b in zip(got, want))


@pytest.mark.parametrize(
    "arch, options",
    [
        ("XL", {}),
        ("M", {"optimizer": "fused", "batch_norm": True}),
        ("M", {"optimizer": "vector", "loss": "mhoe"}),
        ("S", {"dropout": 0.1}),
    ],
)
def test_a_run_does_not_depend_on_its_stack_mates(arch, options):
    """What splitting a stack relies on: each run of a stack of 3 (different train and validation sizes) equals
    that run trained alone, bit for bit, once its validation set is padded to the stack's longest (the float sum
    of its validation loss runs over the padded rows)."""
    runs = _runs()
    epochs = 2 if arch == "XL" else 4
    together = StackedTrainer(runs, arch, 8, "one_cycle_momentum", epochs=epochs, **options).fit()
    longest = max(len(r.X_val) for r in runs)
    for run, result in zip(runs, together):
        [alone] = StackedTrainer([run], arch, 8, "one_cycle_momentum", epochs=epochs, val_rows=longest, **options).fit()
        assert _same(alone, result)


def test_train_stack_caps_stacks_by_their_working_set(monkeypatch):
    sizes = []
    real = stacked.StackedTrainer

    def spy(runs, *args, **kwargs):
        sizes.append(len(runs))
        return real(runs, *args, **kwargs)

    runs = _runs(4) + _runs(1)  # validation sizes 20, 31, 17, 12, 20: each stack pads to 31, as the whole does
    one = train_stack(runs, "M", 8, "one_cycle", epochs=2, workers=1, stack_bytes=1 << 40)
    monkeypatch.setattr(stacked, "StackedTrainer", spy)
    split = train_stack(runs, "M", 8, "one_cycle", epochs=2, workers=1, stack_bytes=2 * run_working_set_bytes("M"))
    assert sizes == [2, 2, 1]
    assert all(_same(a, b) for a, b in zip(one, split))
    sizes.clear()
    train_part((runs[:3], "M", 8, "one_cycle", {"epochs": 1, STACK_BYTES_OPTION: 1}))  # the budget a parent sends
    assert sizes == [1, 1, 1]


def test_working_set_and_stack_caps():
    xl = run_working_set_bytes("XL")
    assert xl == 16 * 560_898  # 4 fp32 copies of XL's parameters, about 9 MB
    # BN: a scale and a shift per hidden unit instead of a bias
    assert run_working_set_bytes("M", {"batch_norm": True}) == run_working_set_bytes("M") + 16 * (16 + 64 + 16)
    assert max_runs_per_stack("XL", stack_bytes=8 << 20) == 1
    assert max_runs_per_stack("XL", stack_bytes=1) == 1  # never 0
    assert max_runs_per_stack("XL", stack_bytes=3 * xl) == 3
    assert max_runs_per_stack("M", stack_bytes=8 << 20) == 233
    assert stack_chunks(5, 2) == [[0, 1], [2, 3], [4]]
    assert stack_chunks(4, 4) == [[0, 1, 2, 3]] and stack_chunks(4, 1) == [[0], [1], [2], [3]]


def _fake_cache(root, size="32768K", shared="0-1"):
    for index, (level, kind, sz) in enumerate([("1", "Data", "32K"), ("2", "Unified", "512K"), ("3", "Unified", size)]):
        d = root / f"index{index}"
        d.mkdir()
        (d / "level").write_text(level + "\n")
        (d / "type").write_text(kind + "\n")
        (d / "size").write_text(sz + "\n")
        (d / "shared_cpu_list").write_text((shared if level == "3" else "0") + "\n")


def test_cache_budget(monkeypatch, tmp_path):
    for var in (cpu.L3_VAR, cpu.STACK_BYTES_VAR, cpu.WORKERS_VAR):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(cpu.os, "sched_getaffinity", lambda pid: {0, 1})
    _fake_cache(tmp_path)
    assert cpu._read_l3(str(tmp_path)) == (32 << 20, 2)
    monkeypatch.setattr(cpu, "_CACHE_ROOT", str(tmp_path))
    assert cpu.l3_cache_bytes() == 32 << 20
    assert cpu.stack_cache_bytes() == 8 << 20  # half of 32 MiB over two workers
    assert cpu.stack_cache_bytes(workers=1) == 16 << 20
    assert cpu.stack_cache_bytes(workers=8) == 8 << 20  # only 2 cores share this L3
    assert cpu.stack_cache_bytes(12345) == 12345
    monkeypatch.setenv(cpu.STACK_BYTES_VAR, "4M")
    assert cpu.stack_cache_bytes() == 4 << 20 and cpu.stack_cache_bytes(1) == 1
    monkeypatch.delenv(cpu.STACK_BYTES_VAR)
    monkeypatch.setenv(cpu.L3_VAR, "64MiB")
    assert cpu.l3_cache_bytes() == 64 << 20 and cpu.stack_cache_bytes() == 16 << 20
    monkeypatch.setenv(cpu.L3_VAR, "lots")
    with pytest.raises(ValueError, match="OVERPROJ_L3_BYTES must be a positive number of bytes"):
        cpu.l3_cache_bytes()
    monkeypatch.delenv(cpu.L3_VAR)
    monkeypatch.setattr(cpu, "_CACHE_ROOT", str(tmp_path / "missing"))  # no sysfs (not Linux, a container hiding it)
    assert cpu.l3_cache_bytes() == cpu.DEFAULT_L3_BYTES
    with pytest.raises(ValueError, match="stack_bytes must be >= 1"):
        cpu.stack_cache_bytes(0)


def test_parse_bytes():
    assert [cpu._parse_bytes(s, "X") for s in ("33554432", "32768K", "32M", "1G", "512 KiB")] == [
        32 << 20,
        32 << 20,
        32 << 20,
        1 << 30,
        512 << 10,
    ]
    assert cpu._cpu_list("0-3,8\n") == {0, 1, 2, 3, 8}


def test_lean_loop_trains_what_the_trainer_trains():
    """The bench's stock-PyTorch loop is a fair comparison: the same training, up to float rounding (addmm/mm
    instead of bmm)."""
    X, Y, Xv, Yv = synthetic_set(60, 30)
    hp = {"batch_size": 8, "lr": 1e-3, "scheduler": "one_cycle_momentum", "eps": 1e-9, "weight_decay": 1e-5}
    models = []
    timing = lean_training("M", 2, 3, X, Y, Xv, Yv, hp, models=models)
    assert timing.runs == 2 and len(timing.epoch_s) == 3 and len(models) == 2
    for seed, model in enumerate(models):
        run = RunConfig(seed, hp["lr"], hp["eps"], hp["weight_decay"], X, Y, Xv, Yv)
        trainer = StackedTrainer([run], "M", 8, hp["scheduler"], epochs=3)
        trainer.fit()
        want = trainer.current_model(0).state_dict()
        for name, value in model.state_dict().items():
            torch.testing.assert_close(value, want[name], atol=1e-5, rtol=0)
    split = benchmark_training("M", 3, 2, X, Y, Xv, Yv, hp, stack_bytes=1)  # three stacks of one run
    assert split.runs == 3 and len(split.epoch_s) == 2 and split.ms_per_model_epoch > 0
