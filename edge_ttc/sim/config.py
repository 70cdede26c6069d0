"""Simulator configuration: frozen dataclasses, one section per concern, typed overrides.

Every knob has a documented default here and appears by its dotted name (``section.field``) in
each ``recording.json`` under ``config``. ``apply_overrides(cfg, ["dvs.threshold_on=0.3"])``
returns a new config and rejects unknown keys and badly typed values with ``ConfigError``.

Units are in the names: ``_m`` metres, ``_s`` seconds, ``_us`` microseconds, ``_hz`` hertz,
``_mps`` metres per second, ``_kg`` kilograms, ``_px`` pixels. Intensities are relative: 1.0 is
a white (reflectance 1) surface at the reference illumination ``dvs.lux_ref``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import typing
from dataclasses import dataclass, field

from edge_ttc.errors import ConfigError

OBJECTS = ("ball", "dart")
NOISE_PRESETS = ("none", "default", "high")


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole camera with optional radial distortion (x_d = x·(1 + k1 r² + k2 r⁴))."""

    width: int = 640
    height: int = 480
    fx: float = 533.0  # 8 mm lens on 15 µm pixels
    fy: float = 533.0
    cx: float = -1.0  # < 0: the image centre, (width - 1) / 2 (pixel centres at integers)
    cy: float = -1.0  # < 0: (height - 1) / 2
    k1: float = 0.0
    k2: float = 0.0

    def __post_init__(self):
        if self.width < 8 or self.height < 8:
            raise ConfigError(f"camera size must be at least 8x8, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise ConfigError(f"camera focal lengths must be > 0, got {self.fx}, {self.fy}")

    @property
    def cx_px(self) -> float:
        return (self.width - 1) / 2.0 if self.cx < 0 else self.cx

    @property
    def cy_px(self) -> float:
        return (self.height - 1) / 2.0 if self.cy < 0 else self.cy


@dataclass(frozen=True)
class DVSConfig:
    """The DVS pixel model (ESIM / v2e style). Log intensity is ln(I + dark_level)."""

    threshold_on: float = 0.25  # ON contrast threshold, log units
    threshold_off: float = 0.25  # OFF contrast threshold, log units
    threshold_sigma: float = 0.03  # pixel-to-pixel threshold mismatch (std, log units)
    threshold_min: float = 0.05  # mismatch never pushes a threshold below this
    refractory_us: float = 50.0  # after an event the pixel is blind; changes meanwhile are lost
    cutoff_hz: float = 0.0  # photoreceptor low-pass at intensity 1.0 (e.g. 3000); 0: off
    cutoff_min_fraction: float = 0.02  # the bandwidth falls with intensity down to this fraction
    lux_ref: float = 1000.0  # illumination at which intensity 1.0 is a white surface
    dark_level: float = 0.01  # dark current, relative intensity: compresses contrast in dim light
    ba_rate_hz: float = 0.2  # background activity per pixel (ON + OFF) at lux_ref
    ba_on_fraction: float = 0.5  # share of background events that are ON
    ba_illum_exponent: float = 0.5  # rate scales as (lux_ref / lux) ** exponent: more in the dark
    hot_pixel_fraction: float = 1e-4  # share of pixels that are hot (fixed per sensor)
    hot_pixel_rate_hz: float = 100.0  # mean rate of a hot pixel
    max_px_per_step: float = 0.5  # adaptive sub-steps: the image moves at most this per step
    min_substep_us: float = 1.0  # sub-steps never get shorter (caps the cost near impact)
    max_substep_us: float = 500.0  # sub-steps never get longer (low-pass and timing resolution)
    settle_eps: float = 1e-3  # |input - low-pass state| below which a pixel counts as settled
    random_initial_ref: bool = True  # each pixel starts at a random point between its thresholds
    sensor_seed: int = -1  # mismatch and hot pixels belong to the sensor; < 0: the set's seed

    def __post_init__(self):
        for name in ("threshold_on", "threshold_off", "threshold_min"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"dvs.{name} must be > 0, got {getattr(self, name)}")
        nonneg = ("threshold_sigma", "refractory_us", "cutoff_hz", "ba_rate_hz",
                  "hot_pixel_rate_hz", "hot_pixel_fraction", "dark_level", "min_substep_us",
                  "settle_eps")
        for name in nonneg:
            if not getattr(self, name) >= 0:
                raise ConfigError(f"dvs.{name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.ba_on_fraction <= 1 or not 0 <= self.hot_pixel_fraction <= 1:
            raise ConfigError("dvs.ba_on_fraction and dvs.hot_pixel_fraction must be in [0, 1]")
        if not 0 < self.max_px_per_step <= 4:
            raise ConfigError(f"dvs.max_px_per_step must be in (0, 4], got {self.max_px_per_step}")
        if not self.max_substep_us >= max(self.min_substep_us, 1.0):
            raise ConfigError("dvs.max_substep_us must be >= dvs.min_substep_us and >= 1")
        if not 0 < self.cutoff_min_fraction <= 1 or not self.lux_ref > 0:
            raise ConfigError("dvs.cutoff_min_fraction must be in (0, 1], dvs.lux_ref > 0")


@dataclass(frozen=True)
class SceneConfig:
    """What both scenes share: timing, impact-point sampling, lighting, background, near plane."""

    preroll_us: float = 20000.0  # sensor time before the tracked flight starts
    postroll_us: float = 1000.0  # sensor time after impact
    start_jitter_us: float = 100.0  # random sub-sample offset so impacts fall between samples
    r_max_m: float = 0.20  # impact radius range is [0, r_max_m]; R bins drawn uniformly
    z_near_m: float = 0.05  # the object stops being rendered when its front gets this close
    trajectory_rate_hz: float = 10000.0  # trajectory.csv sample rate (motion capture style)
    integration_dt_us: float = 10.0  # RK4 step of the physics
    air_density: float = 1.2  # kg/m³
    gravity: float = 9.81  # m/s²
    lux_min: float = 300.0  # illumination drawn log-uniform in [lux_min, lux_max] per recording
    lux_max: float = 2000.0
    background_min: float = 0.25  # mean background reflectance drawn in [min, max]
    background_max: float = 0.55
    texture_contrast: float = 0.25  # relative std of the background texture
    texture_scale_px: float = 24.0  # size of the coarsest texture blobs
    tile_px: float = 110.0  # ceiling tile / wall panel pitch (0: no joints)
    vignetting: float = 0.25  # relative fall-off of illumination at the image corners
    object_reflectance_min: float = 0.05  # object (dart body) reflectance drawn in [min, max]
    object_reflectance_max: float = 0.9
    tip_reflectance_min: float = 0.05  # dart tip: a different colour from the body
    tip_reflectance_max: float = 0.9
    tip_contrast_min: float = 0.3  # |ln(tip / body)| at least this, so the tip reads differently

    def __post_init__(self):
        for name in ("r_max_m", "z_near_m", "trajectory_rate_hz", "integration_dt_us", "lux_min"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"scene.{name} must be > 0, got {getattr(self, name)}")
        if self.trajectory_rate_hz < 10000:
            raise ConfigError("scene.trajectory_rate_hz must be >= 10000 (motion capture rate)")
        for lo, hi in (("lux_min", "lux_max"), ("background_min", "background_max"),
                       ("object_reflectance_min", "object_reflectance_max"),
                       ("tip_reflectance_min", "tip_reflectance_max")):
            if not getattr(self, lo) <= getattr(self, hi):
                raise ConfigError(f"scene.{lo} must be <= scene.{hi}")
        if not min(self.object_reflectance_min, self.tip_reflectance_min, self.background_min) > 0:
            raise ConfigError("scene reflectances must be > 0")
        if self.preroll_us < 0 or self.postroll_us < 0 or self.start_jitter_us < 0:
            raise ConfigError("scene.preroll_us, postroll_us and start_jitter_us must be >= 0")


@dataclass(frozen=True)
class BallConfig:
    """A sphere dropped toward an upward-looking camera (gravity along -Z, tiny drag)."""

    diameter_m: float = 0.025
    mass_kg: float = 0.010
    drag_coefficient: float = 0.47
    height_min_m: float = 0.4  # Z where the tracked flight starts
    height_max_m: float = 1.2
    speed_min_mps: float = 1.5  # speed at impact
    speed_max_mps: float = 4.8
    flight_min_s: float = 0.183  # tracked flight duration, start to impact
    flight_max_s: float = 0.352
    lateral_speed_max_mps: float = 0.3  # horizontal drift of a hand-released ball

    def __post_init__(self):
        _check_ranges(self, "ball", ("height", "speed", "flight"))
        if not 0.005 <= self.diameter_m <= 0.2:
            raise ConfigError(f"ball.diameter_m must be in [0.005, 0.2], got {self.diameter_m}")


@dataclass(frozen=True)
class DartConfig:
    """A foam toy dart shot head-on at the camera, oriented along its velocity, drag on."""

    diameter_m: float = 0.013
    length_m: float = 0.072
    tip_length_m: float = 0.012  # the differently coloured rubber tip
    mass_kg: float = 0.0013
    drag_coefficient: float = 0.75
    distance_min_m: float = 0.6  # Z of the muzzle, where the tracked flight starts
    distance_max_m: float = 1.0
    speed_min_mps: float = 16.0  # every speed along the flight lies in [min, max]
    speed_max_mps: float = 23.4
    flight_min_s: float = 0.026
    flight_max_s: float = 0.046
    start_spread_m: float = 0.15  # the muzzle's lateral position is drawn in a disc this wide

    def __post_init__(self):
        _check_ranges(self, "dart", ("distance", "speed", "flight"))
        if not 0 < self.diameter_m < self.length_m or not 0 <= self.tip_length_m <= self.length_m:
            raise ConfigError("dart: need 0 < diameter_m < length_m, 0 <= tip_length_m <= length_m")


@dataclass(frozen=True)
class SimConfig:
    object: str = "ball"
    camera: CameraConfig = field(default_factory=CameraConfig)
    dvs: DVSConfig = field(default_factory=DVSConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    ball: BallConfig = field(default_factory=BallConfig)
    dart: DartConfig = field(default_factory=DartConfig)

    def __post_init__(self):
        if self.object not in OBJECTS:
            raise ConfigError(f"object must be one of {OBJECTS}, got {self.object!r}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _check_ranges(obj, section: str, names: tuple[str, ...]) -> None:
    for name in names:
        lo = next(f.name for f in dataclasses.fields(obj) if f.name.startswith(name + "_min"))
        hi = lo.replace("_min", "_max")
        if not 0 < getattr(obj, lo) <= getattr(obj, hi):
            raise ConfigError(f"{section}: need 0 < {lo} <= {hi}")


NOISE_SETTINGS: dict[str, dict[str, float]] = {
    "none": {"ba_rate_hz": 0.0, "hot_pixel_fraction": 0.0},
    "default": {},
    "high": {"ba_rate_hz": 2.0, "hot_pixel_fraction": 5e-4, "hot_pixel_rate_hz": 300.0},
}


def with_noise(cfg: SimConfig, preset: str) -> SimConfig:
    """Apply a ``--noise`` preset (none: no background activity or hot pixels)."""
    if preset not in NOISE_SETTINGS:
        raise ConfigError(f"noise preset must be one of {NOISE_PRESETS}, got {preset!r}")
    return dataclasses.replace(cfg, dvs=dataclasses.replace(cfg.dvs, **NOISE_SETTINGS[preset]))


def known_keys(cfg: SimConfig | None = None) -> list[str]:
    """Every dotted key ``--set`` accepts."""
    cfg = cfg or SimConfig()
    keys = []
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            keys += [f"{f.name}.{g.name}" for g in dataclasses.fields(value)]
        else:
            keys.append(f.name)
    return keys


def _parse(text: str, kind, key: str):
    try:
        if kind is bool:
            low = text.strip().lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ValueError(text)
        if kind is int:
            return int(text)
        if kind is float:
            value = float(text)
            if math.isnan(value):
                raise ValueError(text)
            return value
        return str(text)
    except ValueError:
        raise ConfigError(f"--set {key}: cannot read {text!r} as {kind.__name__}") from None


def apply_overrides(cfg: SimConfig, items: typing.Iterable[str]) -> SimConfig:
    """A new config with ``KEY=VALUE`` items applied; unknown keys raise ConfigError."""
    sections: dict[str, dict] = {}
    top: dict = {}
    valid = known_keys(cfg)
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep:
            raise ConfigError(f"--set expects KEY=VALUE, got {item!r}")
        if key not in valid:
            near = difflib.get_close_matches(key, valid, n=3, cutoff=0.6)
            hint = f" (did you mean {', '.join(near)}?)" if near else ""
            raise ConfigError(f"unknown simulator key {key!r}{hint}; sections: "
                              f"{', '.join(sorted({k.split('.')[0] for k in valid}))}; "
                              "`edge-ttc simulate ... --set help` lists every key")
        head, _, name = key.rpartition(".")
        owner = getattr(cfg, head) if head else cfg
        kind = typing.get_type_hints(type(owner))[name]
        value = _parse(text, kind, key)
        (sections.setdefault(head, {}) if head else top)[name] = value
    new_sections = {s: dataclasses.replace(getattr(cfg, s), **kv) for s, kv in sections.items()}
    return dataclasses.replace(cfg, **new_sections, **top)


def from_dict(data: dict) -> SimConfig:
    """Rebuild a config from ``to_dict()`` output (e.g. a recording.json's ``config``)."""
    items = []
    for key, value in data.items():
        if isinstance(value, dict):
            items += [f"{key}.{k}={v}" for k, v in value.items()]
        else:
            items.append(f"{key}={value}")
    return apply_overrides(SimConfig(), items)
