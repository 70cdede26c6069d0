"""Training configuration: one frozen dataclass, named presets, typed ``--set`` overrides.

Presets (``PRESETS``): ``dart`` and ``ball`` are the default models, sized to train on a 2-core
CPU in at most 45 minutes each (``max_minutes`` stops a slow machine there, after the epoch that
crosses it, and the log says so; ``--set train.lr_schedule=budget`` plans the learning-rate
decay over the epochs that fit in it instead); ``quick`` is the CI configuration (a smaller
network, seconds per epoch). The profile name picks the preset unless ``--preset``/``--quick``
say otherwise.

No torch here: the CLI parses and validates a configuration before anything heavy is imported.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass, field
from typing import Any

from edge_ttc import overrides
from edge_ttc.errors import ConfigError
from edge_ttc.typed import build, plain

SELECT = ("score", "loss")
SYMMETRIES = ("none", "flip_x", "d4")
# Inference ensembles (ModelConfig.ensemble; the groups of train.symmetry.ELEMENTS), named here
# without torch for the command lines.
ENSEMBLES = ("none", "flip_x", "d2", "d4")
INITS = ("kaiming", "torch")
TAU_LOSSES = ("mse", "mse_rel", "l1_rel")
SCHEDULES = ("epochs", "budget")
ROOT = "train"  # the --set section of TrainConfig's own fields (train.lr; model.* is its own)


@dataclass(frozen=True)
class ModelOverrides:
    """The parts of ``ModelConfig`` a preset may set; channels and size come from the profile."""

    stem_channels: int = 12
    widths: tuple[int, int, int, int, int] = (16, 24, 32, 48, 48)
    head_channels: int = 32
    hidden: int = 64
    tau_scale_s: float = 0.05
    tau_output: str = "linear"  # or "exp" (ModelConfig.tau_output)
    coord_channels: int = 0
    keypoints: int = 0
    # Stem weights |q| <= 64: onnxruntime's fast uint8 x int8 kernel sums those exactly on
    # every x86 CPU, 127 only on some (ModelConfig.stem_qmax).
    stem_qmax: int = 64
    ensemble: str = "none"  # inference averaged over a symmetry group (ModelConfig.ensemble)


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 20
    batch_size: int = 160  # global batch: with DDP each of W processes takes batch_size / W
    lr: float = 1e-4  # Adam
    lr_final_fraction: float = 1.0  # cosine decay to lr × this over the epochs; 1.0 = constant
    # "epochs": the cosine spans `epochs`. "budget": it spans the epochs that fit in max_minutes
    # (at most `epochs`), re-planned before each epoch from the mean epoch time so far, so the
    # decay ends inside the budget on a fast machine and a slow one alike (a plan of fixed
    # epochs cut by the cap leaves the rate high; one sized for a slow machine idles a fast one).
    lr_schedule: str = "epochs"
    weight_decay: float = 0.0
    # loss = w_tau · MSE(τ / tau_unit) + w_r · CE(R) + w_theta · CE(θ). τ is measured in units of
    # the model's tau_scale_s so the three terms start at comparable sizes; "mse_rel" divides the
    # error by max(τ, tau_floor_s) instead (an option; the paper's loss is "mse"); "l1_rel" takes
    # the mean of |that| (its minimiser is a median, as the median τ error the paper reports).
    w_tau: float = 1.0
    w_r: float = 1.0
    w_theta: float = 1.0
    tau_loss: str = "mse"
    tau_floor_s: float = 0.005
    # Exact mirror/rotation symmetries of the readout applied per example at training time
    # (train.symmetry): "d4" (all 8), "flip_x" (the one that keeps a dart's gravity), "none".
    symmetry: str = "none"
    val_fraction: float = 0.15  # of the training recordings (by recording), for model selection
    select: str = "score"  # best epoch by: "score" (the three validation errors) or "loss"
    seed: int = 0
    # Initial weights: "kaiming" (He normal, zero biases: the input is sparse and small, and
    # with torch's default uniform init the biases drown it, so the heads start nearly blind
    # to the input and learn slowly) or "torch" (each layer's own default).
    init: str = "kaiming"
    # Warm start: a checkpoint of the same network whose weights replace the initial ones
    # (optimizer and learning-rate plan start afresh); "" = none. Its sha256 goes to the log.
    init_from: str = ""
    threads: int = 0  # torch intra-op threads per process; 0 = cores / processes
    workers: int = 1  # DataLoader worker processes that decompress shards ahead of the step
    # GB of decompressed shards each process keeps, sparse, for the next epochs (train.data;
    # the training examples' share to the loader, the rest to validation); 0 = decompress
    # every epoch
    keep_gb: float = 0.0
    max_minutes: float = 0.0  # stop after the epoch that crosses this wall time; 0 = no limit
    model: ModelOverrides = field(default_factory=ModelOverrides)

    def __post_init__(self) -> None:
        checks = [
            (self.epochs >= 1, "epochs must be >= 1"),
            (self.batch_size >= 1, "batch_size must be >= 1"),
            (self.lr > 0, "lr must be > 0"),
            (0 < self.lr_final_fraction <= 1, "lr_final_fraction must be in (0, 1]"),
            (min(self.w_tau, self.w_r, self.w_theta) >= 0, "loss weights must be >= 0"),
            (0 < self.val_fraction < 1, "val_fraction must be in (0, 1)"),
            (self.select in SELECT, f"select must be one of {list(SELECT)}"),
            (self.symmetry in SYMMETRIES, f"symmetry must be one of {list(SYMMETRIES)}"),
            (self.init in INITS, f"init must be one of {list(INITS)}"),
            (self.tau_loss in TAU_LOSSES, f"tau_loss must be one of {list(TAU_LOSSES)}"),
            (self.tau_floor_s > 0, "tau_floor_s must be > 0"),
            (self.threads >= 0 and self.workers >= 0, "threads and workers must be >= 0"),
            (self.keep_gb >= 0, "keep_gb must be >= 0"),
            (self.max_minutes >= 0, "max_minutes must be >= 0"),
            (self.lr_schedule in SCHEDULES, f"lr_schedule must be one of {list(SCHEDULES)}"),
            (self.lr_schedule != "budget" or self.max_minutes > 0,
             'lr_schedule "budget" needs max_minutes > 0'),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(f"train config: {message}")

    def to_dict(self) -> dict[str, Any]:
        return plain(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "train config") -> TrainConfig:
        return build(cls, d, where)


# What the presets share, for a 45-minute budget on a 2-core CPU (each choice was made on
# validation recordings, never the test set; the measurements: CHANGELOG.md, "Training
# presets"): lr 1e-3 with a cosine decay to 5 %, because the paper's 1e-4 learns too little in
# the epochs that fit; the relative τ error (floor 10 ms, weight 0.3), which keeps the τ head's
# validation error steady instead of oscillating; all eight symmetries ("d4"), so that each
# recording counts eightfold (exact for the ball, a slight bend of the dart's drop); batch 64,
# not the paper's 160, because a CPU epoch is minutes long and a step costs nearly the same per
# example at either size, so the smaller batch gives several times the optimizer steps; and the
# decompressed shards kept in memory (sparse, up to 8 GB) for the later epochs, since
# rebuilding a batch from them is several times cheaper than decompressing it again.
_CPU = {"lr": 1e-3, "lr_final_fraction": 0.05, "symmetry": "d4", "tau_loss": "mse_rel",
        "tau_floor_s": 0.01, "w_tau": 0.3, "max_minutes": 45.0, "batch_size": 64,
        "keep_gb": 8.0}

PRESETS: dict[str, TrainConfig] = {
    # The decay is planned over the epochs that fit in the 45 minutes (at most 60), so it ends
    # inside the budget however fast the machine is. Coordinate maps let the heads place a far
    # dart inside a cell. The data it is sized for: the model card (profiles/models/README.md).
    "dart": TrainConfig(epochs=60, **{**_CPU, "lr_schedule": "budget"},
                        model=ModelOverrides(coord_channels=2)),
    # The decay is planned over the epochs that fit in the 45 minutes (at most 60), re-planned
    # from the mean epoch time, because a ball epoch's time varies with the machine's load and
    # a fixed plan cut by the cap leaves the learning rate high. τ reaches 0.35 s, hence the
    # larger τ unit. The τ loss is the mean absolute relative error (a median's loss, like the
    # metric), read through exp (a step of the head is the same relative change of τ at 10 ms
    # as at 300 ms) at full weight (at 0.3 the τ term was a small part of the loss and the τ
    # error near impact lagged the looming baseline's); 8 soft-argmax keypoints keep the
    # sub-cell position the pools drop. At inference the mean over the mirrors and the half
    # turn ("d2", trained on all eight): most of the gain of all eight ("d4") for half its
    # inference time, which the ball's 3 ms step on a 2-core CPU needs.
    "ball": TrainConfig(epochs=60, **{**_CPU, "tau_loss": "l1_rel", "w_tau": 1.0,
                                      "lr_schedule": "budget"},
                        model=ModelOverrides(tau_scale_s=0.2, tau_output="exp", coord_channels=2,
                                             keypoints=8, ensemble="d2")),
    # CI: a narrow network and a small batch so a few hundred examples train in seconds.
    "quick": TrainConfig(epochs=4, batch_size=32, lr=1e-3, val_fraction=0.25, workers=0,
                         max_minutes=1.5,
                         model=ModelOverrides(stem_channels=8, widths=(8, 8, 16, 16, 16),
                                              head_channels=8, hidden=32, coord_channels=2)),
}


def preset(name: str) -> TrainConfig:
    if name not in PRESETS:
        raise ConfigError(f"no training preset {name!r}; known: {sorted(PRESETS)}")
    return PRESETS[name]


def default_preset(profile_name: str) -> str:
    return profile_name if profile_name in PRESETS else "dart"


def apply_overrides(cfg: TrainConfig, items: list[str]) -> TrainConfig:
    """``["train.lr=3e-4", "model.hidden=96"]`` -> a new config (``edge_ttc.overrides``; the
    flat ``lr=3e-4`` is read the same); unknown keys and bad values raise ConfigError."""
    return overrides.apply(cfg, items, ROOT)


def known_keys() -> list[str]:
    return list(overrides.keys(TrainConfig, ROOT))


def load_config_file(path: str) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            text = fh.read()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read train config: {exc.strerror}") from None
    try:
        return tomllib.loads(text.decode()) if path.endswith(".toml") else json.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: not a valid train config: {exc}") from None
