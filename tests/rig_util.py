"""Simulated rig sessions for the rig tests: simulated once per test process, kept in a
temporary folder removed at exit."""

from __future__ import annotations

import atexit
import json
import shutil
import tempfile
import warnings
from functools import lru_cache
from pathlib import Path

from edge_ttc.rig.errors import RigWarning

_ROOT = Path(tempfile.mkdtemp(prefix="edge_ttc_rig_"))
atexit.register(shutil.rmtree, _ROOT, ignore_errors=True)

# Small and quick: 5 board holds of one second (two blinks each), two shots.
FAST = {"poses": 5, "hold_s": 1.0, "move_s": 0.3}


@lru_cache(maxsize=4)
def session(obj: str = "ball", shots: int = 2, seed: int = 11) -> Path:
    from edge_ttc.rig.simrig import RigSimConfig, simulate_session

    out = _ROOT / f"session_{obj}_{shots}_{seed}"
    simulate_session(RigSimConfig(object=obj, shots=shots, seed=seed, **FAST), out)
    return out


@lru_cache(maxsize=4)
def assembled(obj: str = "ball", shots: int = 2, seed: int = 11) -> tuple[Path, dict]:
    from edge_ttc.rig.session import assemble_session

    sess = session(obj, shots, seed)
    out = _ROOT / f"set_{obj}_{shots}_{seed}"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RigWarning)  # the simulated occlusions are reported
        report = assemble_session(sess / "session.json", out)
    return out, report


def truth(sess: Path) -> dict:
    return json.loads((sess / "session.json").read_text())
