"""The DVS pixel model: events on the outline, polarity, threshold scaling, noise rates, and the
kernel's behaviour on hand-made inputs (interpolated timestamps, multiple events, refractory,
low-pass)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from sim_util import run, silhouette_at, small_cfg

from edge_ttc.sim import pixel, render, simulate
from edge_ttc.sim.camera import Camera, ray_maps
from edge_ttc.sim.recording import _step_geometry, image_motion, substep_times
from edge_ttc.sim.scene import recording_seed, sample_scene, streams


def sphere_outline_distance(cam: Camera, centres: np.ndarray, radius: float, x, y) -> np.ndarray:
    """Pixel distance to the exact perspective outline of a sphere, independently of the
    renderer: the outline is traced as the tangent cone's rays, projected, and searched."""
    phi = np.linspace(0, 2 * np.pi, 1441)[:-1]
    out = np.empty(len(x))
    for i in range(len(x)):
        c = centres[i]
        dist = np.linalg.norm(c)
        ch = c / dist
        e1 = np.cross(ch, [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(ch, e1)
        beta = math.asin(radius / dist)
        d = (math.cos(beta) * ch[None] + math.sin(beta) * (np.cos(phi)[:, None] * e1
                                                          + np.sin(phi)[:, None] * e2))
        u = cam.fx * d[:, 0] / d[:, 2] + cam.cx
        v = cam.fy * d[:, 1] / d[:, 2] + cam.cy
        out[i] = np.min(np.hypot(u - x[i], v - y[i]))
    return out


@pytest.mark.parametrize("index", [0, 1, 2])
def test_ball_events_lie_on_the_projected_outline(index):
    res = run("ball", index=index)
    ev = res.events
    assert ev.size > 1000
    cam = Camera.from_config(small_cfg("ball").camera)
    pick = np.random.default_rng(0).choice(ev.size, size=min(ev.size, 4000), replace=False)
    e = ev[pick]
    pos, _ = res.scene.trajectory.state(e["t"] + 0.5)
    d = sphere_outline_distance(cam, pos, res.scene.shape.radius_m, e["x"].astype(float),
                                e["y"].astype(float))
    assert np.mean(d <= 2.0) >= 0.95


@pytest.mark.parametrize("index", [0, 1, 2])
def test_dart_events_lie_on_the_projected_outline(index):
    """The dart's outline is its silhouette and the edge of its differently coloured tip."""
    res = run("dart", index=index)
    ev = res.events
    assert ev.size > 1000
    cam = Camera.from_config(small_cfg("dart").camera)
    m = ray_maps(cam)
    pos, vel = res.scene.trajectory.state(ev["t"] + 0.5)
    geom = render.geometry_rows(res.scene.shape, pos, vel)
    d = render.outline_distance_px(ev["x"].astype(np.int64), ev["y"].astype(np.int64), geom,
                                   m.dx, m.dy, m.dz, m.px_per_rad)
    assert np.mean(d <= 2.0) >= 0.95
    # and with a one-colour dart the silhouette alone explains them
    same = ("scene.tip_contrast_min=0", "scene.tip_reflectance_min=0.6",
            "scene.tip_reflectance_max=0.6", "scene.object_reflectance_min=0.6",
            "scene.object_reflectance_max=0.6")
    res = run("dart", same, index=index)
    sd = silhouette_at(res, cam, res.events["t"] + 0.5, res.events["x"], res.events["y"])
    assert np.mean(np.abs(sd) <= 2.0) >= 0.95


def _polarity_at_edges(obj, obj_refl, bg_refl, index):
    extra = (f"scene.object_reflectance_min={obj_refl}", f"scene.object_reflectance_max={obj_refl}",
             f"scene.tip_reflectance_min={obj_refl}", f"scene.tip_reflectance_max={obj_refl}",
             "scene.tip_contrast_min=0", f"scene.background_min={bg_refl}",
             f"scene.background_max={bg_refl}")
    res = run(obj, extra, index=index)
    ev = res.events
    cam = Camera.from_config(small_cfg(obj).camera)
    t = ev["t"] + 0.5
    before = silhouette_at(res, cam, t - 50.0, ev["x"], ev["y"])
    after = silhouette_at(res, cam, t + 50.0, ev["x"], ev["y"])
    leading = after - before < -0.01  # the object is coming over this pixel
    trailing = after - before > 0.01  # the object is leaving it
    assert leading.sum() > 200 and trailing.sum() > 200
    return ev["p"][leading].mean(), ev["p"][trailing].mean()


@pytest.mark.parametrize("obj", ["ball", "dart"])
def test_bright_object_gives_on_at_leading_and_off_at_trailing_edge(obj):
    on_lead, on_trail = _polarity_at_edges(obj, 0.9, 0.12, 1)
    assert on_lead >= 0.97
    assert on_trail <= 0.03


def test_dark_object_gives_the_opposite_polarities():
    on_lead, on_trail = _polarity_at_edges("ball", 0.08, 0.6, 1)
    assert on_lead <= 0.03
    assert on_trail >= 0.97


def test_event_counts_scale_with_threshold():
    """Each pixel's change Δ gives about Δ/C events per direction, less one threshold of
    hysteresis per up-and-down cycle: halving C doubles the count at least, and the ratio
    approaches 2 from above as C shrinks."""
    counts = []
    for c in (0.1, 0.2, 0.4):
        extra = (f"dvs.threshold_on={c}", f"dvs.threshold_off={c}", "dvs.threshold_sigma=0",
                 "dvs.refractory_us=0")
        counts.append(sum(run("ball", extra, index=i).events.size for i in range(3)))
    r_small, r_large = counts[0] / counts[1], counts[1] / counts[2]
    assert 1.9 <= r_small <= r_large <= 3.2, counts


def test_refractory_period_holds_in_a_scene():
    res = run("dart", index=1)
    ev = res.events
    refr = small_cfg("dart").dvs.refractory_us
    key = ev["y"].astype(np.int64) * 1000 + ev["x"]
    order = np.lexsort((ev["t"], key))
    k, t = key[order], ev["t"][order]
    same = k[1:] == k[:-1]
    gaps = np.diff(t)[same]
    assert gaps.size > 100
    assert gaps.min() >= refr - 1  # timestamps are floored to whole µs


def test_events_are_sorted_inside_the_image_and_in_time():
    for obj in ("ball", "dart"):
        res = run(obj, noise="default", index=2)
        ev = res.events
        cfg = small_cfg(obj)
        assert np.all(np.diff(ev["t"]) >= 0)
        assert ev["x"].max() < cfg.camera.width and ev["y"].max() < cfg.camera.height
        assert ev["t"].min() >= 0 and ev["t"].max() < res.meta["duration_us"]
        obj_only = run(obj, index=2)
        step = cfg.dvs.min_substep_us  # the appearance gets a sub-step of its own
        assert obj_only.events["t"].min() >= obj_only.scene.trajectory.t_appear_us - step - 1
        assert obj_only.events["t"].max() <= obj_only.meta["t_near_us"] + 1


@pytest.mark.parametrize("obj", ["ball", "dart"])
def test_substeps_move_the_image_at_most_half_a_pixel(obj):
    cfg = small_cfg(obj)
    cam = Camera.from_config(cfg.camera)
    for i in range(3):
        scene = sample_scene(cfg, streams(recording_seed(11, i))["scene"])
        t_near = scene.t_near_us(cfg.scene.z_near_m)
        t = substep_times(scene, cam, cfg, t_near)
        geom, boxes, _, _ = _step_geometry(scene, cam, t, t_near)
        motion = image_motion(cam, scene.shape, geom)
        # in view at both ends (entering or leaving, the part outside makes no events)
        seen = (boxes[:-1, 2] > boxes[:-1, 0]) & (boxes[1:, 2] > boxes[1:, 0])
        dt = np.diff(t)
        # where the minimum sub-step bounds the step, motion may exceed the target
        free = seen & (dt > cfg.dvs.min_substep_us + 1e-9)
        assert free.sum() > 100
        assert motion[free].max() <= cfg.dvs.max_px_per_step * 1.1
        assert dt.max() <= cfg.dvs.max_substep_us + 1e-6


def test_skipping_far_pixels_changes_nothing():
    for obj in ("ball", "dart"):
        cfg = small_cfg(obj)
        a = simulate(cfg, 11, 0)
        b = simulate(cfg, 11, 0, skip=False)
        assert np.array_equal(a.events, b.events)


def _noise_only(preset: str, index: int):
    """A dart set with a long pre-roll: the first 0.5 s hold noise only."""
    res = run("dart", ("scene.preroll_us=500000",), noise=preset, index=index)
    cfg = small_cfg("dart", noise=preset)
    w, h = cfg.camera.width, cfg.camera.height
    t1 = res.meta["t_first_event_us"]
    pre = res.events[res.events["t"] < t1]
    _, _, hot = pixel.sensor_maps(res.meta["dvs"]["sensor_seed_used"], w, h, cfg.dvs)
    is_hot = np.isin(pre["y"].astype(np.int64) * w + pre["x"], hot)
    return res, pre, is_hot, hot, w, h, t1 * 1e-6


@pytest.mark.parametrize("preset", ["default", "high"])
def test_background_rate_matches_the_setting(preset):
    res, pre, is_hot, hot, w, h, span = _noise_only(preset, 0)
    expected = res.meta["dvs"]["ba_rate_hz_effective"]
    assert expected > 0
    rate = (~is_hot).sum() / ((w * h - hot.size) * span)
    assert rate == pytest.approx(expected, rel=0.10)
    ba = pre[~is_hot]
    assert ba["p"].mean() == pytest.approx(res.meta["dvs"]["ba_on_fraction"], abs=0.05)
    quadrant = (ba["x"] >= w // 2).astype(int) + 2 * (ba["y"] >= h // 2)
    per_q = np.bincount(quadrant, minlength=4)
    assert per_q.min() > 0.85 * per_q.mean()  # spread over the whole sensor
    if hot.size:
        hot_rate = is_hot.sum() / (hot.size * span)
        assert hot_rate == pytest.approx(res.meta["dvs"]["hot_pixel_rate_hz"], rel=0.2)


def test_no_noise_means_no_events_before_the_object():
    res = run("dart", ("scene.preroll_us=100000",), noise="none", index=0)
    assert res.events["t"].min() >= res.scene.trajectory.t_appear_us - 2


def test_dim_light_lowers_contrast_and_raises_noise():
    bright = run("ball", ("scene.lux_min=2000", "scene.lux_max=2000"), noise="default", index=0)
    dim = run("ball", ("scene.lux_min=20", "scene.lux_max=20"), noise="default", index=0)
    assert dim.meta["dvs"]["ba_rate_hz_effective"] > 5 * bright.meta["dvs"]["ba_rate_hz_effective"]
    assert dim.meta["events"]["object_events"] < 0.9 * bright.meta["events"]["object_events"]


# --- the kernel on hand-made inputs -------------------------------------------------------

def _kernel(levels_refl, t_steps, *, c_on=0.25, c_off=0.25, refractory=0.0, cutoff=0.0,
            illum=1.0, ref_offset=0.0):
    """A 4x4 sensor whose every pixel sees reflectance levels_refl[k] at step k (an object
    that fills the view or is absent). Returns the events of pixel (0, 0)."""
    cam = Camera(4, 4, 533.0, 533.0, 1.5, 1.5)
    m = ray_maps(cam)
    k = len(t_steps)
    bg = np.full((4, 4), levels_refl[0])
    geom = np.zeros((k, render.GEOM_WIDTH))
    geom[:, 2] = geom[:, 5] = 1.0
    geom[:, render.G_RHO] = 0.9  # a sphere filling the view
    geom[:, render.G_TIP] = -1.0
    boxes = np.zeros((k, 4), np.int64)
    present = np.zeros(k, bool)
    body = np.zeros(k)
    for i, lv in enumerate(levels_refl):
        if lv != levels_refl[0]:
            present[i] = True
            body[i] = lv
    events = []
    lf = np.log(bg * illum)
    lref = lf + ref_offset
    tblock = np.full((4, 4), -np.inf)
    dnext = np.full((4, 4), -np.inf)
    con, coff = np.full((4, 4), c_on), np.full((4, 4), c_off)
    illum_map = np.full((4, 4), illum)
    extras = pixel.no_extras(2, *bg.shape)  # holds pixel state too: one for every call
    # one kernel call per step, as the object's reflectance changes step to step
    for i in range(1, k):
        g = geom[i - 1:i + 1].copy()
        b = boxes[i - 1:i + 1].copy()
        g[:, render.G_PRESENT] = [present[i - 1], present[i]]
        b[1] = (0, 0, 4, 4) if present[i] else 0
        b[0] = (0, 0, 4, 4) if present[i - 1] else 0
        refl = body[i] if present[i] else levels_refl[0]
        et, ex, ey, ep, n = pixel.run_pixels(
            np.array(t_steps[i - 1:i + 1], float), g, b, np.array([False, True]),
            np.array([0.0, 1e9]), m.dx, m.dy, m.dz, m.px_per_rad, bg, illum_map,
            refl, refl, 0.0, lf, lref, tblock, dnext, con, coff, cutoff, 0.02, refractory,
            1e-6, 64, True, extras)
        sel = (ex[:n] == 0) & (ey[:n] == 0)
        events += list(zip(et[:n][sel].tolist(), ep[:n][sel].tolist(), strict=True))
    return events


def test_large_change_gives_several_events_with_interpolated_times():
    delta = math.log(0.9 / 0.1)  # 2.197: eight thresholds of 0.25
    ev = _kernel([0.1, 0.9], [0.0, 1000.0])
    assert [p for _, p in ev] == [1] * 8
    expected = [math.floor(1000.0 * 0.25 * j / delta) for j in range(1, 9)]
    assert [t for t, _ in ev] == expected


def test_on_and_off_thresholds_are_separate():
    up = _kernel([0.1, 0.9], [0.0, 100.0], c_on=0.5, c_off=0.2)
    down = _kernel([0.9, 0.1], [0.0, 100.0], c_on=0.5, c_off=0.2)
    assert len(up) == math.floor(math.log(9) / 0.5) and {p for _, p in up} == {1}
    assert len(down) == math.floor(math.log(9) / 0.2) and {p for _, p in down} == {0}


def test_refractory_period_blinds_the_pixel_and_loses_the_change():
    ev = _kernel([0.1, 0.9], [0.0, 1000.0], refractory=300.0)
    times = [t for t, _ in ev]
    # first crossing at 113.8 µs; blind until 413.8; the level reached then is the new reference
    assert times[0] == 113
    assert all(b - a >= 299 for a, b in itertools.pairwise(times))
    assert 2 <= len(ev) < 8


def test_low_pass_delays_events_and_more_so_in_dim_light():
    steps = [0.0, 10.0, *list(np.arange(20.0, 5000.0, 20.0))]
    levels = [0.1] + [0.9] * (len(steps) - 1)
    sharp = _kernel(levels, steps)
    fast = _kernel(levels, steps, cutoff=3000.0)
    slow = _kernel(levels, steps, cutoff=3000.0, illum=0.2)
    assert sharp[-1][0] < 10  # no low-pass: all within the first step
    assert len(fast) == len(sharp)  # the same change, only later
    assert fast[0][0] > sharp[0][0] and fast[-1][0] > 100
    assert slow[-1][0] > fast[-1][0]


def test_mismatch_and_hot_pixels_belong_to_the_sensor():
    cfg = small_cfg("ball", noise="default")
    a = pixel.sensor_maps(7, 320, 240, cfg.dvs)
    b = pixel.sensor_maps(7, 320, 240, cfg.dvs)
    c = pixel.sensor_maps(8, 320, 240, cfg.dvs)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0])
    assert a[0].std() == pytest.approx(cfg.dvs.threshold_sigma, rel=0.05)
    assert a[2].size == round(cfg.dvs.hot_pixel_fraction * 320 * 240)


@pytest.mark.parametrize("k1", [0.0, -0.12, 0.08])
def test_boxes_hold_the_whole_silhouette_with_and_without_distortion(k1):
    cam = Camera(320, 240, 266.5, 266.5, 159.5, 119.5, k1, 0.01 if k1 else 0.0)
    xn = np.linspace(-0.5, 0.5, 7)
    assert np.allclose(cam.undistort(*cam.distort(xn, xn[::-1])), (xn, xn[::-1]), atol=1e-9)
    m = ray_maps(cam)
    res = run("dart", index=0)
    tr = res.scene.trajectory
    t = np.linspace(tr.t_start_us, res.meta["t_near_us"], 25)
    pos, vel = tr.state(t)
    geom = render.geometry_rows(res.scene.shape, pos, vel)
    boxes = render.pixel_boxes(cam, geom)
    for g, b in zip(geom, boxes, strict=True):
        inside = render.distance_frame(g, m.dx, m.dy, m.dz, m.px_per_rad) < 0.5
        ys, xs = np.nonzero(inside)
        if xs.size:
            assert b[0] <= xs.min() and xs.max() < b[2] and b[1] <= ys.min() and ys.max() < b[3]


def test_distorted_camera_still_puts_events_on_the_outline():
    extra = ("camera.k1=-0.1", "camera.k2=0.01")
    res = run("ball", extra, index=1)
    cam = Camera.from_config(small_cfg("ball", *extra).camera)
    sd = silhouette_at(res, cam, res.events["t"] + 0.5, res.events["x"], res.events["y"])
    assert res.events.size > 1000
    assert np.mean(np.abs(sd) <= 2.0) >= 0.95
