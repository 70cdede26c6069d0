"""Deployment profiles: the one place the pipeline's parameters come from.

A profile is a TOML file (``profiles/dart.toml``, ``profiles/ball.toml``) loaded into a frozen
``Profile`` dataclass with one frozen dataclass per ``[section]``. Every key is type-checked and an
unknown key is a ``ConfigError`` naming the key, the section and the file, so a typo never falls
back silently to a default.

Adding a section (a later stage's ``[smoother]``, say) is one dataclass and one field on
``Profile``: the loader walks the dataclass fields, so it needs no other change.

    load_profile("dart")                      # by name: <profiles dir>/dart.toml
    load_profile("path/to/my.toml")           # by path
    load_profile(profile_object)              # returned as is
    load_profile("dart", {"filterbank.representation": "bins477", "filterbank.scale": [16, 16]})
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import tomllib
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from edge_ttc import overrides
from edge_ttc.bins import DECISIONS
from edge_ttc.errors import ConfigError, EdgeTTCError
from edge_ttc.typed import build, plain

REPRESENTATIONS = ("exp", "bins477")
TAU_FILTERS = ("none", "kalman")
CHANNEL_ORDERS = ("polarity-major",)
MAX_TIMING_SLOTS = 1 << 22  # 4 M steps (70 min at 1 kHz): 0.5 GB of timing rows at most
MAX_TIME_JUMP_US = 3_600_000_000  # an hour
MAX_THREADS = 256  # onnxruntime intra-op threads
MAX_SENSOR = 1 << 14  # pixels a side: the widest address any supported format carries
MAX_LAZY_GROWTH = 60  # e^60 ≈ 1e26: event weights within one readout window stay in float32
BLOCK = 4  # the filter state groups 4 neighbouring pixels of a row (see filterbank.kernel)


@dataclass(frozen=True)
class SensorConfig:
    """The sensor geometry the profile's downscale and crop were chosen for."""

    width: int = 640
    height: int = 480

    def __post_init__(self) -> None:
        if not (0 < self.width <= MAX_SENSOR and 0 < self.height <= MAX_SENSOR):
            raise ConfigError(f"[sensor] width and height must be in 1..{MAX_SENSOR}, got "
                              f"{self.width}x{self.height}")


@dataclass(frozen=True)
class FilterbankConfig:
    """``[filterbank]``: the exponential filterbank and its readout (a contract other tools read).

    Channels are polarity-major: OFF τ_0…τ_{n-1}, then ON τ_0…τ_{n-1} (``representation="exp"``,
    2·len(taus_us) channels), or OFF, ON counts of the last 477 µs before each readout
    (``"bins477"``, the paper's ablation, 2 channels).
    """

    step_us: int
    taus_us: tuple[float, ...]
    readout_period_us: int
    downscale: int
    crop: tuple[int, int, int, int]
    scale: tuple[float, ...]
    channel_order: str = "polarity-major"
    representation: str = "exp"

    def __post_init__(self) -> None:
        if self.step_us <= 0:
            raise ConfigError(f"[filterbank] step_us must be positive, got {self.step_us}")
        if self.readout_period_us <= 0 or self.readout_period_us % self.step_us:
            raise ConfigError(
                f"[filterbank] readout_period_us ({self.readout_period_us}) must be a positive "
                f"multiple of step_us ({self.step_us})"
            )
        if not self.taus_us or not all(math.isfinite(t) and t > 0 for t in self.taus_us):
            raise ConfigError(f"[filterbank] taus_us must be positive, got {list(self.taus_us)}")
        if self.downscale <= 0:
            raise ConfigError(f"[filterbank] downscale must be positive, got {self.downscale}")
        x0, y0, w, h = self.crop
        if x0 < 0 or y0 < 0 or w <= 0 or h <= 0:
            raise ConfigError(f"[filterbank] crop must be [x0>=0, y0>=0, width>0, height>0], "
                              f"got {list(self.crop)}")
        if w % BLOCK:
            raise ConfigError(f"[filterbank] crop width ({w}) must be a multiple of {BLOCK}: "
                              "the filter state stores rows in groups of 4 pixels")
        if self.channel_order not in CHANNEL_ORDERS:
            raise ConfigError(f"[filterbank] channel_order {self.channel_order!r} is not "
                              f"supported; use one of {list(CHANNEL_ORDERS)}")
        if self.representation not in REPRESENTATIONS:
            raise ConfigError(f"[filterbank] representation {self.representation!r} is not "
                              f"one of {list(REPRESENTATIONS)}")
        if not self.bins_us and self.readout_period_us / min(self.taus_us) > MAX_LAZY_GROWTH:
            raise ConfigError(
                f"[filterbank] readout_period_us ({self.readout_period_us}) is more than "
                f"{MAX_LAZY_GROWTH}x the shortest tau ({min(self.taus_us):g}): the lazy filter "
                "weights (e^(period/tau)) would leave float32's range"
            )
        if self.bins_us and self.bins_us > self.readout_period_us:
            raise ConfigError(f"[filterbank] representation {self.representation!r} bins "
                              f"{self.bins_us} µs, longer than readout_period_us "
                              f"({self.readout_period_us})")
        if len(self.scale) != self.n_channels:
            raise ConfigError(
                f"[filterbank] scale has {len(self.scale)} values; representation "
                f"{self.representation!r} with {len(self.taus_us)} taus needs {self.n_channels}"
            )
        if not all(math.isfinite(s) and s > 0 for s in self.scale):
            raise ConfigError(f"[filterbank] scale values must be positive, got {list(self.scale)}")

    @property
    def n_channels(self) -> int:
        return 2 if self.representation == "bins477" else 2 * len(self.taus_us)

    @property
    def bins_us(self) -> int:
        """Bin length of the memoryless ablation representation; 0 for the filterbank."""
        return 477 if self.representation == "bins477" else 0

    @property
    def steps_per_readout(self) -> int:
        return self.readout_period_us // self.step_us

    @property
    def shape(self) -> tuple[int, int, int]:
        """(C, H, W) of one readout."""
        return self.n_channels, self.crop[3], self.crop[2]

    def channel_names(self) -> list[str]:
        if self.representation == "bins477":
            return ["OFF_bin477us", "ON_bin477us"]
        return [f"{pol}_tau{t:g}us" for pol in ("OFF", "ON") for t in self.taus_us]


@dataclass(frozen=True)
class ModelSection:
    """``[model]``: the network ``edge-ttc run`` loads (read by ``edge_ttc.runtime``).

    ``file`` is a path relative to the folder of the profile file itself (so a profile and its
    bundled model travel together: ``profiles/models/dart.onnx`` in the source tree, the same
    layout under ``share/edge-ttc/profiles`` when installed), then to each profile folder.
    """

    file: str = ""
    threads: int = 1  # onnxruntime intra-op threads: 1 leaves the other core to the filterbank

    def __post_init__(self) -> None:
        if not 1 <= self.threads <= MAX_THREADS:
            raise ConfigError(f"[model] threads must be in 1..{MAX_THREADS}, got {self.threads}")


@dataclass(frozen=True)
class SmootherConfig:
    """``[smoother]``: the Bayesian smoother of p(R) and p(θ) (``edge_ttc.runtime.smoother``)."""

    forgetting: float = 0.05  # ε: weight of the uniform distribution mixed into each prior
    likelihood_power: float = 1.0  # β: tempering of each network output
    floor: float = 1e-4  # likelihood floor, per bin
    # How a bin is read from a distribution, the network's or the posterior (edge_ttc.decision):
    # "min_risk", the bin of least expected metric cost, or "argmax", the most probable one.
    decision: str = "min_risk"
    # τ fused over readouts (edge_ttc.runtime.smoother.tau_update): between readouts the true
    # τ falls by exactly the readout period, so each network τ is a measurement of one track
    # τ(t) = T − t. "kalman" fuses them (and the alert policy reads the fused τ), "none" reads
    # each readout's own.
    tau_filter: str = "none"
    tau_rel_std: float = 0.2  # the network's τ error, as a fraction of τ (its measurement std)
    tau_process: float = 0.05  # track drift, s per √s: how fast a settled estimate may move
    tau_gate: float = 3.0  # a τ this many std from the track is an outlier, not a measurement
    tau_floor_s: float = 0.005  # measurement std never below tau_rel_std × this

    def __post_init__(self) -> None:
        if self.tau_filter not in TAU_FILTERS:
            raise ConfigError(f"smoother tau_filter must be one of {list(TAU_FILTERS)}, "
                              f"got {self.tau_filter!r}")
        if not (0 < self.tau_rel_std <= 10 and 0 <= self.tau_process <= 10
                and 0 < self.tau_gate <= 100 and 0 < self.tau_floor_s <= 1):
            raise ConfigError("smoother: need tau_rel_std in (0, 10], tau_process in [0, 10], "
                              "tau_gate in (0, 100], tau_floor_s in (0, 1]")
        if self.decision not in DECISIONS:
            raise ConfigError(f"smoother decision must be one of {list(DECISIONS)}, "
                              f"got {self.decision!r}")
        if not 0.0 <= self.forgetting <= 1.0:
            raise ConfigError(f"smoother forgetting must be in [0, 1], got {self.forgetting}")
        if not self.likelihood_power > 0.0:
            raise ConfigError(f"smoother likelihood_power must be > 0, got {self.likelihood_power}")
        if not 0.0 <= self.floor < 1.0:
            raise ConfigError(f"smoother floor must be in [0, 1), got {self.floor}")


@dataclass(frozen=True)
class AlertConfig:
    """``[alerts]``: when a readout becomes an ALERT frame (``edge_ttc.runtime.policy``).

    An alert episode starts when the object is present, τ <= ``tau_on_s`` and both smoothed
    confidences reach ``min_confidence``; it lasts until τ > ``tau_off_s``, a confidence drops
    below ``min_confidence - confidence_hysteresis``, or the object is lost (one last ALERT
    with OBJECT_LOST). Within an episode ALERTs go out at most ``max_rate_hz``.
    The object is present when a readout window holds at least ``min_events`` in-crop events,
    and ``noise_sigmas`` Poisson deviations, above the background level (a slow running
    estimate with time constant ``background_tau_s``); ``lost_after`` windows without it reset
    the smoother.
    """

    tau_on_s: float = 0.05
    tau_off_s: float = 0.06
    tau_imminent_s: float = 0.015  # IMMINENT flag below this τ
    min_confidence: float = 0.3
    confidence_hysteresis: float = 0.05
    max_rate_hz: float = 1000.0
    min_events: int = 100
    noise_sigmas: float = 5.0
    background_tau_s: float = 0.5
    lost_after: int = 3
    degraded_hold: int = 100  # readouts the DEGRADED flag stays set after a shed or late step

    def __post_init__(self) -> None:
        if not 0.0 < self.tau_on_s <= self.tau_off_s:
            raise ConfigError(f"[alerts] need 0 < tau_on_s <= tau_off_s, got {self.tau_on_s}, "
                              f"{self.tau_off_s}")
        if self.tau_imminent_s < 0:
            raise ConfigError(f"[alerts] tau_imminent_s must be >= 0, got {self.tau_imminent_s}")
        if not 0.0 <= self.min_confidence <= 1.0 or not 0.0 <= self.confidence_hysteresis <= 1.0:
            raise ConfigError("[alerts] min_confidence and confidence_hysteresis must be in [0, 1]")
        if not 0 < self.max_rate_hz <= 1e6:
            raise ConfigError(f"[alerts] max_rate_hz must be in (0, 1e6], got {self.max_rate_hz}")
        if not self.tau_off_s <= 1000:
            raise ConfigError(f"[alerts] tau_off_s must be <= 1000, got {self.tau_off_s}")
        if self.min_events < 0 or self.noise_sigmas < 0 or not self.background_tau_s > 0:
            raise ConfigError("[alerts] min_events, noise_sigmas must be >= 0 and "
                              "background_tau_s > 0")
        if not (1 <= self.lost_after <= 1_000_000 and 0 <= self.degraded_hold <= 1_000_000):
            raise ConfigError("[alerts] lost_after must be in 1..1000000 and degraded_hold in "
                              "0..1000000")


@dataclass(frozen=True)
class SerialConfig:
    """``[serial]``: the alert line (``firmware_bridge.link.LinkConfig`` plus the STATUS rate).

    ``port = ""`` sends nowhere (``edge-ttc run`` then prints the alerts); ``--serial`` sets it.
    """

    port: str = ""
    baud: int = 921600
    status_hz: float = 10.0  # STATUS heartbeats per second; 0 = none
    hello_interval_s: float = 1.0  # periodic HELLO for late receivers; 0 = only on connect
    queue_frames: int = 64
    reconnect_min_s: float = 0.05
    reconnect_max_s: float = 2.0

    def __post_init__(self) -> None:
        if not (0 < self.baud <= 100_000_000 and 1 <= self.queue_frames <= 65536):
            raise ConfigError("[serial] baud must be in 1..100000000 and queue_frames in "
                              "1..65536")
        if not (0 <= self.status_hz <= 10_000 and 0 <= self.hello_interval_s <= 3600):
            raise ConfigError("[serial] status_hz must be in [0, 10000] and hello_interval_s "
                              "in [0, 3600]")
        if not 0 < self.reconnect_min_s <= self.reconnect_max_s <= 3600:
            raise ConfigError("[serial] need 0 < reconnect_min_s <= reconnect_max_s <= 3600")


MAVLINK_ACTIONS = ("none", "report", "ascend_or_descend", "move_horizontally",
                   "move_perpendicular", "rtl", "hover")  # MAV_COLLISION_ACTION, in value order


@dataclass(frozen=True)
class MavlinkConfig:
    """``[mavlink]``: the MAVLink 2 COLLISION output (``edge-ttc run --mavlink URL``).

    ``action`` is the MAV_COLLISION_ACTION the alerts recommend, by name in lower case.
    """

    action: str = "report"
    system_id: int = 1  # a companion component speaks for its vehicle: the autopilot's id
    component_id: int = 196  # MAV_COMP_ID_OBSTACLE_AVOIDANCE
    heartbeat_hz: float = 1.0
    baud: int = 57600  # a serial URL without ,BAUD
    queue_frames: int = 64
    reconnect_min_s: float = 0.05
    reconnect_max_s: float = 2.0

    def __post_init__(self) -> None:
        if self.action not in MAVLINK_ACTIONS:
            raise ConfigError(f"[mavlink] action {self.action!r}: one of {list(MAVLINK_ACTIONS)}")
        if not (1 <= self.system_id <= 255 and 1 <= self.component_id <= 255):
            raise ConfigError("[mavlink] system_id and component_id must be in 1..255")
        if self.heartbeat_hz <= 0 or self.baud <= 0 or self.queue_frames < 1:
            raise ConfigError("[mavlink] heartbeat_hz and baud must be > 0, queue_frames >= 1")
        if not 0 < self.reconnect_min_s <= self.reconnect_max_s:
            raise ConfigError("[mavlink] need 0 < reconnect_min_s <= reconnect_max_s")


@dataclass(frozen=True)
class DerivedConfig:
    """``[derived]``: set by ``edge-ttc profile derive`` on a profile made for another camera.

    ``from_profile`` names the profile the model was trained for; its model then runs on this
    profile's sensor, downscale and crop offset (the crop's size and everything else in
    ``[filterbank]`` must still be the model's). ``focal_scale`` is the input cell's angular
    size relative to the trained one.
    """

    from_profile: str = ""
    calibration: str = ""
    focal_scale: float = 1.0

    def __post_init__(self) -> None:
        if not self.focal_scale > 0:
            raise ConfigError(f"[derived] focal_scale must be > 0, got {self.focal_scale}")


@dataclass(frozen=True)
class LatencyConfig:
    """``[latency]``: the per-step budget and how the real-time loop uses the machine.

    ``budget_us`` is the deadline from "the step's events are complete" to "its frame is
    written". ``workers = 2`` runs ingest + readout on one thread and inference + smoother +
    serial on another (numba and onnxruntime release the GIL); ``1`` does everything in one.
    ``early_readout_us`` > 0 reads the filterbank out that long before each boundary and, at
    the boundary, requantises only the blocks that later events touched (same bytes, less on
    the critical path); the loop does so only while few events arrive in that time (at high
    event rates a full readout at the boundary is cheaper). ``affinity`` optionally pins the
    two threads to these CPUs;
    ``rt_priority`` > 0 runs them under SCHED_FIFO when the loop is paced by a clock
    (``--realtime`` or a live source; never in an as-fast-as-possible replay): what a dedicated
    robot computer would do; it needs the privilege, else it is reported and the loop runs at
    normal priority.
    """

    budget_us: int = 1000
    workers: int = 2
    early_readout_us: int = 400
    ingest_slice_us: int = 200  # paced replay: how often the ingest thread takes new events
    affinity: tuple[int, ...] = ()
    rt_priority: int = 0  # > 0: SCHED_FIFO at this priority for the loop threads (Linux, root)
    timing_slots: int = 1 << 18  # steps whose stage timings are kept (a ring)
    # A jump of the sensor clock this far forward (or back) is a time discontinuity: the
    # filterbank, smoother and alert policy start again at the new time, in O(1), instead of
    # stepping through every empty readout in between (runtime.loop).
    max_time_jump_us: int = 1_000_000

    def __post_init__(self) -> None:
        if not 0 < self.budget_us <= 10_000_000:
            raise ConfigError(f"[latency] budget_us must be in 1..10000000, got {self.budget_us}")
        if self.workers not in (1, 2):
            raise ConfigError(f"[latency] workers must be 1 or 2, got {self.workers}")
        if not (0 <= self.early_readout_us <= 1_000_000 and 0 < self.ingest_slice_us <= 1_000_000):
            raise ConfigError("[latency] early_readout_us must be in 0..1000000, "
                              "ingest_slice_us in 1..1000000")
        if len(self.affinity) not in (0, 1, 2) or any(c < 0 for c in self.affinity):
            raise ConfigError(f"[latency] affinity must list 0, 1 or 2 CPU numbers, got "
                              f"{list(self.affinity)}")
        if not 0 <= self.rt_priority <= 99:
            raise ConfigError(f"[latency] rt_priority must be in 0..99, got {self.rt_priority}")
        if not 1024 <= self.timing_slots <= MAX_TIMING_SLOTS:
            raise ConfigError(f"[latency] timing_slots must be in 1024..{MAX_TIMING_SLOTS} "
                              f"(a ring of 120 bytes per step), got {self.timing_slots}")
        if not 0 < self.max_time_jump_us <= MAX_TIME_JUMP_US:
            raise ConfigError(f"[latency] max_time_jump_us must be in 1..{MAX_TIME_JUMP_US}, "
                              f"got {self.max_time_jump_us}")


@dataclass(frozen=True)
class Profile:
    """A whole deployment profile; one attribute per TOML section."""

    filterbank: FilterbankConfig
    sensor: SensorConfig = SensorConfig()
    model: ModelSection = ModelSection()
    smoother: SmootherConfig = SmootherConfig()
    alerts: AlertConfig = AlertConfig()
    serial: SerialConfig = SerialConfig()
    latency: LatencyConfig = LatencyConfig()
    mavlink: MavlinkConfig = MavlinkConfig()
    derived: DerivedConfig = DerivedConfig()
    name: str = ""
    description: str = ""
    source: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        fb, d = self.filterbank, self.filterbank.downscale
        x0, y0, w, h = fb.crop
        dw, dh = self.sensor.width // d, self.sensor.height // d
        if self.latency.max_time_jump_us < fb.readout_period_us:
            raise ConfigError(f"[latency] max_time_jump_us ({self.latency.max_time_jump_us}) "
                              f"must be >= readout_period_us ({fb.readout_period_us})")
        if x0 + w > dw or y0 + h > dh:
            raise ConfigError(
                f"[filterbank] crop {list(fb.crop)} does not fit the {dw}x{dh} downscaled "
                f"image of the {self.sensor.width}x{self.sensor.height} sensor (downscale {d})"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able form (tuples become lists); ``source`` is left out."""
        out = {f.name: plain(getattr(self, f.name)) for f in dataclasses.fields(self)}
        out.pop("source")
        # Left out while it is the default: dataset plans and checkpoints compare profile
        # dicts, and those made before the section existed must still compare equal.
        if self.mavlink == MavlinkConfig():
            out.pop("mavlink")
        if self.derived == DerivedConfig():
            out.pop("derived")
        if self.latency.max_time_jump_us == LatencyConfig.max_time_jump_us:
            out["latency"].pop("max_time_jump_us")
        return out


def check_geometry(profile: Profile, width: int, height: int, source) -> None:
    """Refuse a recording made by another sensor than the profile's: its crop would be
    wrong. Every command that maps pixels into the filterbank asks this (one policy)."""
    from edge_ttc.events.reader import UNSTATED_GEOMETRY

    s = profile.sensor
    if (int(width), int(height)) == UNSTATED_GEOMETRY:
        raise ConfigError(f"{source}: the file states no sensor geometry, and mapping its "
                          f"pixels needs one; pass --geometry WIDTHxHEIGHT "
                          f"({s.width}x{s.height} for profile {profile.name!r})")
    if (int(width), int(height)) != (s.width, s.height):
        raise ConfigError(
            f"{source}: a {width}x{height} recording, but profile {profile.name!r} is for a "
            f"{s.width}x{s.height} sensor (its crop would be wrong); use a profile for this "
            "geometry or --set sensor.width=... --set sensor.height=... --set filterbank.crop=..."
        )


# Keys of Profile that are plain values, not sections; and those no file may set.
_TOP_LEVEL = ("name", "description")
_INTERNAL = ("source",)
ROOT = "profile"  # the --set section of the top-level keys (profile.name)


def profile_dirs() -> list[Path]:
    """Where profile names are looked up, in order."""
    dirs = [Path(p) for p in os.environ.get("EDGE_TTC_PROFILES", "").split(os.pathsep) if p]
    dirs.append(Path(__file__).resolve().parents[1] / "profiles")  # source tree / editable
    dirs.append(Path(sys.prefix) / "share" / "edge-ttc" / "profiles")  # installed data files
    return dirs


def available_profiles() -> list[str]:
    names: set[str] = set()
    for d in profile_dirs():
        if d.is_dir():
            names.update(p.stem for p in d.glob("*.toml"))
    return sorted(names)


def load_profile(
    profile: str | os.PathLike | Profile, overrides: Mapping[str, Any] | None = None
) -> Profile:
    """A profile by name ("dart"), by path to a TOML file, or an already loaded ``Profile``.

    ``overrides`` maps dotted keys ("filterbank.readout_period_us") to values; they are applied
    before validation and are checked exactly like the file's own keys.
    """
    if isinstance(profile, Profile):
        if not overrides:
            return profile
        data, where = profile.to_dict(), f"profile {profile.name!r}"
        source = profile.source
    else:
        path = _find(profile)
        where, source = str(path), str(path)
        data = _read_toml(path)
        data.setdefault("name", path.stem)
    data = _apply_overrides(data, overrides or {}, where)
    built = build(Profile, data, where, internal=_INTERNAL)
    return dataclasses.replace(built, source=source) if source else built


def parse_overrides(items: Iterable[str]) -> dict[str, Any]:
    """``--set`` items (``filterbank.readout_period_us=3000``, ``profile.name=x``) as the typed
    ``overrides`` of :func:`load_profile`, read as every command reads them (edge_ttc.overrides)."""
    return overrides.parse(items, Profile, ROOT, internal=_INTERNAL)


class ModelFileError(EdgeTTCError):
    """The profile's model file (or --model) does not exist."""


def model_file(profile: Profile | None, override: str | os.PathLike | None = None) -> Path:
    """The model file a run uses: ``override`` (--model) when given, else the profile's
    ``[model] file``, relative to the folder of the profile file first (so
    ``profiles/dart.toml`` finds ``profiles/models/dart.onnx`` in a source tree and in an
    installed ``share/edge-ttc/profiles``), then to each folder of the profile search path.
    A missing file is a ``ModelFileError`` that names what was looked for."""
    if override:
        p = Path(override)
        if not p.is_file():
            raise ModelFileError(f"{p}: no such model file")
        return p
    if profile is None:
        raise ModelFileError("no model: pass --model MODEL.onnx, or a profile whose [model] "
                             "file names one")
    name = profile.model.file
    if not name:
        raise ModelFileError(f"profile {profile.name!r} names no model ([model] file); "
                             "pass --model MODEL.onnx")
    rel = Path(name)
    if rel.is_absolute():
        candidates = [rel]
    else:
        bases = [Path(profile.source).parent] if profile.source else []
        bases += [d for d in profile_dirs() if d not in bases]
        candidates = [b / rel for b in bases]
    for c in candidates:
        if c.is_file():
            return c
    raise ModelFileError(
        f"profile {profile.name!r} names model {name!r}, but no such file exists (looked for "
        f"{', '.join(str(c) for c in candidates)}). The bundled {profile.name} model is not "
        "there yet: train and export one (`edge-ttc export ckpt.pt -o MODEL.onnx`) and pass "
        "--model MODEL.onnx, or put it at the first path above"
    )


def profile_from_dict(data: Mapping[str, Any], where: str = "profile") -> Profile:
    """Rebuild a profile from ``Profile.to_dict()`` output (as stored in checkpoints), with the
    same checks as a TOML file."""
    return build(Profile, dict(data), where, internal=_INTERNAL)


def _find(profile: str | os.PathLike) -> Path:
    text = os.fspath(profile)
    is_name = not text.endswith(".toml") and os.sep not in text and "/" not in text
    if not is_name:
        path = Path(text)
        if not path.is_file():
            raise ConfigError(f"profile file not found: {path}")
        return path
    for d in profile_dirs():
        candidate = d / f"{text}.toml"
        if candidate.is_file():
            return candidate
    raise ConfigError(f"no profile named {text!r}; available: {available_profiles()} "
                      f"(looked in {[str(d) for d in profile_dirs()]})")


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read profile: {exc.strerror}") from None


def _apply_overrides(data: dict[str, Any], overrides: Mapping[str, Any], where: str) -> dict:
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for key, value in overrides.items():
        parts = key.split(".")
        if len(parts) == 1 and parts[0] in _TOP_LEVEL:
            out[parts[0]] = value
            continue
        if len(parts) != 2 or parts[0] not in _section_types():
            raise ConfigError(f"{where}: unknown override key {key!r}; use SECTION.KEY with a "
                              f"section of {sorted(_section_types())}")
        out.setdefault(parts[0], {})[parts[1]] = value
    return out


def _section_types() -> dict[str, type]:
    hints = typing.get_type_hints(Profile)
    return {f.name: hints[f.name] for f in dataclasses.fields(Profile)
            if dataclasses.is_dataclass(hints[f.name])}
