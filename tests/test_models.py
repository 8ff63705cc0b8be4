import pytest
import torch

from overproj_pipeline.core.models import ARCHITECTURES, OverProjNet, build_model


def _linears(model):
    return [m for m in model.net if isinstance(m, torch.nn.Linear)]


@pytest.mark.parametrize("arch", list(ARCHITECTURES))
def test_widths_and_parameter_count(arch):
    hidden = ARCHITECTURES[arch]
    model = build_model(arch)
    widths = (4, *hidden, 2)
    assert [(m.in_features, m.out_features) for m in _linears(model)] == list(zip(widths[:-1], widths[1:]))
    expected = sum(i * o + o for i, o in zip(widths[:-1], widths[1:]))
    assert sum(p.numel() for p in model.parameters()) == expected
    assert sum(isinstance(m, torch.nn.ReLU) for m in model.net) == len(hidden)
    assert isinstance(model.net[-1], torch.nn.Linear)  # no activation after the output
    assert model(torch.zeros(5, 4)).shape == (5, 2)


def test_known_parameter_counts():
    counts = {a: sum(p.numel() for p in build_model(a).parameters()) for a in ARCHITECTURES}
    assert counts["linear"] == 10 and counts["XS"] == 114 and counts["M"] == 2242 and counts["XL"] == 560898


def test_batch_norm_layers_have_no_bias():
    model = build_model("M", batch_norm=True)
    lin, bns = _linears(model), [m for m in model.net if isinstance(m, torch.nn.BatchNorm1d)]
    assert all(m.bias is None for m in lin[:-1]) and lin[-1].bias is not None
    assert [b.num_features for b in bns] == [16, 64, 16] and all(b.momentum == 0.1 for b in bns)
    kinds = [type(m).__name__ for m in model.net]
    assert kinds[:3] == ["Linear", "BatchNorm1d", "ReLU"]


def test_eval_batch_norm_uses_running_statistics():
    torch.manual_seed(0)
    model = OverProjNet((16, 8), batch_norm=True)
    bns = [m for m in model.net if isinstance(m, torch.nn.BatchNorm1d)]
    with torch.no_grad():
        for bn in bns:  # non-trivial statistics and affine parameters
            bn.running_mean.uniform_(-1, 1), bn.running_var.uniform_(0.5, 2)
            bn.weight.uniform_(0.5, 1.5), bn.bias.uniform_(-0.5, 0.5)
    x = torch.randn(6, 4)
    h = x
    for lin, bn in zip(_linears(model)[:-1], bns):
        z = h @ lin.weight.T
        h = ((z - bn.running_mean) / torch.sqrt(bn.running_var + 1e-5) * bn.weight + bn.bias).clamp(min=0)
    expected = h @ model.net[-1].weight.T + model.net[-1].bias
    with torch.no_grad():
        torch.testing.assert_close(model.eval()(x), expected)
        assert not torch.allclose(model.train()(x), expected, atol=1e-3)  # train mode uses batch statistics


def test_dropout_only_after_last_hidden_relu():
    model = OverProjNet((16, 64, 16), dropout=0.25)
    drops = [i for i, m in enumerate(model.net) if isinstance(m, torch.nn.Dropout)]
    assert len(drops) == 1 and drops[0] == len(model.net) - 2 and model.net[drops[0]].p == 0.25
    assert isinstance(model.net[drops[0] - 1], torch.nn.ReLU)
    assert not any(isinstance(m, torch.nn.Dropout) for m in build_model("M").net)


def test_default_init_is_seeded():
    torch.manual_seed(3)
    a = build_model("S")
    torch.manual_seed(3)
    b = build_model("S")
    assert all(torch.equal(x, y) for x, y in zip(a.parameters(), b.parameters()))


def test_unknown_architecture_lists_valid_names():
    with pytest.raises(ValueError, match="XS.*XL"):
        build_model("XXL")
