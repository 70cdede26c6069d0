"""Shared assets of the runtime tests: a simulated dart shot and a small exported model.

Both are made once per test session into pytest's base temporary folder (each test module
wraps these builders in its own fixtures; the files are reused, not rebuilt). The model has
random weights: the tests check the loop's mechanics and exactness, not the network's
accuracy, so they widen the alert policy (``ALWAYS_ALERT``) to alert on every readout with the
object in view.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
ALWAYS_ALERT = ["alerts.tau_on_s=100", "alerts.tau_off_s=100", "alerts.min_confidence=0",
                "alerts.confidence_hysteresis=0"]


def _base(tmp_path_factory) -> Path:
    d = tmp_path_factory.getbasetemp() / "runtime_assets"
    d.mkdir(exist_ok=True)
    return d


def _lock(path: Path):
    """Serialise builders across xdist workers (each has its own basetemp, so rarely used)."""
    import fcntl

    fh = open(path, "w")  # noqa: SIM115 - released by the caller
    fcntl.flock(fh, fcntl.LOCK_EX)
    return fh


def simulated(tmp_path_factory, obj: str = "dart", seed: int = 5) -> Path:
    from edge_ttc.sim import SimConfig, simulate, with_noise, write_recording

    folder = _base(tmp_path_factory) / f"{obj}_{seed}"
    with _lock(folder.with_suffix(".lock")):
        if not (folder / "recording.json").is_file():
            res = simulate(with_noise(SimConfig(object=obj), "default"), seed, 0)
            write_recording(folder, res)
    return folder


def exported_model(tmp_path_factory, profile: str = "dart") -> Path:
    torch = pytest.importorskip("torch", reason="making a test model needs the [train] extra")
    pytest.importorskip("onnx", reason="making a test model needs the [train] extra")
    from edge_ttc.profiles import load_profile
    from edge_ttc.train.checkpoint import save_checkpoint
    from edge_ttc.train.model import ModelConfig, TTCNet

    d = _base(tmp_path_factory)
    onnx_path = d / f"{profile}.onnx"
    with _lock(d / f"{profile}.model.lock"):
        if not onnx_path.is_file():
            torch.manual_seed(3)
            c, side, _ = load_profile(profile).filterbank.shape
            small = ModelConfig(in_channels=c, input_size=side,
                                stem_channels=8, widths=(8, 8, 16, 16, 16), head_channels=8,
                                hidden=16)
            ckpt = save_checkpoint(d / f"{profile}.pt", TTCNet(small),
                                   load_profile(profile).to_dict(),
                                   meta={"dataset_hash": "runtime-tests"})
            res = subprocess.run([sys.executable, "-m", "edge_ttc.cli", "export", str(ckpt),
                                  "-o", str(onnx_path)], capture_output=True, text=True,
                                 timeout=900, cwd=REPO)
            assert res.returncode == 0, res.stderr
    return onnx_path


def edge_ttc(*args: str, timeout: float = 300, stdin=None, env=None):
    """Run the CLI in a fresh process; returns the CompletedProcess."""
    return subprocess.run([sys.executable, "-m", "edge_ttc.cli", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=REPO, stdin=stdin,
                          env=env or dict(os.environ))


def read_jsonl(path: Path) -> list[dict]:
    return [json.loads(x) for x in Path(path).read_text().splitlines() if x.strip()]


class Recorder:
    """Wraps a source and keeps a copy of every event it hands out (to render them offline)."""

    def __init__(self, inner):
        self.inner = inner
        self.parts: list[np.ndarray] = []

    def next_chunk(self, upto_us):
        ev = self.inner.next_chunk(upto_us)
        if ev.shape[0]:
            self.parts.append(ev.copy())
        return ev

    def events(self) -> np.ndarray:
        return np.concatenate(self.parts)

    def __getattr__(self, name):
        return getattr(self.inner, name)
