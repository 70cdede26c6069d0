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
import typing
from dataclasses import dataclass, field

from edge_ttc import overrides
from edge_ttc.errors import ConfigError
from edge_ttc.typed import build

OBJECTS = ("ball", "dart")
NOISE_PRESETS = ("none", "default", "high")
ROOT = "sim"  # the --set section of SimConfig's own fields (sim.object)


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
    # Leak: junction leakage drifts each reference down, so a static pixel fires ON events at
    # about this rate (per pixel, spread by a factor-of-two mismatch); 0: none.
    leak_rate_hz: float = 0.0
    timestamp_jitter_us: float = 0.0  # std of the pixel-to-arbiter latency noise on every event
    # The readout (arbiter, FIFO, link) serves events at most this fast: a burst above it is
    # delayed, and an event that would wait longer than readout_queue_us is dropped; 0: no limit.
    readout_rate_mev_s: float = 0.0
    readout_queue_us: float = 1000.0

    def __post_init__(self):
        for name in ("threshold_on", "threshold_off", "threshold_min"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"dvs.{name} must be > 0, got {getattr(self, name)}")
        nonneg = ("threshold_sigma", "refractory_us", "cutoff_hz", "ba_rate_hz",
                  "hot_pixel_rate_hz", "hot_pixel_fraction", "dark_level", "min_substep_us",
                  "settle_eps", "leak_rate_hz", "timestamp_jitter_us", "readout_rate_mev_s")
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
        if not self.readout_queue_us > 0:
            raise ConfigError(f"dvs.readout_queue_us must be > 0, got {self.readout_queue_us}")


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
    # Mains flicker: a lamp lights a patch of the scene (flicker_area of the image) with its
    # light modulated by 1 + depth·sin(2π f t); f is twice the mains frequency (100 or 120 Hz).
    flicker_depth: float = 0.0
    flicker_hz: float = 100.0
    flicker_area: float = 0.2
    clutter_count: int = 0  # static shapes (boxes, discs) of other reflectances on the background
    # The throw's axis (gravity for the ball, the line of fire for the dart) tilted from the
    # camera's by this angle, about an image-plane axis at tilt_axis_deg from +X.
    tilt_deg: float = 0.0
    tilt_axis_deg: float = 0.0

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
        if not 0 <= self.flicker_depth < 1 or not 0 < self.flicker_area <= 1:
            raise ConfigError("scene.flicker_depth must be in [0, 1), scene.flicker_area in (0, 1]")
        if not 1 <= self.flicker_hz <= 1000:
            raise ConfigError(f"scene.flicker_hz must be in [1, 1000], got {self.flicker_hz}")
        if not 0 <= self.clutter_count <= 100:
            raise ConfigError(f"scene.clutter_count must be in [0, 100], got {self.clutter_count}")
        if not 0 <= self.tilt_deg <= 30:
            raise ConfigError(f"scene.tilt_deg must be in [0, 30], got {self.tilt_deg}")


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
class RandomiseConfig:
    """Ranges a recording's sensor and scene are drawn from when ``enabled`` (one draw per
    recording from its own stream, every value written to recording.json under ``randomised``).

    A range ``x_min``..``x_max`` is drawn uniformly, or log-uniformly where the quantity spans
    decades (marked "log"). docs/simulator.md gives the sources behind each range.
    """

    enabled: bool = False
    # Contrast thresholds, ON and OFF drawn independently: 0.1-0.5 log units covers the
    # DVS128/DAVIS346 bias range (nominal ~0.15-0.3) and the ESIM/v2e settings in use.
    threshold_min: float = 0.1
    threshold_max: float = 0.5
    mismatch_min: float = 0.01  # threshold std across pixels: v2e's 0.03 inside; DAVIS ~2-4 %
    mismatch_max: float = 0.06
    refractory_us_min: float = 5.0  # log: Prophesee/DAVIS refractory biases, ~µs to ~1 ms
    refractory_us_max: float = 1000.0
    cutoff_hz_min: float = 500.0  # log: photoreceptor bandwidth in bright light (kHz for a
    cutoff_hz_max: float = 6000.0  # DVS128-class pixel); it falls with intensity (dvs.cutoff_*)
    cutoff_min_fraction: float = 0.05  # ... down to this share of it in the dimmest pixels
    leak_rate_hz_min: float = 0.01  # log: v2e's leak 0.1 Hz inside; warm sensors leak more
    leak_rate_hz_max: float = 1.0
    ba_rate_hz_min: float = 0.02  # log, two decades: Gen4/IMX636 ~0.1 Hz/px to DAVIS346 in dim
    ba_rate_hz_max: float = 2.0  # light (before the illumination scaling, dvs.ba_illum_exponent)
    hot_pixel_fraction_min: float = 1e-5  # log
    hot_pixel_fraction_max: float = 1e-3
    hot_pixel_rate_hz_min: float = 10.0  # log
    hot_pixel_rate_hz_max: float = 1000.0
    timestamp_jitter_us_min: float = 1.0  # log: latency jitter, µs in bright light to a few
    timestamp_jitter_us_max: float = 300.0  # hundred µs in dim light (DVS-Voltmeter)
    readout_rate_mev_s_min: float = 2.0  # log: DAVIS346 USB ~12 Mev/s, EVK4 ERC settings
    readout_rate_mev_s_max: float = 100.0
    readout_queue_us_min: float = 200.0  # log
    readout_queue_us_max: float = 5000.0
    flicker_probability: float = 0.3  # share of recordings with a flickering lamp in view
    flicker_depth_min: float = 0.05  # LED drivers ~5-100 %, fluorescent ~30 %
    flicker_depth_max: float = 0.8
    flicker_area_min: float = 0.05
    flicker_area_max: float = 0.3
    lux_min: float = 30.0  # log: dim indoor to bright indoor / overcast daylight
    lux_max: float = 10000.0
    size_scale_min: float = 0.85  # object diameter and length times this (other balls, darts)
    size_scale_max: float = 1.15
    reflectance_min: float = 0.03  # object and background mean, drawn independently: both
    reflectance_max: float = 0.95  # dark-on-bright and bright-on-dark
    contrast_min: float = 0.3  # |ln(object / background)| at least this: the object is visible
    texture_contrast_min: float = 0.05
    texture_contrast_max: float = 0.6
    texture_scale_px_min: float = 6.0  # log
    texture_scale_px_max: float = 64.0
    tiles_probability: float = 0.5  # panel joints in view (else a plain textured surface)
    tile_px_min: float = 60.0
    tile_px_max: float = 200.0
    clutter_max: int = 12  # static shapes on the background, 0..clutter_max
    distractor_probability: float = 0.3
    distractor_diameter_m_min: float = 0.04
    distractor_diameter_m_max: float = 0.25
    distractor_depth_m_min: float = 1.6  # behind every flight start (dart <= 1 m, ball ~1.3 m)
    distractor_depth_m_max: float = 3.5
    distractor_speed_mps_min: float = 0.3
    distractor_speed_mps_max: float = 2.0
    focal_scale_min: float = 0.87  # log: fx, fy times this (lens and pixel-pitch spread)
    focal_scale_max: float = 1.15
    principal_offset_px: float = 20.0  # cx, cy each within the image centre +- this
    # Radial distortion of small-format C/CS-mount lenses at this field of view; stronger
    # barrel distortion folds the model over inside the image (x_d stops growing with x).
    k1_min: float = -0.12
    k1_max: float = 0.05
    k2_min: float = -0.02
    k2_max: float = 0.02
    tilt_deg_max: float = 5.0  # between the camera's axis and the throw's, any direction

    def __post_init__(self):
        names = [f.name for f in dataclasses.fields(self)]
        for lo in (n for n in names if n.endswith("_min") and n[:-4] + "_max" in names):
            hi = lo[:-4] + "_max"
            low, high = getattr(self, lo), getattr(self, hi)
            if low > high or (low < 0 and not lo.startswith("k")):  # distortion may be < 0
                raise ConfigError(f"randomise: need 0 <= {lo} <= {hi}, got {low}, {high}")
        for name in names:
            if name.endswith("_probability") and not 0 <= getattr(self, name) <= 1:
                raise ConfigError(f"randomise.{name} must be in [0, 1]")
        if not self.threshold_min > 0 or not self.refractory_us_min > 0:
            raise ConfigError("randomise: thresholds and refractory periods must be > 0")
        if not 0 < self.cutoff_min_fraction <= 1 or self.clutter_max < 0:
            raise ConfigError("randomise: cutoff_min_fraction in (0, 1], clutter_max >= 0")
        if not self.focal_scale_min > 0 or not 0 <= self.tilt_deg_max <= 30:
            raise ConfigError("randomise: focal_scale_min > 0, tilt_deg_max in [0, 30]")


@dataclass(frozen=True)
class DistractorConfig:
    """An unrelated object crossing the view behind the flight (a person, a swinging lamp):
    a capsule at constant depth moving parallel to the sensor, never on a collision course."""

    enabled: bool = False
    diameter_m: float = 0.1
    length_m: float = 0.2  # >= diameter_m; the axis lies parallel to the sensor
    depth_m: float = 2.0  # Z; kept behind every point of the flight
    speed_mps: float = 1.0  # image motion stays under 1 px/ms (sub-steps are <= 0.5 ms)
    reflectance: float = 0.5

    def __post_init__(self):
        if not 0.01 <= self.diameter_m <= self.length_m <= 2.0:
            raise ConfigError("distractor: need 0.01 <= diameter_m <= length_m <= 2")
        if not 0.5 <= self.depth_m <= 20 or not 0 <= self.speed_mps <= 10:
            raise ConfigError("distractor: need depth_m in [0.5, 20], speed_mps in [0, 10]")
        if not 0 < self.reflectance <= 1:
            raise ConfigError("distractor.reflectance must be in (0, 1]")


@dataclass(frozen=True)
class SimConfig:
    object: str = "ball"
    camera: CameraConfig = field(default_factory=CameraConfig)
    dvs: DVSConfig = field(default_factory=DVSConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    ball: BallConfig = field(default_factory=BallConfig)
    dart: DartConfig = field(default_factory=DartConfig)
    distractor: DistractorConfig = field(default_factory=DistractorConfig)
    randomise: RandomiseConfig = field(default_factory=lambda: RandomiseConfig())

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


def known_keys() -> list[str]:
    """Every dotted key ``--set`` accepts (``sim.object`` and ``SECTION.KEY``)."""
    return list(overrides.keys(SimConfig, ROOT))


def apply_overrides(cfg: SimConfig, items: typing.Iterable[str]) -> SimConfig:
    """A new config with ``SECTION.KEY=VALUE`` items applied (``edge_ttc.overrides``);
    unknown keys and bad values raise ConfigError."""
    return overrides.apply(cfg, items, ROOT)


def from_dict(data: dict) -> SimConfig:
    """Rebuild a config from ``to_dict()`` output (e.g. a recording.json's ``config``)."""
    return build(SimConfig, data, "simulator config")
