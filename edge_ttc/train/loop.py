"""Training: shards -> TTCNet, with validation on held-out *training recordings*, resumable.

    train(data="DATA", out="ckpt.pt", profile="dart", config=preset("dart"))

- loss = w_tau · MSE(τ) + w_r · CE(R) + w_theta · CE(θ) (``TrainConfig`` says the units), Adam;
- the training split of DATA is split again **by recording** (never by sample) into the part
  that trains and a validation part that picks the best epoch (``select``);
- every random choice derives from ``(seed, epoch)``, so a resumed run is the run it resumes;
- per epoch: ``<out>.metrics.csv`` and ``.metrics.json`` (losses, validation metrics, time),
  ``<out>.last.pt`` (the resumable state) and, when the epoch is the best so far, ``out``;
- distributed data parallel under ``torchrun`` (gloo on CPU, NCCL on GPUs): the global batch is
  split between the processes, gradients are averaged, rank 0 validates and writes.
"""

from __future__ import annotations

import ctypes
import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import torch
from torch.nn import functional as F

from edge_ttc import atomic
from edge_ttc.decision import decide, r_cost, theta_cost
from edge_ttc.errors import EdgeTTCError
from edge_ttc.hashing import file_sha256
from edge_ttc.train.checkpoint import save_checkpoint
from edge_ttc.train.config import TrainConfig
from edge_ttc.train.metrics import core_metrics, paper_targets
from edge_ttc.train.model import ModelConfig, TTCNet
from edge_ttc.train.symmetry import Symmetry, check_profile

# Validation metrics that make up the "score" selection criterion.
SCORE_KEYS = ("ttc_median_pct", "theta_err_deg", "r_err_mm")
# Training config fields a resumed run may change (they do not change what is learned).
RESUMABLE_CHANGES = ("epochs", "max_minutes", "workers", "threads", "keep_gb")


class TrainError(EdgeTTCError):
    """Training cannot start or continue (bad data folder, mismatched profile, bad resume)."""


@dataclass
class TrainResult:
    out: Path
    best_epoch: int
    history: list[dict[str, Any]] = field(default_factory=list)
    stopped_early: bool = False


@dataclass(frozen=True)
class Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def dist_env() -> Dist:
    """The process's place in a ``torchrun`` job (a single process without one)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return Dist(int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0")))


def dataset_hash(data: str | os.PathLike) -> str:
    return file_sha256(Path(data) / "summary.json")


def split_by_recording(sources, val_fraction: float, seed: int) -> tuple[list[str], list[str]]:
    """(training recordings, validation recordings): whole recordings, chosen by ``seed``."""
    uniq = sorted({str(s) for s in sources})
    if len(uniq) < 2:
        raise TrainError(f"the training split holds {len(uniq)} recording(s); at least 2 are "
                         "needed to hold one out for validation")
    perm = np.random.default_rng(seed).permutation(len(uniq))
    n_val = min(max(1, round(val_fraction * len(uniq))), len(uniq) - 1)
    val = sorted(uniq[i] for i in perm[:n_val])
    return sorted(set(uniq) - set(val)), val


def model_config(cfg: TrainConfig, profile) -> ModelConfig:
    c, h, w = profile.filterbank.shape
    if h != w:
        raise TrainError(f"profile {profile.name!r}: the network needs a square crop, got {w}x{h}")
    return ModelConfig(in_channels=c, input_size=h, **dataclasses.asdict(cfg.model))


def init_weights(model: TTCNet, how: str) -> TTCNet:
    """He-normal weights and zero biases for every convolution and linear layer (the integer
    stem included: its int8 rounding is per channel, so the scale of the weights is free)."""
    if how == "torch":
        return model
    for m in model.modules():
        weight = getattr(m, "weight", None)
        if isinstance(weight, torch.nn.Parameter) and weight.dim() >= 2:
            torch.nn.init.kaiming_normal_(weight, nonlinearity="relu")
            if getattr(m, "bias", None) is not None:
                torch.nn.init.zeros_(m.bias)
    if model.config.coord_channels:
        # Coordinates are dense and of size 1 where the stem's features are sparse and small:
        # their weights start at zero, so the network starts as the one without them and
        # learns how much position to use.
        torch.nn.init.zeros_(model.coord_conv.weight)
    return model


def loss_terms(outputs, tau, r_bin, theta_bin, cfg: TrainConfig, tau_unit_s: float):
    """(total loss, (τ term, R term, θ term)) for one batch."""
    tau_hat, r_logits, theta_logits = outputs
    if cfg.tau_loss == "mse":
        err = (tau_hat - tau) / tau_unit_s
    else:
        err = (tau_hat - tau) / tau.clamp_min(cfg.tau_floor_s)
    l_tau = err.abs().mean() if cfg.tau_loss == "l1_rel" else (err * err).mean()
    l_r = F.cross_entropy(r_logits, r_bin)
    l_theta = F.cross_entropy(theta_logits, theta_bin)
    return cfg.w_tau * l_tau + cfg.w_r * l_r + cfg.w_theta * l_theta, (l_tau, l_r, l_theta)


def lr_at(cfg: TrainConfig, epoch: int, planned: int | None = None) -> float:
    """Cosine from lr (first epoch) to lr × lr_final_fraction (epoch ``planned`` − 1, by default
    ``cfg.epochs`` − 1); constant at lr_final_fraction 1.0."""
    n = cfg.epochs if planned is None else planned
    if n <= 1 or cfg.lr_final_fraction >= 1.0:
        return cfg.lr
    c = 0.5 * (1.0 + math.cos(math.pi * min(epoch, n - 1) / (n - 1)))
    return cfg.lr * (cfg.lr_final_fraction + (1.0 - cfg.lr_final_fraction) * c)


def planned_epochs(cfg: TrainConfig, history: list[dict]) -> int:
    """How many epochs the run trains: ``cfg.epochs``, or with ``lr_schedule = "budget"`` as
    many as fit in ``max_minutes`` at the mean epoch time so far (validation and saving
    included), at most ``cfg.epochs``. Before the first epoch nothing is known: ``cfg.epochs``."""
    if cfg.lr_schedule != "budget" or not history:
        return cfg.epochs
    mean_s = float(history[-1]["elapsed_s"]) / len(history)
    return max(1, min(cfg.epochs, int(60.0 * cfg.max_minutes // max(mean_s, 1e-9))))


def selection_score(metrics: dict[str, float], profile_name: str) -> float:
    """Sum of the three validation errors, each in units of the paper's test figure (so they
    weigh alike); lower is better. The paper's figures are units here, not targets."""
    ref = paper_targets(profile_name)
    return float(sum(metrics[k] / ref[k] for k in SCORE_KEYS))


class Progress:
    """A one-line progress bar with running losses on stderr (a line per 5 % when not a tty)."""

    def __init__(self, total: int, label: str, stream: TextIO | None = None, enabled=True):
        self.total, self.label, self.enabled = max(total, 1), label, enabled
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.start = time.perf_counter()
        self.done = 0
        self._last_tenth = -1

    def update(self, n: int, text: str) -> None:
        self.done += n
        if not self.enabled:
            return
        frac = min(self.done / self.total, 1.0)
        step = int(frac * 20)
        if not self.tty and step == self._last_tenth and self.done < self.total:
            return
        self._last_tenth = step
        elapsed = time.perf_counter() - self.start
        eta = elapsed / frac - elapsed if frac > 0 else 0.0
        bar = "#" * int(24 * frac) + "-" * (24 - int(24 * frac))
        line = (f"{self.label} [{bar}] {self.done}/{self.total} {text} "
                f"{elapsed:.0f}s eta {eta:.0f}s")
        end = "\n" if not self.tty or self.done >= self.total else ""
        print(("\r" if self.tty else "") + line, end=end, file=self.stream, flush=True)


M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc mallopt parameters (malloc.h)


def keep_freed_memory() -> bool:
    """Let glibc keep freed blocks for reuse instead of returning them to the kernel.

    Every training step allocates and frees tensors of tens of MB (a batch's stem patches are
    64 MB as float). Above its default 32 MB mmap threshold glibc maps each one afresh and
    unmaps it on free, so every step pays a page fault per 4 KB touched: one step on a
    64-example batch took 136 ms with the defaults and 95 ms with these settings, the same
    thing jemalloc or tcmalloc do for torch on CPU. Costs nothing in peak memory (the blocks
    are reused, and DataLoader workers, forked later, inherit the setting). False where the
    C library is not glibc.
    """
    try:
        libc = ctypes.CDLL("libc.so.6")
        ok = libc.mallopt(M_MMAP_THRESHOLD, 1 << 30) and libc.mallopt(M_TRIM_THRESHOLD, 1 << 31)
    except (OSError, AttributeError):
        return False
    return bool(ok)


def _loader(dataset, sampler, workers: int):
    return torch.utils.data.DataLoader(dataset, batch_sampler=sampler, num_workers=workers,
                                       persistent_workers=workers > 0)


def _to(device, *tensors):
    return [t.to(device, non_blocking=True) for t in tensors]


@torch.no_grad()
def validate(model: TTCNet, loader, cfg: TrainConfig, device, tau_unit_s: float,
             decision: str = "min_risk") -> dict:
    """Losses and the paper's metrics over the validation examples, the bins read by
    ``decision`` as evaluation and the runtime read them (``edge_ttc.decision``)."""
    model.eval()
    sums, n = np.zeros(4), 0
    rows: dict[str, list[np.ndarray]] = {k: [] for k in
                                         ("tau", "tau_hat", "r", "r_hat", "th", "th_hat")}
    for x, tau, r, th in loader:
        x, tau, r, th = _to(device, x, tau, r, th)
        out = model(x)
        total, parts = loss_terms(out, tau, r, th, cfg, tau_unit_s)
        b = int(tau.shape[0])
        sums += b * np.array([float(total), *(float(p) for p in parts)])
        n += b
        for key, v in (("tau", tau), ("tau_hat", out[0]), ("r", r), ("th", th)):
            rows[key].append(v.detach().cpu().numpy())
        rows["r_hat"].append(decide(torch.softmax(out[1], 1).cpu().numpy(), r_cost(), decision))
        rows["th_hat"].append(decide(torch.softmax(out[2], 1).cpu().numpy(), theta_cost(),
                                     decision))
    model.train()
    if n == 0:
        raise TrainError("the validation part holds no examples")
    cat = {k: np.concatenate(v) for k, v in rows.items()}
    m = core_metrics(cat["tau"], cat["tau_hat"], cat["r"], cat["r_hat"], cat["th"], cat["th_hat"])
    loss = sums / n
    return {"val_loss": loss[0], "val_loss_tau": loss[1], "val_loss_r": loss[2],
            "val_loss_theta": loss[3], "val_ttc_median_pct": m["ttc_median_pct"],
            "val_theta_err_deg": m["theta_err_deg"], "val_r_err_mm": m["r_err_mm"],
            "val_examples": n}


def is_complete(out: str | os.PathLike) -> bool:
    """Whether a training run to ``out`` finished (its log says so, not just a checkpoint)."""
    log = side_paths(Path(out))["json"]
    try:
        return bool(json.loads(log.read_text()).get("completed")) and Path(out).is_file()
    except (OSError, ValueError):
        return False


def side_paths(out: Path) -> dict[str, Path]:
    stem = out.with_suffix("")
    return {"last": Path(f"{stem}.last.pt"), "csv": Path(f"{stem}.metrics.csv"),
            "json": Path(f"{stem}.metrics.json")}


def write_log(paths: dict[str, Path], history: list[dict], header: dict) -> None:
    keys: list[str] = []
    for row in history:
        keys += [k for k in row if k not in keys]
    lines = [",".join(keys)]
    for row in history:
        lines.append(",".join(_csv(row.get(k, "")) for k in keys))
    _atomic_write(paths["csv"], "\n".join(lines) + "\n")
    _atomic_write(paths["json"], json.dumps({**header, "epochs": history}, indent=2) + "\n")


def _csv(v: Any) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def _atomic_write(path: Path, text: str) -> None:
    atomic.write_text(path, text)


class Trainer:
    """One training run (one process of it, under DDP); ``run()`` does the epochs."""

    def __init__(self, data, out, profile, cfg: TrainConfig, device: str = "cpu",
                 resume: bool = False, log: TextIO | None = None, command: list[str] | None = None):
        from edge_ttc.dataset import open_dataset
        from edge_ttc.profiles import load_profile, profile_from_dict

        self.dist = dist_env()
        self.cfg, self.log = cfg, log or sys.stderr
        self.data, self.out = Path(data), Path(out)
        if not (self.data / "summary.json").is_file():
            raise TrainError(f"{self.data}: not a dataset folder (no summary.json)")
        reader = open_dataset(self.data)
        self.profile = profile_from_dict(reader.summary["profile"], where=str(self.data))
        if profile is not None:  # the dataset knows its profile; a given one must agree
            _check_same_profile(self.profile, load_profile(profile), self.data)
        check_profile(self.profile, cfg.symmetry)
        self.symmetry = Symmetry(cfg.symmetry)
        self.paths = side_paths(self.out)
        self.device = self._device(device)
        self.command = command or sys.argv
        self._setup_process()
        self._setup_data()
        torch.manual_seed(cfg.seed)  # the initial weights are part of the seeded run
        self.model = init_weights(TTCNet(model_config(cfg, self.profile)), cfg.init)
        self.init_sha256: str | None = None
        if cfg.init_from:
            self._warm_start(cfg.init_from)
        self.model.to(self.device)
        self.tau_unit_s = self.model.config.tau_scale_s
        self.opt = torch.optim.Adam(self.model.parameters(), lr=cfg.lr,
                                    weight_decay=cfg.weight_decay)
        self.history: list[dict[str, Any]] = []
        self.start_epoch, self.best, self.best_epoch, self.elapsed0 = 0, math.inf, -1, 0.0
        if resume:
            self._resume()
        self.net = self.model
        if self.dist.world > 1:
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.net = torch.nn.parallel.DistributedDataParallel(self.model, device_ids=ids)

    # -- set-up ----------------------------------------------------------------------------
    def _device(self, name: str) -> torch.device:
        if name == "cuda":
            if not torch.cuda.is_available():
                raise TrainError("--device cuda: no CUDA device is available to torch")
            return torch.device("cuda", self.dist.local_rank % torch.cuda.device_count())
        if name != "cpu":
            raise TrainError(f"--device must be cpu or cuda, got {name!r}")
        return torch.device("cpu")

    def _setup_process(self) -> None:
        threads = self.cfg.threads or max(1, (os.cpu_count() or 1) // self.dist.world)
        torch.set_num_threads(threads)
        keep_freed_memory()
        if self.dist.world > 1 and not torch.distributed.is_initialized():
            backend = "nccl" if self.device.type == "cuda" else "gloo"
            torch.distributed.init_process_group(backend=backend)
        if self.cfg.batch_size % self.dist.world:
            raise TrainError(f"batch_size {self.cfg.batch_size} does not split evenly between "
                             f"{self.dist.world} processes")

    def _setup_data(self) -> None:
        from edge_ttc.train.data import ShardBatchSampler, ShardDataset

        cfg, d = self.cfg, self.dist
        everything = ShardDataset(self.data, "train")
        self.train_sources, self.val_sources = split_by_recording(
            everything.sources, cfg.val_fraction, cfg.seed)
        share = len(self.train_sources) / max(len(self.train_sources) + len(self.val_sources), 1)
        self.train_set = ShardDataset(self.data, "train", sources=self.train_sources,
                                      keep_gb=cfg.keep_gb * share)
        self.val_set = ShardDataset(self.data, "train", sources=self.val_sources,
                                    keep_gb=cfg.keep_gb * (1 - share))
        if len(self.train_set) == 0:
            raise TrainError(f"{self.data}: no training examples")
        per_rank = cfg.batch_size // d.world
        self.sampler = ShardBatchSampler(self.train_set, per_rank, shuffle=True, seed=cfg.seed,
                                         rank=d.rank, world=d.world)
        self.loader = _loader(self.train_set, self.sampler, cfg.workers)
        val_sampler = ShardBatchSampler(self.val_set, cfg.batch_size, shuffle=False,
                                        seed=cfg.seed)
        self.val_loader = _loader(self.val_set, val_sampler, 0)

    def _header(self) -> dict[str, Any]:
        return {
            "format": "edge-ttc training log 1",
            "data": str(self.data), "dataset_hash": dataset_hash(self.data),
            "profile": self.profile.name, "train_config": self.cfg.to_dict(),
            "model_config": self.model.config.to_dict(),
            "split": {"train": self.train_sources, "val": self.val_sources},
            "examples": {"train": len(self.train_set), "val": len(self.val_set)},
            "world_size": self.dist.world, "device": str(self.device),
            "torch": torch.__version__, "command": list(self.command),
            "init_sha256": self.init_sha256,
        }

    def _meta(self, epoch: int) -> dict[str, Any]:
        h = self._header()
        row = next((r for r in self.history if r["epoch"] == epoch + 1), {})
        return {**{k: h[k] for k in ("dataset_hash", "data", "train_config", "split",
                                      "examples", "world_size", "device", "torch", "command")},
                "epoch": epoch + 1, "validation": {k: v for k, v in row.items()
                                               if k.startswith("val")}}

    def _warm_start(self, path: str) -> None:
        from edge_ttc.train.checkpoint import load_checkpoint

        ckpt = load_checkpoint(path)
        mine, theirs = self.model.config.to_dict(), ckpt.config.to_dict()
        # the ensemble is how a network is read out, not part of its weights
        diff = sorted(k for k in mine if k != "ensemble" and mine[k] != theirs.get(k))
        if diff:
            raise TrainError(f"{path}: a different network than this run builds "
                             f"({', '.join(diff)} differ); it cannot start this run")
        self.model.load_state_dict(ckpt.model.state_dict())
        self.init_sha256 = ckpt.sha256
        if self.dist.main:
            print(f"train: warm start from {path} (sha256 {ckpt.sha256[:12]})", file=self.log)

    # -- resume ----------------------------------------------------------------------------
    def _resume(self) -> None:
        last = self.paths["last"]
        if not last.is_file():
            print(f"train: nothing to resume at {last}; starting at epoch 1", file=self.log)
            return
        try:
            raw = torch.load(last, map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises many kinds on a bad file
            raise TrainError(f"{last}: not a readable torch checkpoint "
                             f"({exc.__class__.__name__}); remove it to start afresh") from None
        if not isinstance(raw, dict) or not {"meta", "state_dict", "optimizer", "history",
                                             "epoch"} <= set(raw):
            raise TrainError(f"{last}: not an edge-ttc training checkpoint (no optimizer "
                             "state to resume from); remove it to start afresh")
        meta = json.loads(raw.get("meta", "{}"))
        if meta.get("dataset_hash") != dataset_hash(self.data):
            raise TrainError(f"{last}: was trained on another dataset than {self.data} "
                             "(summary.json differs); start afresh without --resume")
        old = dict(meta.get("train_config", {}))
        new = self.cfg.to_dict()
        diff = sorted(k for k in set(old) | set(new)
                      if k not in RESUMABLE_CHANGES and old.get(k) != new.get(k))
        if diff:
            raise TrainError(f"{last}: cannot resume with a different training config "
                             f"({', '.join(diff)} changed)")
        self.model.load_state_dict(raw["state_dict"])
        self.opt.load_state_dict(raw["optimizer"])
        self.history = json.loads(raw["history"])
        self.start_epoch = int(raw["epoch"]) + 1
        self.best, self.best_epoch = float(raw["best"]), int(raw["best_epoch"])
        self.elapsed0 = float(raw["elapsed_s"])
        if self.dist.main:
            print(f"train: resumed {last} after epoch {self.start_epoch} "
                  f"(best so far: epoch {self.best_epoch + 1})", file=self.log)

    # -- epochs ----------------------------------------------------------------------------
    def _train_epoch(self, epoch: int, planned: int) -> dict[str, float]:
        cfg, d = self.cfg, self.dist
        for g in self.opt.param_groups:
            g["lr"] = lr_at(cfg, epoch, planned)
        if hasattr(self.sampler, "set_epoch"):
            self.sampler.set_epoch(epoch)
        torch.manual_seed(cfg.seed * 100_003 + epoch)
        gen = torch.Generator().manual_seed(cfg.seed * 7_919 + epoch * 31 + d.rank)
        self.net.train()
        # The bar counts every rank's examples (b * world), so its total does too.
        bar = Progress(self.sampler.rank_examples() * d.world, f"epoch {epoch + 1}/{planned}",
                       self.log, enabled=d.main)
        sums = torch.zeros(5, dtype=torch.float64)
        run = None
        for x, tau, r, th in self.loader:
            x, th = self.symmetry(x, th, gen)
            x, tau, r, th = _to(self.device, x, tau, r, th)
            total, parts = loss_terms(self.net(x), tau, r, th, cfg, self.tau_unit_s)
            self.opt.zero_grad(set_to_none=True)
            total.backward()
            self.opt.step()
            vals = torch.stack([total, *parts]).detach().cpu().double().numpy()
            b = int(tau.shape[0])
            sums += torch.tensor([*(b * vals), b], dtype=torch.float64)
            run = vals if run is None else 0.9 * run + 0.1 * vals
            bar.update(b * d.world, f"loss {run[0]:.4f} (tau {run[1]:.4f} R {run[2]:.3f} "
                                    f"theta {run[3]:.3f})")
        if d.world > 1:
            torch.distributed.all_reduce(sums)
        n = max(float(sums[4]), 1.0)
        return {"train_loss": float(sums[0]) / n, "train_loss_tau": float(sums[1]) / n,
                "train_loss_r": float(sums[2]) / n, "train_loss_theta": float(sums[3]) / n,
                "train_examples": int(sums[4])}

    def _save(self, epoch: int, elapsed: float) -> None:
        profile = self.profile.to_dict()
        extra = {"optimizer": self.opt.state_dict(), "epoch": epoch, "best": self.best,
                 "best_epoch": self.best_epoch, "elapsed_s": elapsed,
                 "history": json.dumps(self.history)}
        if self.best_epoch == epoch:
            save_checkpoint(self.out, self.model, profile, self._meta(epoch))
        save_checkpoint(self.paths["last"], self.model, profile, self._meta(epoch), extra)
        write_log(self.paths, self.history, {**self._header(), "best_epoch": self.best_epoch + 1})

    def run(self) -> TrainResult:
        cfg, d = self.cfg, self.dist
        t0 = time.perf_counter()
        stopped = False
        if d.main:
            self.out.parent.mkdir(parents=True, exist_ok=True)
            print(f"train: {len(self.train_set)} examples from {len(self.train_sources)} "
                  f"recordings, validation {len(self.val_set)} from {len(self.val_sources)}; "
                  f"{d.world} process(es) on {self.device}, batch {cfg.batch_size}",
                  file=self.log, flush=True)
        for epoch in range(self.start_epoch, cfg.epochs):
            planned = self._planned_epochs()
            if epoch >= planned:
                stopped = True
                if d.main:
                    print(f"train: {cfg.max_minutes:g} minutes fit {planned} epochs at the mean "
                          f"epoch time so far; stopping (the log records it)", file=self.log)
                break
            t_epoch = time.perf_counter()
            row: dict[str, Any] = {"epoch": epoch + 1, "lr": lr_at(cfg, epoch, planned),
                                   "planned_epochs": planned}
            row.update(self._train_epoch(epoch, planned))
            if d.main:
                row.update(validate(self.model, self.val_loader, cfg, self.device,
                                    self.tau_unit_s, self.profile.smoother.decision))
                row["val_score"] = selection_score(
                    {k: row[f"val_{k}"] for k in SCORE_KEYS}, self.profile.name)
                key = row["val_score"] if cfg.select == "score" else row["val_loss"]
                if key < self.best:
                    self.best, self.best_epoch = key, epoch
                row["epoch_s"] = time.perf_counter() - t_epoch
                elapsed = self.elapsed0 + time.perf_counter() - t0
                row["elapsed_s"] = elapsed
                row["best"] = self.best_epoch == epoch
                self.history.append(row)
                self._save(epoch, elapsed)
                print(_epoch_line(row), file=self.log, flush=True)
            stopped = self._time_is_up(t0) and epoch + 1 < cfg.epochs
            if stopped:
                if d.main:
                    print(f"train: max_minutes ({cfg.max_minutes:g}) reached after epoch "
                          f"{epoch + 1}; stopping (the log records it)", file=self.log)
                break
        if d.world > 1:
            torch.distributed.barrier()
        if d.main:  # "completed" tells a resuming caller (ablate) that nothing is left to do
            write_log(self.paths, self.history, {**self._header(),
                                                 "best_epoch": self.best_epoch + 1,
                                                 "completed": True,
                                                 "stopped_at_max_minutes": stopped})
        return TrainResult(self.out, self.best_epoch + 1, self.history, stopped)

    def _planned_epochs(self) -> int:
        if self.cfg.lr_schedule != "budget":
            return self.cfg.epochs  # a fixed plan: nothing to agree on between processes
        n = torch.tensor([float(planned_epochs(self.cfg, self.history))])
        if self.dist.world > 1:
            torch.distributed.broadcast(n, 0)  # only the main process keeps the history
        return int(n[0])

    def _time_is_up(self, t0: float) -> bool:
        flag = torch.tensor([0.0])
        if self.cfg.max_minutes and self.dist.main:
            flag[0] = float(self.elapsed0 + time.perf_counter() - t0 > 60 * self.cfg.max_minutes)
        if self.dist.world > 1:
            torch.distributed.broadcast(flag, 0)  # every process stops after the same epoch
        return bool(flag[0])


def _epoch_line(row: dict) -> str:
    star = " *" if row["best"] else ""
    return (f"epoch {row['epoch']}: train loss {row['train_loss']:.4f} | val loss "
            f"{row['val_loss']:.4f}, tau {row['val_ttc_median_pct']:.1f} %, theta "
            f"{row['val_theta_err_deg']:.1f} deg, R {row['val_r_err_mm']:.1f} mm "
            f"({row['epoch_s']:.0f} s){star}")


def _check_same_profile(data_profile, asked, where: Path) -> None:
    from edge_ttc.runtime.contract import profile_part

    a, b = profile_part(data_profile), profile_part(asked)
    for key in a:
        if a[key] != b[key]:
            raise TrainError(f"{where}: the dataset was rendered with profile "
                             f"{data_profile.name!r} whose {key!r} differs from --profile "
                             f"{asked.name!r}'s; pass the dataset's profile")


def train(data, out, profile, config: TrainConfig, device: str = "cpu", resume: bool = False,
          log: TextIO | None = None, command: list[str] | None = None) -> TrainResult:
    trainer = Trainer(data, out, profile, config, device, resume, log, command)
    try:
        return trainer.run()
    finally:
        if trainer.dist.world > 1 and torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()
