"""The sensor-side augmentations (thinning, hot pixels, polarity swap): their label rule (none
moves the object, so every label is the original's) and their physics, against fresh
simulations of what each stands for."""

from __future__ import annotations

import numpy as np
import pytest

from edge_ttc.augment import Augmentation, augment, sensor_edits
from edge_ttc.dataset import DatasetConfig
from edge_ttc.labels import GroundTruth, labels_at, readout_times
from edge_ttc.sim import SimConfig, apply_overrides, simulate, with_noise

# The full sensor, so the dart profile's crop and readouts apply; no noise: the comparisons are
# of the object's events.
FLAT = ["scene.texture_contrast=0", "scene.tile_px=0", "scene.vignetting=0",
        "dvs.threshold_sigma=0", "dvs.random_initial_ref=false", "dvs.dark_level=0",
        "scene.tip_contrast_min=0"]


def _sim(*extra: str, index: int = 2):
    cfg = apply_overrides(with_noise(SimConfig(object="dart"), "none"), [*FLAT, *extra])
    res = simulate(cfg, 21, index)
    return res, GroundTruth.from_sim(res, f"dart_{index}")


def test_sensor_edits_keep_every_label_and_do_what_they_say():
    res, truth = _sim()
    ev = res.events
    aug = Augmentation(thin=0.4, hot_pixels=5, hot_rate_hz=500.0, swap_polarity=True, seed=3)
    out, moved = augment(truth, ev, aug)
    times = readout_times(truth, "dart")
    a, b = labels_at(truth, times, "dart"), labels_at(moved, times, "dart")
    assert all(np.array_equal(a[k], b[k]) for k in a)
    plain = sensor_edits(ev, Augmentation(thin=0.4, seed=3), 640, 480)
    assert plain.size == pytest.approx(0.6 * ev.size, rel=0.03)
    hot = np.setdiff1d(out[["x", "y"]], ev[["x", "y"]])
    assert 0 < np.unique(hot).size <= 5
    swapped = sensor_edits(ev, Augmentation(swap_polarity=True), 640, 480)
    assert np.array_equal(swapped["p"], 1 - ev["p"]) and np.array_equal(swapped["t"], ev["t"])


def test_copies_draw_their_edits_and_originals_never_do():
    cfg = DatasetConfig(thin_max=0.5, noise_hz_max=2.0, hot_pixels_max=10, swap_polarity=0.5)
    assert cfg.sensor_edits(123, original=True) == {}
    draws = [cfg.sensor_edits(s, original=False) for s in range(200)]
    assert all(0 <= d["thin"] <= 0.5 and 0 <= d["noise_hz"] <= 2.0 for d in draws)
    assert 0.35 < np.mean([d["swap_polarity"] for d in draws]) < 0.65
    assert draws[7] == cfg.sensor_edits(7, original=False)  # from the copy's own seed
    with pytest.raises(Exception, match="thin_max"):
        DatasetConfig(thin_max=1.0)


def _cell_counts(events: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Events per (polarity, 8x8-pixel cell) in [t0, t1)."""
    sel = events[(events["t"] >= t0) & (events["t"] < t1)]
    out = np.zeros((2, 60, 80))
    np.add.at(out, (sel["p"].astype(int), sel["y"] // 8, sel["x"] // 8), 1)
    return out


def test_polarity_swap_is_the_flight_with_the_contrast_reversed():
    """A dark dart on a bright wall, polarity-swapped, against a fresh simulation of the same
    flight as a bright dart on a dark wall (reflectances exchanged: every log step changes sign
    and keeps its size)."""
    dark, truth = _sim("scene.object_reflectance_min=0.1", "scene.object_reflectance_max=0.1",
                       "scene.tip_reflectance_min=0.1", "scene.tip_reflectance_max=0.1",
                       "scene.background_min=0.6", "scene.background_max=0.6")
    bright, _ = _sim("scene.object_reflectance_min=0.6", "scene.object_reflectance_max=0.6",
                     "scene.tip_reflectance_min=0.6", "scene.tip_reflectance_max=0.6",
                     "scene.background_min=0.1", "scene.background_max=0.1")
    swapped = sensor_edits(dark.events, Augmentation(swap_polarity=True), 640, 480)
    t0, t1 = truth.t_first_event_us, truth.impact.t_us
    a, b = _cell_counts(swapped, t0, t1), _cell_counts(bright.events, t0, t1)
    assert a.sum() == pytest.approx(b.sum(), rel=0.05)
    assert np.corrcoef(a.ravel(), b.ravel())[0, 1] > 0.97
    # where ON outweighs OFF: the same with the swap, the opposite without it
    c = _cell_counts(dark.events, t0, t1)
    balance = [(m[1] - m[0]).ravel() for m in (a, b, c)]
    assert np.corrcoef(balance[0], balance[1])[0, 1] > 0.9
    assert np.corrcoef(balance[2], balance[1])[0, 1] < -0.5


def test_thinning_stands_for_a_less_sensitive_sensor():
    """Halving the events against a fresh simulation with thresholds twice as high: the same
    counts per cell, within the discreteness of a threshold crossing."""
    sens, truth = _sim("dvs.threshold_on=0.15", "dvs.threshold_off=0.15")
    dull, _ = _sim("dvs.threshold_on=0.3", "dvs.threshold_off=0.3")
    thinned = sensor_edits(sens.events, Augmentation(thin=0.5, seed=1), 640, 480)
    t0, t1 = truth.t_first_event_us, truth.impact.t_us
    a, b = _cell_counts(thinned, t0, t1), _cell_counts(dull.events, t0, t1)
    assert a.sum() == pytest.approx(b.sum(), rel=0.15)
    assert np.corrcoef(a.ravel(), b.ravel())[0, 1] > 0.9
