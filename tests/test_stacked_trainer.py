import math

import numpy as np
import pytest
import torch
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from overproj_pipeline.core.models import ARCHITECTURES, OverProjNet
from overproj_pipeline.core.training import LOSSES, RunConfig, StackedTrainer, train_stack
from overproj_pipeline.core.training.schedules import PlateauLR, one_cycle_beta1, one_cycle_lr, time_decay_lr

THR = 0.005


def _data(n, seed):
    rng = np.random.default_rng(seed)
    X = rng.random((n, 4), dtype=np.float32)
    Y = (0.5 * X[:, :2] + 0.3 * X[:, 2:] ** 2 + 0.01 * rng.standard_normal((n, 2))).astype(np.float32)
    return X, Y


def _runs(sizes=(40, 29, 61), val_sizes=(20, 31, 17)):
    """Runs with different seeds, lr, eps, weight decay and train/val sizes (5, 4 and 8 batches of 8).

    No last batch of 1 or 2 samples: torch's BatchNorm rejects 1, and with 2 the normalised output is
    +-1 whatever the input, so lower-layer gradients are pure rounding noise that AdamW then amplifies.
    """
    hps = [(1e-3, 1e-8, 1e-2), (5e-3, 1e-10, 0.0), (3e-4, 1e-6, 3e-5), (2e-3, 1e-9, 1e-4)]
    runs = []
    for k, (n, nv) in enumerate(zip(sizes, val_sizes)):
        lr, eps, wd = hps[k % len(hps)]
        runs.append(RunConfig(100 + k, lr, eps, wd, *_data(n, k), *_data(nv, 50 + k)))
    return runs


def _reference(run, hidden, batch_size, scheduler, epochs, n_steps=None, batch_norm=False, loss="mse"):
    """Train one run on its own with torch.nn, torch.optim.AdamW and torch's lr schedulers."""
    torch.manual_seed(run.seed)
    model = OverProjNet(hidden, batch_norm=batch_norm)
    opt = torch.optim.AdamW(model.parameters(), lr=run.lr, eps=run.eps, weight_decay=run.weight_decay)
    X, Y = torch.from_numpy(run.X_train), torch.from_numpy(run.Y_train)
    Xv, Yv = torch.from_numpy(run.X_val), torch.from_numpy(run.Y_val)
    total = epochs * math.ceil(len(X) / batch_size)
    if scheduler in ("one_cycle", "one_cycle_momentum"):
        sched = torch.optim.lr_scheduler.OneCycleLR(
            opt, max_lr=run.lr, total_steps=total, cycle_momentum=scheduler == "one_cycle_momentum"
        )
    elif scheduler == "time_based_decay":
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda t: (total - t) / total)
    else:
        sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.1, patience=2)
    gen = torch.Generator().manual_seed(run.seed)
    steps = 0
    for _ in range(epochs):
        model.train()
        perm = torch.randperm(len(X), generator=gen)
        for i in range(0, len(X), batch_size):
            b = perm[i : i + batch_size]
            opt.zero_grad()
            LOSSES[loss](model(X[b]), Y[b]).backward()
            opt.step()
            steps += 1
            if scheduler != "reduce_on_plateau":
                sched.step()
            if steps == n_steps:
                return model
        if scheduler == "reduce_on_plateau":
            model.eval()
            with torch.no_grad():
                sched.step(LOSSES[loss](model(Xv), Yv).item())
    return model


def _assert_same_weights(a, b, atol=1e-5):
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for name in sa:
        if name.endswith("num_batches_tracked"):
            continue
        torch.testing.assert_close(sa[name], sb[name], atol=atol, rtol=0, msg=name)


@pytest.mark.parametrize(
    "arch, scheduler, batch_norm, loss, optimizer",
    [
        ("M", "one_cycle", False, "mse", "auto"),
        ("M", "one_cycle", True, "mse", "auto"),
        ("M", "one_cycle", False, "mhoe", "fused"),
        ("M", "time_based_decay", True, "mhoe", "fused"),
        ("XS", "time_based_decay", False, "mse", "auto"),
        ("linear", "one_cycle", False, "mse", "auto"),
        ("M", "one_cycle_momentum", False, "mse", "auto"),
        ("M", "one_cycle_momentum", True, "mhoe", "fused"),
    ],
)
def test_stack_equals_independent_training_after_50_steps(arch, scheduler, batch_norm, loss, optimizer):
    runs, hidden = _runs(), ARCHITECTURES[arch]
    trainer = StackedTrainer(
        runs, hidden, 8, scheduler, loss=loss, epochs=20, batch_norm=batch_norm, optimizer=optimizer
    )
    trainer.train_steps(50)
    assert list(trainer.steps_done) == [50, 50, 50]
    for k, run in enumerate(runs):
        ref = _reference(run, hidden, 8, scheduler, 20, n_steps=50, batch_norm=batch_norm, loss=loss)
        _assert_same_weights(trainer.current_model(k), ref)


def test_reduce_on_plateau_equals_independent_training():
    runs, hidden = _runs(sizes=(24, 17, 30)), ARCHITECTURES["S"]
    for r in runs:
        r.lr = 0.05  # large enough for the validation loss to plateau and the lr to drop
    trainer = StackedTrainer(runs, hidden, 8, "reduce_on_plateau", epochs=12)
    results = trainer.fit()
    assert any(r.history["lr"].iloc[-1] < runs[0].lr for r in results)
    for k, run in enumerate(runs):
        _assert_same_weights(trainer.current_model(k), _reference(run, hidden, 8, "reduce_on_plateau", 12))


def test_non_finite_run_fails_others_finish():
    runs = _runs(sizes=(40, 29, 58, 33), val_sizes=(20, 31, 17, 12))
    runs[1].X_train = runs[1].X_train.copy()
    runs[1].X_train[7, 2] = np.nan
    results = train_stack(runs, ARCHITECTURES["M"], 8, "one_cycle", epochs=4)
    bad = results[1]
    assert bad.status == "failed" and bad.reason.startswith("loss became nan at epoch 1 step ")
    assert bad.best_epoch == 0 and math.isnan(bad.best_val_acc) and bad.history.empty
    assert all(torch.isfinite(p).all() for p in bad.model.parameters())
    for r in results[:1] + results[2:]:
        assert r.status == "ok" and r.reason is None and len(r.history) == 4
        assert all(torch.isfinite(p).all() for p in r.model.parameters())


def test_exploding_lr_run_fails_with_reason():
    runs = _runs()
    runs[0].lr = 1e10
    results = train_stack(runs, ARCHITECTURES["XS"], 8, "time_based_decay", loss="mhoe", epochs=30)
    assert results[0].status == "failed" and "loss became" in results[0].reason
    assert [r.status for r in results[1:]] == ["ok", "ok"]


def test_best_checkpoint_is_argmax_of_history():
    runs = _runs()
    for r in runs:  # a scale where the 0.005 threshold separates epochs
        r.Y_train, r.Y_val = r.Y_train * 0.05, r.Y_val * 0.05
    results = train_stack(runs, ARCHITECTURES["M"], 8, "one_cycle", epochs=10, batch_norm=True)
    for r, run in zip(results, runs):
        h = r.history
        best = h.sort_values(["val_acc", "val_loss", "epoch"], ascending=[False, True, True]).iloc[0]
        assert r.best_epoch == best["epoch"] and r.best_val_acc == best["val_acc"]
        assert not r.model.training
        with torch.no_grad():
            pred = r.model(torch.from_numpy(run.X_val))
        err = (pred - torch.from_numpy(run.Y_val)).norm(dim=1)
        assert (err <= THR).double().mean().item() == pytest.approx(r.best_val_acc)
        assert LOSSES["mse"](pred, torch.from_numpy(run.Y_val)).item() == pytest.approx(r.best_val_loss, rel=1e-4)


def test_dropout_runs_are_independent_and_eval_is_deterministic():
    runs = _runs()
    alone = StackedTrainer(runs[:1], (16, 64, 16), 8, "one_cycle", epochs=5, dropout=0.5)
    stacked = StackedTrainer(runs, (16, 64, 16), 8, "one_cycle", epochs=5, dropout=0.5)
    alone.train_steps(20)
    stacked.train_steps(20)
    _assert_same_weights(alone.current_model(0), stacked.current_model(0), atol=1e-6)
    model = stacked.current_model(1)
    x = torch.from_numpy(runs[1].X_val)
    no_dropout = OverProjNet((16, 64, 16))
    vector_to_parameters(parameters_to_vector(model.parameters()), no_dropout.parameters())
    with torch.no_grad():
        assert torch.equal(model(x), no_dropout(x))  # eval: dropout is the identity
        assert not torch.allclose(model.train()(x), no_dropout(x))  # train: it is not
        model.eval()
        torch.testing.assert_close(stacked.net.forward_eval(stacked.Xv)[1, : len(x)], model(x))
    plain = StackedTrainer(runs[:1], (16, 64, 16), 8, "one_cycle", epochs=5)
    plain.train_steps(20)
    diff = (plain.current_model(0).net[0].weight - alone.current_model(0).net[0].weight).abs().max()
    assert diff > 1e-4  # dropout really changed training


def test_losses():
    pred, target = torch.tensor([[1.0, 2.0], [0.0, -1.0]]), torch.tensor([[0.0, 0.0], [0.5, 1.0]])
    # errors 1, 2, -0.5, -2
    assert LOSSES["mse"](pred, target).item() == pytest.approx((1 + 4 + 0.25 + 4) / 4)
    assert LOSSES["mse"](pred, target).item() == pytest.approx(torch.nn.functional.mse_loss(pred, target).item())
    assert LOSSES["mhoe"](pred, target).item() == pytest.approx((1 + 16 + 0.0625 + 16) / 4)


def _torch_lrs(make_sched, lr, steps):
    opt = torch.optim.AdamW([torch.nn.Parameter(torch.zeros(1))], lr=lr)
    sched = make_sched(opt)
    out = []
    for _ in range(steps):
        out.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    return np.array(out)


@pytest.mark.parametrize("total", [100, 37])
def test_one_cycle_matches_torch(total):
    ref = _torch_lrs(
        lambda o: torch.optim.lr_scheduler.OneCycleLR(o, max_lr=3e-3, total_steps=total, cycle_momentum=False),
        3e-3,
        total,
    )
    np.testing.assert_allclose(one_cycle_lr(3e-3, np.arange(total), total), ref, rtol=1e-12, atol=0)


@pytest.mark.parametrize("total", [100, 37])
def test_one_cycle_beta1_matches_torch_momentum_cycling(total):
    opt = torch.optim.AdamW([torch.nn.Parameter(torch.zeros(1))], lr=1e-3)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=1e-3, total_steps=total)  # cycle_momentum default on
    ref = []
    for _ in range(total):
        ref.append(opt.param_groups[0]["betas"][0])
        opt.step()
        sched.step()
    got = one_cycle_beta1(np.arange(total), total)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=0)
    assert (
        got[0] == pytest.approx(0.95) and got.min() == pytest.approx(0.85, abs=1e-3) and got[-1] == pytest.approx(0.95)
    )


def test_momentum_cycling_changes_training():
    """The cycled beta1 really reaches AdamW: the same runs end elsewhere than with one_cycle's fixed 0.9."""
    fixed = StackedTrainer(_runs(), ARCHITECTURES["M"], 8, "one_cycle", epochs=5)
    cycled = StackedTrainer(_runs(), ARCHITECTURES["M"], 8, "one_cycle_momentum", epochs=5)
    fixed.train_steps(20)
    cycled.train_steps(20)
    assert not torch.equal(fixed.net.flat, cycled.net.flat)


def test_time_decay_matches_lambda_lr():
    T = 50
    ref = _torch_lrs(lambda o: torch.optim.lr_scheduler.LambdaLR(o, lambda t: (T - t) / T), 1e-3, T)
    np.testing.assert_allclose(time_decay_lr(1e-3, np.arange(T), T), ref, rtol=1e-12)


def test_plateau_matches_torch():
    metrics = [1.0, 0.9, 0.95, 0.91, 0.92, 0.93, 0.5, 0.6, 0.6, 0.6, 0.6, 0.6, 0.6, 0.6]
    opt = torch.optim.AdamW([torch.nn.Parameter(torch.zeros(1))], lr=1e-2)
    ref = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.1, patience=2)
    mine = PlateauLR([1e-2, 1e-2])
    for m in metrics:
        ref.step(m)
        lr = mine.step([m, m], active=[True, False])
        assert lr[0] == pytest.approx(opt.param_groups[0]["lr"], rel=1e-12) and lr[1] == 1e-2


def test_bad_arguments():
    with pytest.raises(ValueError, match="scheduler"):
        StackedTrainer(_runs(), (16,), 8, "cosine")
    with pytest.raises(ValueError, match="loss"):
        StackedTrainer(_runs(), (16,), 8, "one_cycle", loss="mae")


def test_progress_bar_run():
    results = train_stack(_runs(), (16,), 16, "one_cycle", epochs=2, progress=True, desc="smoke")
    assert all(len(r.history) == 2 for r in results)
