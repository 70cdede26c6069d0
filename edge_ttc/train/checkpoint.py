"""Checkpoints: weights plus everything needed to rebuild and trust them, no pickle.

A checkpoint is a dict that ``torch.load(path, weights_only=True)`` reads: tensors, and JSON
strings for the metadata (model config, the profile it was trained for, training metadata),
so export and evaluation rebuild the model from the checkpoint alone.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from edge_ttc import atomic
from edge_ttc.errors import EdgeTTCError
from edge_ttc.hashing import file_sha256
from edge_ttc.train.model import ModelConfig, TTCNet

FORMAT = "edge-ttc-checkpoint/1"


class CheckpointError(EdgeTTCError):
    """A checkpoint cannot be read or is not an edge-ttc checkpoint."""


@dataclass
class Checkpoint:
    model: TTCNet
    config: ModelConfig
    profile: dict[str, Any]
    meta: dict[str, Any] = field(default_factory=dict)
    path: str = ""
    sha256: str = ""
    raw: dict[str, Any] = field(default_factory=dict)  # optimizer state etc., for --resume


def save_checkpoint(
    path: str | os.PathLike,
    model: TTCNet,
    profile: dict[str, Any],
    meta: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write atomically (temporary name, then rename): a crash never leaves half a checkpoint.

    ``extra`` holds resumable state (optimizer and scheduler state dicts, epoch, RNG state) as
    tensors and plain values.
    """
    payload = {
        "format": FORMAT,
        "model_config": json.dumps(model.config.to_dict()),
        "profile": json.dumps(profile),
        "meta": json.dumps(meta or {}),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        **(extra or {}),
    }
    path = Path(path)
    with atomic.replacing(path) as tmp:
        torch.save(payload, tmp)
    return path


def load_checkpoint(path: str | os.PathLike, map_location: str = "cpu") -> Checkpoint:
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"{p}: no such checkpoint file")
    try:
        raw = torch.load(p, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many kinds on a bad file
        raise CheckpointError(f"{p}: not a readable torch checkpoint ({exc.__class__.__name__})"
                              ) from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise CheckpointError(f"{p}: not an edge-ttc checkpoint (format {FORMAT!r} expected)")
    try:
        config = ModelConfig.from_dict(json.loads(raw["model_config"]))
        profile = json.loads(raw["profile"])
        meta = json.loads(raw.get("meta", "{}"))
        model = TTCNet(config)
        model.load_state_dict(raw["state_dict"])
    except (KeyError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{p}: damaged checkpoint: {exc}") from None
    model.eval()
    return Checkpoint(model, config, profile, meta, str(p), file_sha256(p), raw)
