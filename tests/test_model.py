"""The network: shapes, the config round trip, and the integer stem's exactness."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch is in the [train] extra")

from edge_ttc.errors import ConfigError  # noqa: E402
from edge_ttc.train.model import ModelConfig, TTCNet, count_macs  # noqa: E402


def _patches(x: np.ndarray) -> np.ndarray:
    """(C, H, W) -> (H/4·W/4, C·16): each 4×4 patch as one row, in conv-weight order."""
    c, h, w = x.shape
    return x.reshape(c, h // 4, 4, w // 4, 4).transpose(1, 3, 0, 2, 4).reshape(-1, c * 16)


def test_shapes_and_softmax():
    torch.manual_seed(0)
    net = TTCNet(ModelConfig()).eval()
    x = torch.randint(0, 256, (3, 20, 240, 240), dtype=torch.uint8)
    tau, r, theta = net(x)
    assert tau.shape == (3,) and r.shape == (3, 4) and theta.shape == (3, 12)
    _, pr, pt = net.predict(x)
    assert torch.allclose(pr.sum(1), torch.ones(3)) and torch.allclose(pt.sum(1), torch.ones(3))


def test_stem_is_an_exact_integer_matmul():
    """What training computes equals int8 weights × uint8 patches, integer-exact."""
    torch.manual_seed(1)
    net = TTCNet(ModelConfig())
    rng = np.random.default_rng(0)
    x = rng.integers(0, 256, (20, 240, 240)).astype(np.uint8)  # worst case: dense and large
    q, mult, bias = net.stem.quantised()
    assert q.dtype == torch.int8 and int(q.abs().max()) == 127
    acc = _patches(x).astype(np.int64) @ q.numpy().reshape(q.shape[0], -1).T.astype(np.int64)
    assert np.abs(acc).max() < 2**24  # float32 holds every such sum exactly
    expect = (acc.astype(np.float32) * mult.numpy() + bias.numpy()).reshape(60, 60, -1)
    got = net.stem(torch.from_numpy(x)[None].float()).detach().numpy()[0].transpose(1, 2, 0)
    assert np.array_equal(got, expect)


def test_stem_gradient_flows_through_rounding():
    net = TTCNet(ModelConfig())
    x = torch.randint(0, 256, (2, 20, 240, 240), dtype=torch.uint8)
    tau, r, theta = net(x)
    (tau.sum() + r.sum() + theta.sum()).backward()
    assert net.stem.weight.grad is not None and net.stem.weight.grad.abs().sum() > 0


def test_config_round_trip_and_validation():
    cfg = ModelConfig(stem_channels=8, widths=(8, 8, 16, 16, 16))
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match="unknown"):
        ModelConfig.from_dict({**cfg.to_dict(), "depth": 3})
    with pytest.raises(ConfigError):
        ModelConfig(widths=(8, 8))
    assert 10e6 < count_macs(ModelConfig()) < 40e6


def test_soft_argmax_finds_a_peak_and_feeds_the_heads():
    from edge_ttc.train.model import coord_maps, soft_argmax

    coords = coord_maps(14)[0].reshape(2, -1).t()
    logits = torch.full((1, 2, 14, 14), -50.0)
    logits[0, 0, 3, 11] = 50.0  # row 3, column 11
    logits[0, 1] = 0.0  # flat: the centre
    kp = soft_argmax(logits, coords)[0]
    step = 2 / 13
    assert kp[0] == pytest.approx(-1 + 11 * step) and kp[1] == pytest.approx(-1 + 3 * step)
    assert kp[2] == pytest.approx(0.0, abs=1e-6) and kp[3] == pytest.approx(0.0, abs=1e-6)
    torch.manual_seed(0)
    net = TTCNet(ModelConfig(input_size=112, keypoints=4)).eval()
    assert net.hidden.in_features == 32 * 4 * 4 + 8 and "kp_coords" not in net.state_dict()
    x = torch.from_numpy((np.random.default_rng(0).random((1, 20, 112, 112)) < 0.05)
                         .astype(np.uint8) * 90)
    before = net.predict(x)[0]
    with torch.no_grad():
        net.hidden.weight[:, -8:] += 1.0  # only the keypoint inputs' weights
    assert not torch.equal(net.predict(x)[0], before)
    with pytest.raises(ConfigError, match="keypoints"):
        ModelConfig(keypoints=99)


def test_coordinate_maps_start_silent_and_stay_out_of_the_checkpoint():
    from edge_ttc.train.loop import init_weights

    torch.manual_seed(0)
    net = init_weights(TTCNet(ModelConfig(coord_channels=2)), "kaiming").eval()
    assert float(net.coord_conv.weight.detach().abs().sum()) == 0.0
    state = net.state_dict()
    assert "coord_conv.weight" in state and "coords" not in state
    plain = TTCNet(ModelConfig()).eval()
    plain.load_state_dict({k: v for k, v in state.items() if not k.startswith("coord_conv")})
    x = torch.from_numpy((np.random.default_rng(0).random((2, 20, 240, 240)) < 0.05)
                         .astype(np.uint8) * 90)
    for a, b in zip(net.predict(x), plain.predict(x), strict=True):
        assert torch.equal(a, b)  # zero coordinate weights: exactly the network without them
    with torch.no_grad():
        net.coord_conv.weight.fill_(0.1)
    assert not torch.equal(net.predict(x)[0], plain.predict(x)[0])


def test_exponential_tau_is_the_linear_heads_value_exponentiated():
    """tau_output="exp" changes only how the τ head's value becomes seconds: same weights,
    τ_exp = s · exp(τ_linear / s), positive whatever the input."""
    torch.manual_seed(2)
    lin = TTCNet(ModelConfig(input_size=112, tau_scale_s=0.2)).eval()
    exp = TTCNet(ModelConfig(input_size=112, tau_scale_s=0.2, tau_output="exp")).eval()
    exp.load_state_dict(lin.state_dict())
    x = torch.randint(0, 256, (4, 20, 112, 112), dtype=torch.uint8)
    t_lin, r_lin, _ = lin(x)
    t_exp, r_exp, _ = exp(x)
    assert torch.allclose(t_exp, 0.2 * torch.exp(t_lin / 0.2), rtol=1e-5)
    assert bool((t_exp > 0).all()) and torch.equal(r_lin, r_exp)
    with pytest.raises(ConfigError, match="tau_output"):
        ModelConfig(tau_output="log")


def test_ensemble_predict_is_the_mean_of_the_transformed_readouts():
    """ModelConfig.ensemble: each element's transformed readout, θ mapped back, averaged."""
    import dataclasses

    from edge_ttc.train.symmetry import ELEMENTS, theta_map, transform

    torch.manual_seed(3)
    cfg = ModelConfig(input_size=112, stem_channels=8, widths=(8, 8, 16, 16, 16),
                      head_channels=8, hidden=16)
    net = TTCNet(cfg).eval()
    ens = net.with_ensemble("d4").eval()
    assert ens.config == dataclasses.replace(cfg, ensemble="d4") and net.config.ensemble == "none"
    x = (torch.rand(3, 20, 112, 112) * 80).to(torch.uint8)
    tau, p_r, p_theta = ens.predict(x)
    parts = []
    for e in ELEMENTS["d4"]:
        t, r, th = net.predict(transform(x, e))
        parts.append((t, r, th[:, theta_map(e)]))
    for k, got in enumerate((tau, p_r, p_theta)):
        want = torch.stack([p[k] for p in parts]).mean(0)
        torch.testing.assert_close(got, want)
    torch.testing.assert_close(p_theta.sum(1), torch.ones(3))
    # a readout symmetric under the half turn gives θ probabilities symmetric under it
    xs = torch.maximum(x, transform(x, (False, True, True)))
    _, _, pt = net.with_ensemble("d2").eval().predict(xs)
    torch.testing.assert_close(pt, pt[:, [(j + 6) % 12 for j in range(12)]])


def test_unknown_ensemble_is_refused():
    with pytest.raises(ConfigError, match="ensemble must be one of"):
        ModelConfig(ensemble="c8")
