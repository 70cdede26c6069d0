"""The rig simulator: ball drops and dart shots as DVS recordings with exact ground truth.

Stands in for the paper's DVS + VICON rig (docs/design.md §7). Modules follow the data:
``trajectory`` (physics) -> ``scene`` (what one recording contains) -> ``render`` (anti-aliased
silhouettes, static background) -> ``pixel`` (DVS pixel model, noise) -> ``recording`` (the
folder format and sets). ``config`` holds every knob.

    from edge_ttc.sim import SimConfig, simulate, write_recording, simulate_set
"""

from edge_ttc.sim.config import SimConfig, apply_overrides, known_keys, with_noise
from edge_ttc.sim.recording import (
    SIMULATOR_VERSION,
    SimResult,
    SimulationError,
    load_recording,
    simulate,
    simulate_set,
    write_recording,
)
from edge_ttc.sim.scene import recording_seed, sample_scene, streams

__all__ = [
    "SIMULATOR_VERSION",
    "SimConfig",
    "SimResult",
    "SimulationError",
    "apply_overrides",
    "known_keys",
    "load_recording",
    "recording_seed",
    "sample_scene",
    "simulate",
    "simulate_set",
    "streams",
    "with_noise",
    "write_recording",
]
