"""Parity: torch and onnxruntime on the same real filterbank tensors must agree.

The inputs are readouts of recordings (simulated or sensor-recorded), rendered by the shared
filterbank kernel, so parity is checked on the sparse, structured tensors the model will see,
not on random noise.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from edge_ttc.errors import EdgeTTCError
from edge_ttc.filterbank import chw_to_patch4, render

FP32_TOLERANCE = 1e-4


class ParityError(EdgeTTCError):
    """The exported model does not compute what the checkpoint computes."""


@dataclass(frozen=True)
class ParityReport:
    n_inputs: int
    max_abs_tau: float
    max_abs_p: float
    argmax_agreement: float

    def ok(self, tolerance: float = FP32_TOLERANCE) -> bool:
        return (self.max_abs_tau <= tolerance and self.max_abs_p <= tolerance
                and self.argmax_agreement == 1.0)

    def to_dict(self) -> dict:
        return {"n_inputs": self.n_inputs, "max_abs_tau": self.max_abs_tau,
                "max_abs_p": self.max_abs_p, "argmax_agreement": self.argmax_agreement}


def _recording_events(path: Path):
    from edge_ttc.events import read_events

    return read_events(path / "events.raw" if path.is_dir() else path)


def parity_inputs(profile, recordings: list[str | os.PathLike] | None = None,
                  limit: int = 64) -> np.ndarray:
    """Up to ``limit`` non-empty CHW readouts from the recordings (folders or event files);
    without recordings, from the built-in looming-disc recording.

    At most ``limit`` recordings, spread over the list, are read, one at a time, and each gives
    at most its share of readouts, spread over the recording: a development set of 500 ball
    drops rendered whole is some 15 GB of readouts, and the check needs 64."""
    if recordings:
        paths = []
        for r in recordings:
            p = Path(r)
            paths += sorted(q for q in p.iterdir() if (q / "events.raw").is_file()) \
                if p.is_dir() and not (p / "events.raw").is_file() else [p]
        paths = _spread(paths, limit)
        sources = (_recording_events(q) for q in paths)
        share = -(-limit // max(len(paths), 1))
    else:
        from edge_ttc.events.example import looming_disc_events

        sources = iter([looming_disc_events(profile.sensor.width, profile.sensor.height)])
        share = limit
    tensors = []
    for events in sources:
        _, x = render(events, profile)
        tensors.append(_spread(x[x.reshape(x.shape[0], -1).any(axis=1)], share))
    x = np.concatenate(tensors) if tensors else np.empty((0, *profile.filterbank.shape), np.uint8)
    x = _spread(x, limit)
    if x.shape[0] == 0:
        raise ParityError("no non-empty readouts to check parity on")
    return x


def _spread(items, limit: int):
    """At most ``limit`` of ``items`` (a list or an array), evenly spaced, first and last kept."""
    if len(items) <= limit:
        return items
    picks = np.linspace(0, len(items) - 1, limit).round().astype(int)
    return items[picks] if isinstance(items, np.ndarray) else [items[i] for i in picks]


def check_parity(net, runner, x: np.ndarray) -> ParityReport:
    """Run ``net`` (torch) and ``runner`` (onnxruntime, batch 1) on every CHW tensor of ``x``."""
    with torch.no_grad():
        tau_t, pr_t, pt_t = net.predict(torch.from_numpy(x))
    feed = chw_to_patch4(x) if runner.layout == "patch4" else x
    outs = [runner.run(np.ascontiguousarray(feed[i : i + 1])) for i in range(x.shape[0])]
    tau_o = np.concatenate([o[0] for o in outs])
    pr_o = np.concatenate([o[1] for o in outs])
    pt_o = np.concatenate([o[2] for o in outs])
    agree = ((pr_o.argmax(1) == pr_t.numpy().argmax(1))
             & (pt_o.argmax(1) == pt_t.numpy().argmax(1))).mean()
    return ParityReport(
        n_inputs=int(x.shape[0]),
        max_abs_tau=float(np.abs(tau_o - tau_t.numpy()).max()),
        max_abs_p=float(max(np.abs(pr_o - pr_t.numpy()).max(), np.abs(pt_o - pt_t.numpy()).max())),
        argmax_agreement=float(agree),
    )
