"""The figure behind `edge-ttc show` (matplotlib is imported by the caller's process only)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from edge_ttc.errors import EdgeTTCError
from edge_ttc.sim import render
from edge_ttc.sim.camera import Camera, ray_maps
from edge_ttc.sim.recording import load_recording
from edge_ttc.sim.scene import ObjectShape


def camera_from_meta(meta: dict) -> Camera:
    c = meta["camera"]
    dist = c.get("distortion", {}) or {}
    return Camera(int(c["width"]), int(c["height"]), float(c["fx"]), float(c["fy"]),
                  float(c["cx"]), float(c["cy"]), float(dist.get("k1", 0.0)),
                  float(dist.get("k2", 0.0)))


def shape_from_meta(meta: dict) -> ObjectShape:
    o = meta["object"]
    return ObjectShape(o["kind"], float(o["diameter_m"]), float(o.get("length_m", 0.0)),
                       float(o.get("tip_length_m", 0.0)))


def frame_times(meta: dict, n: int) -> np.ndarray:
    """Times from the first object event to when the object leaves the view or rendering
    stops, denser near impact."""
    t0 = meta["t_first_event_us"]
    t1 = meta["t_near_us"]
    if meta.get("t_in_view_us"):
        t1 = min(t1, meta["t_in_view_us"][1])
    if t0 is None or t1 <= t0:
        t0 = meta["flight"]["t_start_us"]
        t1 = meta["impact"]["t_us"]
    t_imp = meta["impact"]["t_us"]
    # equal steps in log(time to collision): the approach speeds up in the image
    tau = np.geomspace(max(t_imp - t0, 1.0), max(t_imp - t1, 1.0), n + 1)[1:]
    return t_imp - tau


def draw_recording(folder: Path, out: Path, n_frames: int = 6,
                   window_us: float | None = None) -> Path:
    import matplotlib.pyplot as plt

    from edge_ttc.events import read_events

    meta, t_traj, p_traj = load_recording(folder)
    try:
        events = read_events(folder / "events.raw")
    except (OSError, ValueError) as exc:
        raise EdgeTTCError(f"{folder / 'events.raw'}: {exc}") from None
    cam = camera_from_meta(meta)
    shape = shape_from_meta(meta)
    maps = ray_maps(cam)
    kind = shape.kind
    if window_us is None:
        window_us = 1000.0 if kind == "dart" else 3000.0
    vel = np.gradient(p_traj, t_traj * 1e-6, axis=0)
    imp = meta["impact"]
    times = frame_times(meta, n_frames)

    cols = max(min(n_frames, 4), 2)  # the bottom row holds the polar panel and the timeline
    rows = math.ceil(n_frames / cols) + 1
    fig = plt.figure(figsize=(4.2 * cols, 3.4 * rows), constrained_layout=True)
    grid = fig.add_gridspec(rows, cols)
    for i, t in enumerate(times):
        ax = fig.add_subplot(grid[i // cols, i % cols])
        _event_frame(ax, events, cam, t, window_us)
        pos = np.array([np.interp(t, t_traj, p_traj[:, j]) for j in range(3)])
        v = np.array([np.interp(t, t_traj, vel[:, j]) for j in range(3)])
        if t >= meta["t_appear_us"]:
            geom = render.geometry_rows(shape, pos[None], v[None])[0]
            sd = render.distance_frame(geom, maps.dx, maps.dy, maps.dz, maps.px_per_rad)
            if sd.min() < 0 < sd.max():
                ax.contour(sd, levels=[0.0], colors="lime", linewidths=0.9)
                _zoom(ax, sd, events, cam, t, window_us)
        _impact_arrow(ax, cam, imp)
        tau_ms = (imp["t_us"] - t) / 1000.0
        ax.set_title(f"t = {t / 1000:.1f} ms  τ = {tau_ms:.1f} ms  Z = {pos[2] * 100:.1f} cm",
                     fontsize=9)
    ax = fig.add_subplot(grid[rows - 1, 0], projection="polar")
    _polar_panel(ax, imp, meta)
    ax = fig.add_subplot(grid[rows - 1, 1:])
    _timeline(ax, events, t_traj, p_traj, meta, times, window_us)
    fig.suptitle(
        f"{folder.name}: {kind}, {meta['events']['count']} events "
        f"({meta['events']['object_events']} object), impact R = {imp['r_m'] * 1000:.0f} mm, "
        f"θ = {imp['theta_deg']:.0f}°, speed {imp['speed_mps']:.1f} m/s, "
        f"{meta['lighting']['lux']:.0f} lux.  Green: true silhouette; yellow arrow: impact "
        "direction (length ∝ R)", fontsize=10)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def _event_frame(ax, events, cam: Camera, t: float, window_us: float, label=True) -> None:
    sel = events[(events["t"] >= t - window_us) & (events["t"] < t)]
    img = np.zeros((cam.height, cam.width))
    np.add.at(img, (sel["y"], sel["x"]), np.where(sel["p"] > 0, 1.0, -1.0))
    lim = max(np.percentile(np.abs(img[img != 0]), 99) if np.any(img) else 1.0, 1.0)
    ax.imshow(img, cmap="bwr", vmin=-lim, vmax=lim, interpolation="nearest")
    ax.set_xlim(-0.5, cam.width - 0.5)
    ax.set_ylim(cam.height - 0.5, -0.5)
    ax.set_xticks([0, cam.width // 2, cam.width - 1])
    ax.set_yticks([0, cam.height // 2, cam.height - 1])
    ax.tick_params(labelsize=7)
    if label:
        ax.text(4, 14, f"{sel.size} ev in {window_us / 1000:g} ms (ON red, OFF blue)",
                fontsize=7, color="k", va="top",
                bbox={"facecolor": "white", "alpha": 0.7, "pad": 1, "lw": 0})


def _zoom(ax, sd, events, cam: Camera, t: float, window_us: float) -> None:
    """An enlarged inset around a small object, so its events and outline can be read."""
    ys, xs = np.nonzero(sd < 0)
    size = max(xs.max() - xs.min(), ys.max() - ys.min()) + 1
    if size > 60:
        return
    half = max(12, int(size * 0.9))
    cx, cy = int(np.median(xs)), int(np.median(ys))
    x0, x1 = max(cx - half, 0), min(cx + half, cam.width)
    y0, y1 = max(cy - half, 0), min(cy + half, cam.height)
    inset = ax.inset_axes([0.62, 0.52, 0.37, 0.46])
    _event_frame(inset, events, cam, t, window_us, label=False)
    inset.contour(sd, levels=[0.0], colors="lime", linewidths=0.9)
    inset.set_xlim(x0 - 0.5, x1 - 0.5)
    inset.set_ylim(y1 - 0.5, y0 - 0.5)
    inset.set_xticks([])
    inset.set_yticks([])
    inset.set_title(f"zoom ×{min(cam.width, cam.height) / (2 * half):.0f}", fontsize=7, pad=1)
    ax.indicate_inset_zoom(inset, edgecolor="0.3")


def _impact_arrow(ax, cam: Camera, imp: dict) -> None:
    # The impact point lies on Z = 0, which projects to infinity along (X, Y) from the centre.
    th = math.radians(imp["theta_deg"])
    length = min(cam.width, cam.height) * 0.45 * min(imp["r_m"] / 0.2, 1.0)
    ax.annotate("", xy=(cam.cx + length * math.cos(th), cam.cy + length * math.sin(th)),
                xytext=(cam.cx, cam.cy),
                arrowprops={"arrowstyle": "->", "color": "gold", "lw": 1.5})
    ax.plot([cam.cx], [cam.cy], "+", color="k", ms=8)


def _polar_panel(ax, imp: dict, meta: dict) -> None:
    edges = [e for e in meta["bins"]["r_edges_m"] if e is not None]
    r_top = max(0.2, imp["r_m"] * 1.1) * 1000
    for e in edges[1:]:
        ax.plot(np.linspace(0, 2 * np.pi, 200), np.full(200, e * 1000), color="0.6", lw=0.8)
    for th in meta["bins"]["theta_edges_deg"][:-1]:
        ax.plot([math.radians(th)] * 2, [0, r_top], color="0.8", lw=0.6)
    ax.plot([math.radians(imp["theta_deg"])], [imp["r_m"] * 1000], "o", color="crimson")
    ax.set_ylim(0, r_top)
    ax.set_theta_direction(-1)  # +Y is down in the image, so θ turns clockwise there too
    ax.set_title(f"impact: R bin {imp['r_bin']}, θ bin {imp['theta_bin']}\n"
                 f"({imp['x_m'] * 1000:.0f}, {imp['y_m'] * 1000:.0f}) mm", fontsize=9)
    ax.tick_params(labelsize=7)


def _timeline(ax, events, t_traj, p_traj, meta, times, window_us) -> None:
    t_ms = t_traj / 1000.0
    ax.plot(t_ms, p_traj[:, 2] * 100, color="k", label="Z (cm)")
    ax.set_xlabel("sensor time (ms)")
    ax.set_ylabel("Z of object centre (cm)")
    for t in times:
        ax.axvline(t / 1000, color="0.7", lw=0.7)
    ax.axvline(meta["impact"]["t_us"] / 1000, color="crimson", lw=1.2, label="impact")
    ax.axvline(meta["t_near_us"] / 1000, color="orange", lw=1, ls="--", label="render stops")
    ax2 = ax.twinx()
    if events.size:
        bins = np.arange(0, events["t"].max() + window_us, window_us)
        counts, _ = np.histogram(events["t"], bins)
        ax2.step(bins[:-1] / 1000, counts / (window_us * 1e-6) / 1e6, where="post",
                 color="tab:blue", lw=0.8)
    ax2.set_ylabel("events (Mev/s)", color="tab:blue")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title("depth and event rate; grey lines: frame times", fontsize=9)
