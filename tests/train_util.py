"""Helpers shared by the training and evaluation tests: a tiny simulated pipeline, made once.

Recordings are simulated at the profile's full sensor size (its crop needs 640×480), a few of
them, and turned into a dataset by the project's own ``edge-ttc dataset``. Results are cached
for the whole test session in one temporary folder (removed at exit).
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from functools import cache
from pathlib import Path

from edge_ttc.cli import main as cli


def slow_scale() -> float:
    """Heavier tests run reduced unless EDGE_TTC_SLOW_SCALE asks for more (1.0 = full)."""
    return float(os.environ.get("EDGE_TTC_SLOW_SCALE", "0.25"))


@cache
def workdir() -> Path:
    d = Path(tempfile.mkdtemp(prefix="edge_ttc_train_tests_"))
    atexit.register(shutil.rmtree, d, ignore_errors=True)
    return d


@cache
def recordings(kind: str = "dart", count: int = 6, seed: int = 21) -> Path:
    out = workdir() / f"rec_{kind}_{count}_{seed}"
    assert cli(["simulate", "--object", kind, "--count", str(count), "--seed", str(seed),
                "--out", str(out)]) == 0
    return out


@cache
def dataset(kind: str = "dart", count: int = 6, seed: int = 21, augment: int = 1,
            profile: str | None = None) -> Path:
    out = workdir() / f"data_{kind}_{count}_{seed}_{augment}_{Path(profile or kind).stem}"
    assert cli(["dataset", "--profile", profile or kind, "--recordings",
                str(recordings(kind, count, seed)), "--out", str(out), "--augment",
                str(augment), "--seed", "3", "--set", "readout_stride=2"]) == 0
    return out


@cache
def quick_model(kind: str = "dart") -> Path:
    """A checkpoint of the --quick configuration, trained once per session."""
    ckpt = workdir() / f"quick_{kind}.pt"
    assert cli(["train", "--data", str(dataset(kind)), "--out", str(ckpt), "--quick"]) == 0
    return ckpt


@cache
def heldout_recordings(kind: str = "dart") -> Path:
    """Held out: a set seed no training set in these tests uses."""
    return recordings(kind, 2, 977)
