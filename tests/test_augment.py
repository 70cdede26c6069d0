"""Event augmentations against the physics: an augmented recording must look, statistically, like
a fresh simulation of the transformed flight with the same pixel-model seed.

The comparison scenes have a uniform background and no noise: the background behind a moved
object is different in a fresh simulation (other contrast, other event counts) and no event edit
can know it; with a uniform one, what is left to compare is what the augmentation claims to
get right, the geometry (parallax, rotation) and the event density. Refractory period, threshold
mismatch and the pixels' random initial state stay on.
"""

from __future__ import annotations

import json
import os
from functools import lru_cache

import numpy as np
import pytest

from edge_ttc.augment import (
    TIP_BODY,
    Augmentation,
    Base,
    augment,
    cell_histogram,
    cell_of,
    event_geometry,
    object_mask,
    plan_variants,
    rotate,
    shift_impact,
    swept_area,
)
from edge_ttc.errors import ConfigError
from edge_ttc.events import make_events
from edge_ttc.labels import GroundTruth, labels_at, readout_times
from edge_ttc.profiles import load_profile
from edge_ttc.sim import SimConfig, apply_overrides, simulate, with_noise
from edge_ttc.sim.scene import transformed

PROFILE = load_profile("dart")
UNIFORM = ["scene.texture_contrast=0", "scene.tile_px=0", "scene.vignetting=0",
           "dart.distance_min_m=0.6", "dart.distance_max_m=0.7"]  # short shots: ~30 ms
SET_SEED = 3
SHIFT_M = 0.02  # a 2 cm move of the impact: more than half an R bin
ROTATION_DEG = 35.0
PERIOD = 1000  # the dart profile's readout period


def slow_scale() -> float:
    return float(os.environ.get("EDGE_TTC_SLOW_SCALE", "0.25"))


@lru_cache(maxsize=1)
def cfg(noise: str = "none") -> SimConfig:
    return apply_overrides(with_noise(SimConfig(object="dart"), noise), UNIFORM)


def shift_for(truth: GroundTruth, magnitude: float = SHIFT_M) -> tuple[float, float]:
    """A shift fixed in advance for every shot: about towards the optical axis (the way the
    balancer moves impacts into inner R bins), turned by 0.6 rad so both axes move."""
    a = np.arctan2(-truth.impact.y_m, -truth.impact.x_m) + 0.6
    return float(magnitude * np.cos(a)), float(magnitude * np.sin(a))


@lru_cache(maxsize=8)
def original(index: int):
    return simulate(cfg(), SET_SEED, index)


@lru_cache(maxsize=32)
def shot(index: int, magnitude: float = SHIFT_M):
    """(truth, events, shift, fresh shifted sim, fresh rotated sim) of one dart shot: the
    fresh ones film the transformed flight with the same seeds (background, pixels, sensor)."""
    res = original(index)
    truth = GroundTruth.from_sim(res, f"dart_{index:05d}")
    shift = shift_for(truth, magnitude)
    shifted = simulate(cfg(), SET_SEED, index, scene=transformed(res.scene, 0.0, shift))
    rotated = simulate(cfg(), SET_SEED, index, scene=transformed(res.scene, ROTATION_DEG))
    return truth, res.events, shift, shifted, rotated


def full_view_readouts(*truths: GroundTruth) -> np.ndarray:
    """Readout windows [t, t + 1 ms) in which the object is wholly on the sensor in every one
    of ``truths`` (events of parts off the sensor cannot be moved onto it)."""
    t0 = max(tr.t_first_event_us for tr in truths)
    t1 = min(min(tr.impact.t_us, tr.t_gone_us) for tr in truths)
    keep = []
    for a in np.arange(t0 // PERIOD * PERIOD, t1 - PERIOD, PERIOD):
        ok = True
        for tr in truths:
            box = tr.object_box(np.linspace(a, a + PERIOD, 5))
            cam = tr.camera
            ok &= bool(~np.isnan(box).any() and (box[:, :2] >= 2).all()
                       and (box[:, 2] <= cam.width - 3).all()
                       and (box[:, 3] <= cam.height - 3).all())
        if ok:
            keep.append(a)
    return np.asarray(keep, np.int64)


def window_stats(ev: np.ndarray, starts: np.ndarray):
    """Event count and centroid (x, y) per readout window."""
    k = np.searchsorted(starts, ev["t"], side="right") - 1
    inside = (k >= 0) & (ev["t"] < starts[np.maximum(k, 0)] + PERIOD)
    k, e = k[inside], ev[inside]
    n = np.bincount(k, minlength=starts.size)
    sx = np.bincount(k, e["x"].astype(np.float64), starts.size)
    sy = np.bincount(k, e["y"].astype(np.float64), starts.size)
    return n, sx / np.maximum(n, 1), sy / np.maximum(n, 1)


def deviations(aug: np.ndarray, fresh: np.ndarray, starts: np.ndarray, min_events: int = 100):
    """(centroid distances in px per readout with >= min_events in both, count ratio)."""
    na, xa, ya = window_stats(aug, starts)
    nb, xb, yb = window_stats(fresh, starts)
    ok = (na >= min_events) & (nb >= min_events)
    return np.hypot(xa - xb, ya - yb)[ok], na.sum() / max(nb.sum(), 1)


def matches(pairs) -> tuple[bool, dict]:
    """The physical-match test over several shots: pooled over their readouts, the object-event
    centroid is within 1 px in the median readout and within 2 px in 90 % of them (the same
    pixel-model seed still puts other thresholds under a moved outline: the exact rotation
    alone scatters by ~0.4 px), and every shot's event count over the flight is within 10 %."""
    d, ratios = [], []
    for aug, fresh, starts in pairs:
        di, ri = deviations(aug, fresh, starts)
        d.append(di)
        ratios.append(ri)
    d = np.concatenate(d)
    fig = {"readouts": int(d.size), "median_px": float(np.median(d)),
           "p90_px": float(np.percentile(d, 90)), "max_px": float(d.max()),
           "within_1px": float(np.mean(d <= 1.0)), "count_ratios": [round(r, 3) for r in ratios]}
    ok = (d.size >= 10 and fig["median_px"] <= 1.0 and fig["p90_px"] <= 2.0
          and all(abs(r - 1) <= 0.10 for r in ratios))
    print(json.dumps({"match": ok, **fig}))  # the figures: pytest -s shows them
    return ok, fig


def naive_shift(truth: GroundTruth, events: np.ndarray, shift) -> np.ndarray:
    """The depth-blind edit: one constant image shift for the whole flight (the parallax shift
    at the median depth of the object's events, the best single constant)."""
    mask = object_mask(truth, events)
    z = float(np.median(event_geometry(truth, events[mask])[1]))
    out = events.copy()
    cam = truth.camera
    u = np.rint(events["x"][mask] + cam.fx * shift[0] / z)
    v = np.rint(events["y"][mask] + cam.fy * shift[1] / z)
    ok = (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    idx = np.flatnonzero(mask)
    out["x"][idx[ok]], out["y"][idx[ok]] = u[ok], v[ok]
    keep = np.ones(events.size, bool)
    keep[idx[~ok]] = False
    return out[keep]


SHOTS = (0, 1, 2, 3)


def shift_pairs(edit, shots=SHOTS):
    pairs = []
    for i in shots:
        truth, ev, shift, shifted, _ = shot(i)
        fresh = GroundTruth.from_sim(shifted)
        pairs.append((edit(truth, ev, shift), shifted.events, full_view_readouts(truth, fresh)))
    return pairs


# -- the physics ---------------------------------------------------------------------------
def test_shift_matches_a_fresh_simulation_of_the_shifted_flight():
    ok, fig = matches(shift_pairs(lambda tr, ev, s: shift_impact(tr, ev, s, seed=1)[0]))
    assert ok, fig


def test_a_naive_constant_image_shift_fails_the_same_test():
    ok, fig = matches(shift_pairs(naive_shift))
    assert not ok, fig
    assert fig["median_px"] > 10, fig  # not a near miss: depth matters by tens of pixels


def test_without_the_density_correction_counts_are_off():
    """The paper's edit moves events but keeps the original's count; a flight aimed nearer the
    axis moves less in the image and makes fewer events, which the density correction follows."""
    ok, fig = matches(shift_pairs(
        lambda tr, ev, s: shift_impact(tr, ev, s, seed=1, density=False)[0]))
    assert not ok and min(fig["count_ratios"]) > 1.10, fig


def test_rotation_matches_a_fresh_simulation_of_the_rotated_flight():
    pairs = []
    for i in SHOTS:
        truth, ev, _, _, rotated = shot(i)
        fresh = GroundTruth.from_sim(rotated)
        pairs.append((rotate(truth, ev, ROTATION_DEG, seed=1)[0], rotated.events,
                      full_view_readouts(truth, fresh)))
    ok, fig = matches(pairs)
    assert ok, fig
    assert fig["max_px"] <= 2.0, fig  # a rotation is exact: only pixel scatter is left


def test_labels_of_augmented_recordings_are_those_of_the_transformed_flight():
    truth, ev, shift, shifted, rotated = shot(0)
    both = simulate(cfg(), SET_SEED, 0,
                    scene=transformed(original(0).scene, ROTATION_DEG, shift))
    times = readout_times(truth, PROFILE)
    for aug, fresh in ((Augmentation(shift_m=shift, seed=2), shifted),
                       (Augmentation(rotation_deg=ROTATION_DEG, seed=2), rotated),
                       (Augmentation(rotation_deg=ROTATION_DEG, shift_m=shift, seed=2), both)):
        _, moved = augment(truth, ev, aug)
        got = labels_at(moved, times, PROFILE)
        want = labels_at(GroundTruth.from_sim(fresh), times, PROFILE)
        for k in ("tau_s", "impact_x_m", "impact_y_m", "r_m", "theta_deg"):
            assert np.allclose(got[k], want[k], atol=1e-9), k
        for k in ("r_bin", "theta_bin", "t_us"):
            assert np.array_equal(got[k], want[k]), k
        # ... and the simulator's own exact impact of the fresh flight
        imp = fresh.meta["impact"]
        assert got["impact_x_m"][0] == pytest.approx(imp["x_m"], abs=1e-5)
        assert got["impact_y_m"][0] == pytest.approx(imp["y_m"], abs=1e-5)
    th = labels_at(augment(truth, ev, Augmentation(rotation_deg=ROTATION_DEG))[1], times,
                   PROFILE)["theta_deg"][0]
    assert th == pytest.approx((truth.impact.theta_deg + ROTATION_DEG) % 360, abs=1e-9)


@pytest.mark.slow
def test_physics_over_more_shots_and_larger_shifts():
    """More shots (EDGE_TTC_SLOW_SCALE) at 2 cm; and what a 4 cm move costs, for the record:
    the dart's outline changes with the viewing angle and an edit cannot follow that exactly,
    so the balancer keeps shifts small."""
    n = max(4, round(16 * slow_scale()))
    ok, fig = matches(shift_pairs(lambda tr, ev, s: shift_impact(tr, ev, s, seed=1)[0],
                                  shots=range(n)))
    assert ok, fig
    pairs = []
    for i in range(4):
        truth, ev, shift, fresh, _ = shot(i, 0.04)
        pairs.append((shift_impact(truth, ev, shift, seed=1)[0], fresh.events,
                      full_view_readouts(truth, GroundTruth.from_sim(fresh))))
    _, fig4 = matches(pairs)
    assert fig4["median_px"] <= 2.0 and all(abs(r - 1) <= 0.15 for r in fig4["count_ratios"])


# -- the object / background split -----------------------------------------------------------
def test_object_mask_finds_the_object_and_leaves_the_noise():
    clean = original(1).events  # noise off: every event is the object's
    noisy = simulate(cfg("high"), SET_SEED, 1)  # same flight and pixels, plus noise
    truth = GroundTruth.from_sim(noisy)
    mask = object_mask(truth, noisy.events)
    key = lambda e: set(zip(e["t"].tolist(), e["x"].tolist(), e["y"].tolist(),  # noqa: E731
                            e["p"].tolist(), strict=True))
    obj, flagged = key(clean), key(noisy.events[mask])
    assert len(obj & flagged) >= 0.99 * len(obj)
    noise = noisy.events.size - clean.size
    assert len(flagged - obj) <= 0.01 * noise  # noise only where it falls on the object


# -- purity, determinism, rounding, the sensor edge ------------------------------------------
def test_augmentations_are_pure_and_seeded():
    truth, ev, shift, _, _ = shot(0)
    before = ev.copy()
    a = Augmentation(rotation_deg=20.0, shift_m=shift, jitter_us=5.0, drop=0.1, noise_hz=2.0,
                     seed=7)
    e1, t1 = augment(truth, ev, a)
    e2, _ = augment(truth, ev, a)
    e3, _ = augment(truth, ev, Augmentation(rotation_deg=20.0, shift_m=shift, jitter_us=5.0,
                                            drop=0.1, noise_hz=2.0, seed=8))
    assert np.array_equal(ev, before)  # input untouched
    assert np.array_equal(e1, e2) and not np.array_equal(e1, e3)
    assert np.all(np.diff(e1["t"]) >= 0) and e1.dtype == ev.dtype
    assert truth.impact.x_m != t1.impact.x_m  # a new truth, the old one unchanged
    same, _ = augment(truth, ev, Augmentation())
    assert np.array_equal(same, ev) and same is not ev


def test_subpixel_shifts_are_unbiased():
    """A shift of 0.3 px on average moves events by 0.3 px; rounding to the nearest pixel
    would not move them at all (and 0.7 px would be 1 px: biased both ways)."""
    z, n = 0.5, 20000
    truth = _static_ball(z)
    ev = make_events(np.full(n, 30_000), np.full(n, 320), np.full(n, 240), np.ones(n))
    for frac in (0.3, 0.7):
        dx = frac * z / truth.camera.fx  # metres that move a point at depth z by frac px
        out, _ = shift_impact(truth, ev, (dx, 0.0), seed=3, density=False)
        assert out.size == n
        assert np.mean(out["x"].astype(float) - 320) == pytest.approx(frac, abs=0.02)
        assert np.all(out["y"] == 240)


def test_events_leaving_the_sensor_are_dropped_and_the_background_stays():
    truth = _static_ball(0.5, x=(630 - 319.5) / 533 * 0.5)  # seen at pixel (630, 239.5)
    obj = make_events(np.full(50, 30_000), np.full(50, 630), np.full(50, 240), np.zeros(50))
    bg = make_events(np.full(5, 30_000), np.full(5, 20), np.full(5, 20), np.ones(5))
    ev = np.sort(np.concatenate([obj, bg]), order="t", kind="stable")
    out, _ = shift_impact(truth, ev, (0.02, 0.0), seed=1, density=False)  # +21 px: off the edge
    assert out.size == 5 and np.all(out["x"] == 20) and np.all(out["y"] == 20)
    rolled, _ = rotate(truth, ev, 90.0, seed=1, move_background=True)
    assert not np.any((rolled["x"] == 20) & (rolled["y"] == 20))  # the whole camera rolled


def _static_ball(z: float, x: float = 0.0, diameter: float = 0.004) -> GroundTruth:
    """A ball that hangs at (x, 0, z), then falls into the camera between 35 and 40 ms."""
    t = np.arange(0, 45_001, 100.0)
    zz = np.where(t < 35_000, z, z * (40_000 - t) / 5_000)
    pos = np.column_stack([np.full_like(t, x), np.zeros_like(t), zz])
    from test_labels import BALL, CAMERA

    meta = {"camera": CAMERA, "object": {**BALL, "diameter_m": diameter},
            "t_first_event_us": 0, "t_appear_us": 0.0}
    return GroundTruth("static", meta, t, pos)


def test_rotation_about_the_optical_axis_is_a_homography():
    truth, ev, _, _, _ = shot(2)
    assert np.array_equal(rotate(truth, ev, 360.0, seed=4)[0], ev)  # pixel centres map home
    # With fx = fy, no distortion and the centre at (319.5, 239.5), K·R_z(90°)·K⁻¹ takes pixel
    # centres to pixel centres: x' = 559 - y, y' = x - 80. No rounding is left to chance.
    mask = object_mask(truth, ev)
    want = ev.copy()
    x, y = ev["x"][mask].astype(np.int64), ev["y"][mask].astype(np.int64)
    want["x"][mask], want["y"][mask] = np.clip(559 - y, 0, 639), np.clip(x - 80, 0, 479)
    keep = np.ones(ev.size, bool)
    keep[np.flatnonzero(mask)[(559 - y > 639) | (x - 80 < 0) | (x - 80 > 479)]] = False
    got, moved = rotate(truth, ev, 90.0, seed=4, mask=mask)
    assert np.array_equal(got, want[keep])
    assert moved.impact.x_m == pytest.approx(-truth.impact.y_m)


def test_time_jitter_noise_and_dropout_keep_polarity_and_order():
    truth, ev, _, _, _ = shot(1)
    mask = object_mask(truth, ev)
    jit, _ = augment(truth, ev, Augmentation(jitter_us=20.0, seed=1))
    assert jit.size == ev.size and np.all(np.diff(jit["t"]) >= 0)
    assert np.bincount(jit["p"]).tolist() == np.bincount(ev["p"]).tolist()
    assert not np.array_equal(jit["t"], ev["t"])
    drop, _ = augment(truth, ev, Augmentation(drop=0.25, seed=1))
    assert drop.size == pytest.approx(ev.size - 0.25 * mask.sum(), rel=0.05)
    noise, _ = augment(truth, ev, Augmentation(noise_hz=5.0, seed=1))
    span = (int(ev["t"][-1]) + 1 - int(ev["t"][0])) * 1e-6
    expect = 5.0 * 640 * 480 * span
    assert noise.size - ev.size == pytest.approx(expect, rel=0.05)
    assert np.all(np.diff(noise["t"]) >= 0)


# -- the density model -------------------------------------------------------------------------
def test_swept_area_is_zero_for_a_still_object_and_grows_with_speed():
    still = _static_ball(0.5, diameter=0.05)
    edges = np.array([10_000, 11_000, 12_000], np.int64)
    assert np.allclose(swept_area(still, edges), 0.0)
    line = _static_ball(0.5, diameter=0.05)  # falls in between 35 and 40 ms: fast growth
    late = swept_area(line, np.array([35_000, 36_000, 37_000, 38_000], np.int64)).sum(1)
    assert np.all(late > 0) and np.all(np.diff(late) > 0)  # nearer, faster, more swept


def test_dart_events_are_told_apart_by_the_edge_that_made_them():
    truth, ev, _, _, _ = shot(0)
    kind = event_geometry(truth, ev[object_mask(truth, ev)])[2]
    assert set(np.unique(kind).tolist()) <= {0, 1, 2}
    assert (kind == TIP_BODY).mean() > 0.05  # this dart shows its tip's edge


# -- the balancer ------------------------------------------------------------------------------
def _bases(n: int, seed: int = 0) -> list[Base]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        r, th = rng.uniform(0, 0.2), rng.uniform(0, 2 * np.pi)
        out.append(Base(f"rec{i:03d}", r * np.cos(th), r * np.sin(th), int(rng.integers(26, 47))))
    return out


@pytest.mark.parametrize(("n_bases", "n_aug", "seed"), [
    (29, 5, 1), (29, 5, 2), (120, 2, 1), (36, 2, 3), (8, 11, 1), (7, 13, 4)])
def test_balanced_cells_hold_between_half_and_twice_their_fair_share(n_bases, n_aug, seed):
    """With at least two copies per cell on average (the dart reference: 29 training shots x 6,
    174 for 48 cells). Fewer cannot work: the originals are never dropped, and one cell can
    hold three of them."""
    bases = _bases(n_bases, seed)
    plan = plan_variants(bases, n_aug, seed=seed)
    assert len(plan) == n_bases * (1 + n_aug)
    before = cell_histogram([v for v in plan if v.variant == "orig"])
    after = cell_histogram(plan)
    fair = after.sum() / after.size
    assert after.min() >= 0.5 * fair and after.max() <= 2.0 * fair, (after / fair).round(2)
    assert before.min() == 0 or before.max() > 2 * before.mean()  # unbalanced to begin with
    for v in plan:  # every copy lands where it was aimed, by its own rotation and shift
        c, s = np.cos(np.radians(v.rotation_deg)), np.sin(np.radians(v.rotation_deg))
        b = next(x for x in bases if x.name == v.source)
        x = c * b.impact_x_m - s * b.impact_y_m + v.shift_m[0]
        y = s * b.impact_x_m + c * b.impact_y_m + v.shift_m[1]
        assert np.allclose((x, y), v.impact_m, atol=1e-12) and cell_of(x, y) == v.cell


def test_the_balancer_prefers_rotations_to_shifts():
    plan = plan_variants(_bases(29), 5, seed=1)
    shifts = np.array([np.hypot(*v.shift_m) for v in plan if v.variant != "orig"])
    assert np.median(shifts) <= 0.012  # the R jitter, no more: θ is reached by rotating
    assert np.percentile(shifts, 90) <= 0.08


def test_the_balancer_is_deterministic():
    assert plan_variants(_bases(12), 3, seed=5) == plan_variants(_bases(12), 3, seed=5)
    assert plan_variants(_bases(12), 3, seed=5) != plan_variants(_bases(12), 3, seed=6)


def test_a_lens_model_the_augmentation_does_not_have_is_refused():
    truth = _static_ball(0.5)
    cam = {**truth.meta["camera"], "distortion": {"model": "opencv", "k1": 0.01, "k2": 0.0,
                                                  "p1": 0.001, "p2": 0.0, "k3": 0.0}}
    odd = GroundTruth("odd", {**truth.meta, "camera": cam}, truth.t_us, truth.pos)
    ev = make_events([30_000], [320], [240], [1])
    assert not odd.camera_is_exact and truth.camera_is_exact
    with pytest.raises(ConfigError, match="lens model"):
        shift_impact(odd, ev, (0.01, 0.0))
    assert augment(odd, ev, Augmentation(noise_hz=1.0))[0].size >= 1  # not moving: fine
