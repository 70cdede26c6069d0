"""The training-time symmetries are exact: transforming a readout equals rendering the
transformed events, and the θ label moves as the transformed impact point's bin does."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch is in the [train] extra")

from edge_ttc.bins import theta_bin, theta_deg  # noqa: E402
from edge_ttc.errors import ConfigError  # noqa: E402
from edge_ttc.events import make_events  # noqa: E402
from edge_ttc.filterbank import render  # noqa: E402
from edge_ttc.profiles import load_profile  # noqa: E402
from edge_ttc.train.symmetry import (  # noqa: E402
    ELEMENTS,
    Symmetry,
    check_profile,
    theta_map,
    transform,
)

CX, CY = 319.5, 239.5  # the sensor centre, where the profiles' crop is centred


def _transform_events(ev, element):
    """The same element applied to sensor coordinates about the crop's centre."""
    transpose, mirror_u, mirror_v = element
    u = ev["x"].astype(np.float64) - CX
    v = ev["y"].astype(np.float64) - CY
    if transpose:
        u, v = v, u
    if mirror_u:
        u = -u
    if mirror_v:
        v = -v
    u, v = np.rint(u + CX), np.rint(v + CY)
    ok = (u >= 0) & (u < 640) & (v >= 0) & (v < 480)
    return make_events(ev["t"][ok], u[ok].astype(np.uint16), v[ok].astype(np.uint16),
                       ev["p"][ok])


@pytest.fixture(scope="module")
def blob_events():
    """A moving blob with polarity and a few far-off events (some leave the crop)."""
    rng = np.random.default_rng(5)
    n = 20000
    t = np.sort(rng.integers(0, 8000, n))
    u = np.clip(250 + t / 80 + rng.normal(0, 6, n), 0, 639)
    v = np.clip(150 + t / 120 + rng.normal(0, 6, n), 0, 479)
    u[::50] = rng.integers(0, 640, u[::50].size)
    return make_events(t, np.rint(u).astype(np.uint16), np.rint(v).astype(np.uint16),
                       rng.integers(0, 2, n).astype(np.uint8))


@pytest.mark.parametrize("element", ELEMENTS["d4"])
def test_tensor_symmetry_equals_rendering_the_transformed_events(blob_events, element):
    profile = load_profile("dart")
    t0, x0 = render(blob_events, profile)
    t1, x1 = render(_transform_events(blob_events, element), profile)
    common = np.intersect1d(t0, t1)
    a = x0[np.isin(t0, common)]
    b = x1[np.isin(t1, common)]
    assert common.size >= 6
    assert np.array_equal(transform(torch.from_numpy(a), element).numpy(), b)
    sym = Symmetry("d4")  # the batch path gives the same tensor for that element
    pick = torch.full((len(a),), sym.elements.index(element))
    got, _ = sym.apply(torch.from_numpy(a), torch.zeros(len(a), dtype=torch.long), pick)
    assert np.array_equal(got.numpy(), b)


@pytest.mark.parametrize("element", ELEMENTS["d4"])
def test_theta_labels_follow_the_impact_point(element):
    rng = np.random.default_rng(1)
    mapping = theta_map(element)
    for _ in range(200):
        x, y = rng.normal(0, 0.1, 2)
        transpose, mirror_u, mirror_v = element
        xt, yt = (y, x) if transpose else (x, y)
        xt, yt = (-xt if mirror_u else xt), (-yt if mirror_v else yt)
        assert mapping[int(theta_bin(theta_deg(x, y)))] == int(theta_bin(theta_deg(xt, yt)))


def test_batch_transform_is_seeded_and_leaves_its_input_alone():
    x = torch.randint(0, 255, (16, 2, 8, 8), dtype=torch.uint8)
    th = torch.randint(0, 12, (16,))
    keep = x.clone()
    sym = Symmetry("d4")
    a = sym(x, th, torch.Generator().manual_seed(3))
    b = sym(x, th, torch.Generator().manual_seed(3))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1]) and torch.equal(x, keep)
    assert not torch.equal(a[0], x)
    flip = Symmetry("flip_x")(x, th, torch.Generator().manual_seed(3))
    moved = (flip[0] != x).flatten(1).any(1)
    assert torch.equal(flip[1][~moved], th[~moved])


def test_symmetry_needs_a_centred_square_crop():
    check_profile(load_profile("dart"), "d4")
    off = load_profile("dart", {"filterbank.crop": [0, 0, 112, 112]})
    with pytest.raises(ConfigError, match="centred"):
        check_profile(off, "d4")
    check_profile(off, "none")


@pytest.mark.parametrize("element", ELEMENTS["d4"])
def test_inverse_transform_undoes_transform(element):
    from edge_ttc.train.symmetry import inverse_transform

    x = torch.arange(2 * 3 * 4 * 4).reshape(2, 3, 4, 4)
    assert torch.equal(inverse_transform(transform(x, element), element), x)
    assert torch.equal(transform(inverse_transform(x, element), element), x)


def test_d2_is_the_mirrors_and_the_half_turn():
    assert set(ELEMENTS["d2"]) == {(False, False, False), (False, True, False),
                                   (False, False, True), (False, True, True)}
    assert theta_map((False, True, True)) == [(j + 6) % 12 for j in range(12)]  # 180°


def test_the_command_lines_name_every_ensemble():
    from edge_ttc.train.config import ENSEMBLES

    assert set(ENSEMBLES) == set(ELEMENTS)
