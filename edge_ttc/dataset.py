"""Training datasets: recordings -> augmented, balanced filterbank tensors in compressed shards.

    edge-ttc dataset --profile dart --recordings sims/dart --out data/dart --augment 4 --seed 0

The recordings are split 80/20 **by recording** (seeded; the split is written down), each
training recording gets ``augment`` copies from the balancer (``augment.plan_variants``: a
rotation about the optical axis and a small parallax-correct shift each, aimed so that the
4 × 12 (R, θ) cells fill evenly), the test recordings ``test_augment`` copies of their own.
Every variant's events go through the one filterbank kernel (``filterbank.FilterBank``, the
runtime's class), so the tensor of an unaugmented example is byte for byte what the runtime
makes of the same recording (docs/design.md §3).

Which readouts: every readout boundary b with t_first_event < b < T_impact, i.e. from the
object's first events to the impact (``labels.readout_times``). Each flight then gives τ evenly
over its whole length, so τ in the dataset spreads like the flights do (uniform up to the
shortest flight, thinning out to the longest), the late readouts after the object has left
the view included (flagged ``in_view`` False, as the paper's evaluation keeps them).
``readout_stride`` keeps every k-th of them.

Layout::

    DATA/plan.json                 arguments, split, every variant, the shard assignment
    DATA/shards/<split>-<k>.npz    x uint8 (n, C, H, W) and the labels of n examples
    DATA/shards/<split>-<k>.json   written after its npz: the shard is complete (sha256, bytes)
    DATA/summary.json              counts per split, cell, bin, τ interval; profile; commands
    DATA/build.json                timings of the last run (kept out of summary.json, whose
                                   sha256 is the dataset hash, so a rebuild hashes the same)

Resumable: a rerun with the same arguments builds only the shards that are missing; other
arguments are refused. Shards are deterministic (the zip members carry a fixed date), so a
rebuilt shard is byte-identical. ``open_dataset(DATA)`` reads it all without torch.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edge_ttc import atomic, overrides
from edge_ttc.bins import N_R_BINS, N_THETA_BINS
from edge_ttc.errors import ConfigError, EdgeTTCError
from edge_ttc.hashing import file_sha256
from edge_ttc.profiles import Profile, load_profile, profile_from_dict

FORMAT = "edge-ttc dataset 1"
SPLITS = ("train", "test")
LABEL_KEYS = ("tau_s", "r_bin", "theta_bin", "t_us", "impact_x_m", "impact_y_m", "r_m",
              "theta_deg", "in_view", "source", "variant")


class DatasetError(EdgeTTCError):
    """A dataset cannot be built or read (bad recordings, a conflicting DATA folder, ...)."""


@dataclass(frozen=True)
class DatasetConfig:
    """How a dataset is made; every field is recorded in plan.json and summary.json."""

    # augmented copies per training recording (the originals come too); 4 makes the dart
    # reference (36 shots, 29 for training) ~5 600 training examples, the paper's ~6 000
    augment: int = 4
    test_augment: int = 0  # ... per test recording
    seed: int = 0
    test_fraction: float = 0.2
    readout_stride: int = 1  # every k-th readout from the first events to the impact
    shard_examples: int = 128  # about this many examples per shard (a variant is never split)
    margin_px: float = 3.0  # object / background split: distance to the projected outline
    r_max_m: float = 0.2  # targets of the open last R bin lie below this
    jitter_m: float = 0.01  # radial spread of the targets around the recording's own R
    density: bool = True  # rescale event counts to the moved flight (augment.py)
    time_jitter_us: float = 0.0
    drop: float = 0.0
    noise_hz: float = 0.0
    # Per augmented copy (never the originals, which stay byte-identical to the runtime's
    # tensors), drawn from the copy's seed: the sensor-side edits of ``augment.sensor_edits``.
    thin_max: float = 0.0  # drop each event with probability U[0, thin_max]
    noise_hz_max: float = 0.0  # extra background activity, U[0, noise_hz_max] per pixel
    hot_pixels_max: int = 0  # U{0..max} hot pixels at 10-1000 Hz (log-uniform) each
    swap_polarity: float = 0.0  # probability of exchanging ON and OFF
    compress_level: int = 6  # zlib level of the shards (6: what np.savez_compressed uses)

    def __post_init__(self) -> None:
        if self.augment < 0 or self.test_augment < 0:
            raise ConfigError("augment and test_augment must be >= 0")
        if not 0 < self.test_fraction < 1:
            raise ConfigError(f"test_fraction must be in (0, 1), got {self.test_fraction}")
        if self.readout_stride < 1 or self.shard_examples < 1:
            raise ConfigError("readout_stride and shard_examples must be >= 1")
        if not 0 <= self.compress_level <= 9:
            raise ConfigError(f"compress_level must be 0..9, got {self.compress_level}")
        if not 0 <= self.thin_max < 1 or not 0 <= self.swap_polarity <= 1:
            raise ConfigError("thin_max must be in [0, 1), swap_polarity in [0, 1]")
        if self.noise_hz_max < 0 or not 0 <= self.hot_pixels_max <= 10000:
            raise ConfigError("noise_hz_max must be >= 0, hot_pixels_max in [0, 10000]")

    def sensor_edits(self, variant_seed: int, original: bool) -> dict:
        """A copy's draw of the sensor-side edits (``Augmentation`` fields); none for an
        original."""
        if original:
            return {}
        rng = np.random.default_rng(np.random.SeedSequence(int(variant_seed),
                                                           spawn_key=(0xDE15,)))
        thin, noise, swap = rng.uniform(0.0, self.thin_max), rng.uniform(), rng.random()
        hot, rate = int(rng.integers(0, self.hot_pixels_max + 1)), math.exp(
            rng.uniform(math.log(10.0), math.log(1000.0)))
        return {"thin": thin, "hot_pixels": hot, "hot_rate_hz": rate if hot else 0.0,
                "swap_polarity": bool(swap < self.swap_polarity),
                "noise_hz": self.noise_hz + noise * self.noise_hz_max}

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def with_overrides(self, items: Sequence[str]) -> DatasetConfig:
        """``["dataset.readout_stride=2", ...]`` applied and checked (``edge_ttc.overrides``;
        the flat ``readout_stride=2`` is read the same)."""
        return overrides.apply(self, items, "dataset")


# -- planning ----------------------------------------------------------------------------------
def find_recordings(folder: str | os.PathLike) -> list[Path]:
    """The recording folders of a set: those listed in its index.json, or else every
    sub-folder holding a recording.json (sorted by name)."""
    root = Path(folder)
    if not root.is_dir():
        what = "a file" if root.is_file() else "no such recordings folder"
        raise DatasetError(f"{root}: {what}; expected a folder of recordings (edge-ttc simulate "
                           "--out, or recording assemble)")
    index = root / "index.json"
    if index.is_file():
        try:
            names = [r["name"] for r in json.loads(index.read_text())["recordings"]]
        except (ValueError, KeyError, TypeError) as exc:
            raise DatasetError(f"{index}: not a recording set index ({exc!r})") from None
        recs = [root / n for n in names]
    else:
        recs = sorted(p for p in root.iterdir() if (p / "recording.json").is_file())
    if not recs:
        raise DatasetError(f"{root}: no recordings (folders with recording.json) inside")
    for r in recs:
        for name in ("recording.json", "trajectory.csv", "events.raw"):
            if not (r / name).is_file():
                raise DatasetError(f"{r}: not a recording folder (no {name})")
    return sorted(recs, key=lambda p: p.name)


def split_recordings(names: Sequence[str], seed: int,
                     test_fraction: float) -> dict[str, list[str]]:
    """Whole recordings to train and test: a seeded shuffle of the sorted names; the test
    split gets round(test_fraction · n) of them, at least one when there are two or more."""
    names = sorted(names)
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(0x5B11,)))
    order = [names[i] for i in rng.permutation(len(names))]
    n_test = min(max(round(test_fraction * len(names)), 1), len(names) - 1)
    n_test = n_test if len(names) >= 2 else 0
    return {"train": sorted(order[n_test:]), "test": sorted(order[:n_test])}


def make_plan(recordings: str | os.PathLike, profile: Profile, cfg: DatasetConfig) -> dict:
    """Everything the build does, decided up front: split, variants, shards."""
    from edge_ttc.augment import Base, plan_variants
    from edge_ttc.labels import GroundTruth, LabelError, readout_times

    recs = find_recordings(recordings)
    truths, times, digests = {}, {}, {}
    for r in recs:
        try:
            truth = GroundTruth.from_folder(r)
            _check_geometry(truth, profile, r)
            # A throw whose object never made an event (it flew past the field of view) has
            # no readouts to learn from: it is left out and listed, not an error.
            t = (np.empty(0, np.int64) if truth.t_first_event_us is None
                 else readout_times(truth, profile, cfg.readout_stride))
        except LabelError as exc:
            raise DatasetError(str(exc)) from None
        truths[r.name], times[r.name] = truth, t
        digests[r.name] = file_sha256(r / "recording.json")
    empty = sorted(n for n, t in times.items() if t.size == 0)
    usable = [n for n in truths if times[n].size]
    splits = split_recordings(usable, cfg.seed, cfg.test_fraction)
    variants, shards = {}, {}
    for k, split in enumerate(SPLITS):
        n_aug = cfg.augment if split == "train" else cfg.test_augment
        bases = [Base(n, truths[n].impact.x_m, truths[n].impact.y_m, int(times[n].size))
                 for n in splits[split]]
        seed = int(np.random.SeedSequence(int(cfg.seed), spawn_key=(0xDA7A, k))
                   .generate_state(1)[0])
        plan = plan_variants(bases, n_aug, seed, r_max_m=cfg.r_max_m, jitter_m=cfg.jitter_m)
        variants[split] = [v.to_dict() for v in plan]
        shards[split] = _pack(plan, cfg.shard_examples, seed)
    return {
        "format": FORMAT + " plan",
        "recordings": str(Path(recordings).resolve()),
        "recording_sha256": digests,
        "skipped": {n: "no readout between the object's first events (if any) and the impact"
                    for n in empty},
        "profile": profile.to_dict(),
        "config": cfg.to_dict(),
        "splits": splits,
        "variants": variants,
        "shards": shards,
    }


def _check_geometry(truth, profile: Profile, where: Path) -> None:
    cam, sensor = truth.camera, profile.sensor
    if (cam.width, cam.height) != (sensor.width, sensor.height):
        raise DatasetError(f"{where}: a {cam.width}x{cam.height} sensor, but profile "
                           f"{profile.name!r} is for {sensor.width}x{sensor.height}")


def _pack(plan, per_shard: int, seed: int) -> list[list[int]]:
    """Shards as lists of variant indices: variants in a seeded random order, cut when the
    next would pass ``per_shard`` examples, so a shard mixes several recordings."""
    order = np.random.default_rng(seed).permutation(len(plan))
    shards: list[list[int]] = []
    current: list[int] = []
    count = 0
    for i in order.tolist():
        n = plan[i].n_examples
        if current and count + n > per_shard:
            shards.append(current)
            current, count = [], 0
        current.append(i)
        count += n
    if current:
        shards.append(current)
    return shards


# -- building ----------------------------------------------------------------------------------
Progress = Callable[[int, int, str], None]


def build_dataset(recordings: str | os.PathLike, out: str | os.PathLike,
                  profile: str | os.PathLike | Profile, cfg: DatasetConfig, workers: int = 1,
                  progress: Progress | None = None, command: str | None = None) -> dict:
    """Build (or finish building) the dataset in ``out``; returns its summary. ``command``
    (the invocation as typed) goes to build.json: summary.json has the canonical one."""
    profile = load_profile(profile)
    out = Path(out)
    t0 = time.perf_counter()
    plan = make_plan(recordings, profile, cfg)
    _adopt_plan(out, plan)
    jobs = [(split, k) for split in SPLITS for k in range(len(plan["shards"][split]))]
    todo = [j for j in jobs if not _done(out, *j)]
    n_new = sum(_shard_examples(plan, *j) for j in todo)
    t_plan = time.perf_counter() - t0
    _run_jobs(out, plan, todo, workers, progress)
    t_build = time.perf_counter() - t0 - t_plan
    summary = summarise(out, plan)
    text = json.dumps(summary, indent=2) + "\n"
    _atomic_write(out / "summary.json", text.encode())
    build = {"command": command, "plan_s": t_plan, "build_s": t_build,
             "shards_built": len(todo),
             "shards_total": len(jobs), "examples_built": n_new, "workers": workers,
             "examples_per_s": n_new / t_build if t_build > 0 and n_new else None}
    _atomic_write(out / "build.json", (json.dumps(build, indent=2) + "\n").encode())
    return summary


def _adopt_plan(out: Path, plan: dict) -> None:
    path = out / "plan.json"
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except ValueError:
            raise DatasetError(f"{path}: unreadable; remove {out} to start again") from None
        if old != json.loads(json.dumps(plan)):
            diff = sorted(k for k in set(old) | set(plan) if old.get(k) != _plain(plan.get(k)))
            raise DatasetError(f"{out} holds a dataset made differently (differs in: "
                               f"{', '.join(diff)}); use another --out or remove it")
        return
    if out.exists() and any(out.iterdir()):
        raise DatasetError(f"{out}: not empty and not a dataset folder (no plan.json)")
    (out / "shards").mkdir(parents=True, exist_ok=True)
    _atomic_write(path, (json.dumps(plan, indent=2) + "\n").encode())


def _plain(value):
    return json.loads(json.dumps(value))


def shard_name(split: str, k: int) -> str:
    return f"{split}-{k:05d}"


def _done(out: Path, split: str, k: int) -> bool:
    base = out / "shards" / shard_name(split, k)
    return base.with_suffix(".json").is_file() and base.with_suffix(".npz").is_file()


def _shard_examples(plan: dict, split: str, k: int) -> int:
    return sum(plan["variants"][split][i]["n_examples"] for i in plan["shards"][split][k])


def _run_jobs(out: Path, plan: dict, todo, workers: int, progress: Progress | None) -> None:
    total = sum(_shard_examples(plan, *j) for j in todo)
    done = 0
    args = [(str(out), plan, split, k) for split, k in todo]
    if progress:
        progress(0, total, "")
    if workers <= 1 or len(todo) <= 1:
        for a in args:
            info = build_shard(*a)
            done += info["n"]
            if progress:
                progress(done, total, info["file"])
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("spawn")  # fresh interpreters: no forked numba or thread state
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = [pool.submit(build_shard, *a) for a in args]
        for fut in as_completed(futures):
            info = fut.result()
            done += info["n"]
            if progress:
                progress(done, total, info["file"])


def build_shard(out: str, plan: dict, split: str, k: int) -> dict:
    """Render one shard: every variant's events through the filterbank, labels per readout."""
    from edge_ttc.augment import Variant, augment, object_mask
    from edge_ttc.events import read_events
    from edge_ttc.labels import GroundTruth, labels_at, readout_times

    profile = profile_from_dict(plan["profile"], where=f"{out}/plan.json")
    cfg = DatasetConfig(**plan["config"])
    variants = [Variant.from_dict(plan["variants"][split][i]) for i in plan["shards"][split][k]]
    n = sum(v.n_examples for v in variants)
    x = np.empty((n, *profile.filterbank.shape), np.uint8)
    cols: dict[str, list] = {key: [] for key in LABEL_KEYS}
    root = Path(plan["recordings"])
    cache: dict[str, tuple] = {}
    row = 0
    for v in variants:
        if v.source not in cache:
            folder = root / v.source
            truth = GroundTruth.from_folder(folder)
            events = read_events(folder / "events.raw")
            cache = {v.source: (truth, events, object_mask(truth, events, cfg.margin_px))}
        truth, events, mask = cache[v.source]
        edits = cfg.sensor_edits(v.seed, v.variant == "orig")
        noise_hz = edits.pop("noise_hz", cfg.noise_hz)
        aug = v.augmentation(cfg.time_jitter_us, cfg.drop, noise_hz, **edits)
        name = f"{v.source}/{v.variant}"
        ev, moved = augment(truth, events, aug, margin_px=cfg.margin_px, density=cfg.density,
                            mask=mask, variant=name)
        times = readout_times(truth, profile, cfg.readout_stride)
        if times.size != v.n_examples:
            raise DatasetError(f"{root / v.source}: changed since the plan was made "
                               f"({times.size} readouts, planned {v.n_examples})")
        tensors_at(ev, profile, times, out=x[row:row + times.size])
        lab = labels_at(moved, times, profile)
        for key in LABEL_KEYS[:-2]:
            cols[key].append(lab[key])
        cols["source"].append(np.full(times.size, v.source))
        cols["variant"].append(np.full(times.size, v.variant))
        row += times.size
    arrays = {"x": x, **{key: np.concatenate(cols[key]) for key in LABEL_KEYS}}
    for key, dtype in SHARD_DTYPES.items():
        arrays[key] = arrays[key].astype(dtype)
    base = Path(out) / "shards" / shard_name(split, k)
    digest, size = write_npz(base.with_suffix(".npz"), arrays, cfg.compress_level)
    info = {"file": f"shards/{base.name}.npz", "split": split, "n": n, "sha256": digest,
            "bytes": size}
    _atomic_write(base.with_suffix(".json"), (json.dumps(info, indent=2) + "\n").encode())
    return info


SHARD_DTYPES = {"tau_s": np.float32, "r_bin": np.int64, "theta_bin": np.int64,
                "t_us": np.int64, "impact_x_m": np.float32, "impact_y_m": np.float32,
                "r_m": np.float32, "theta_deg": np.float32, "in_view": np.bool_,
                "source": np.str_, "variant": np.str_}


def tensors_at(events: np.ndarray, profile: Profile, times: np.ndarray,
               out: np.ndarray | None = None) -> np.ndarray:
    """The filterbank readouts at boundaries ``times`` (sorted, on the readout grid), through
    the runtime's streaming ``FilterBank``. A boundary before the first event reads the
    zero state; one after the last event the state decayed so far, as the runtime sees it."""
    from edge_ttc.filterbank import FilterBank

    fb = FilterBank(profile)
    n = times.size
    if out is None:
        out = np.empty((n, *fb.shape), np.uint8)
    out[:n] = 0
    if n == 0:
        return out
    slot = {int(t): i for i, t in enumerate(times.tolist())}

    def sink(t_us: int, tensor: np.ndarray) -> None:
        i = slot.get(t_us)
        if i is not None:
            out[i] = tensor

    last = int(times[-1])
    upto = int(np.searchsorted(events["t"], last, side="left"))  # a readout at b sees t < b
    fb.ingest(events[:upto], on_readout=sink, skip_before_us=int(times[0]))
    fb.advance(last, on_readout=sink)
    return out


def write_npz(path: Path, arrays: dict[str, np.ndarray], level: int = 6) -> tuple[str, int]:
    """An ``np.load``-able .npz with deflated members of a fixed date (so equal arrays give
    equal bytes), written atomically; returns (sha256, size in bytes)."""
    with atomic.replacing(path) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED,
                             compresslevel=level) as zf:
            for name, a in arrays.items():
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                # A member opened from a ZipInfo takes its own level, not the archive's; the
                # attribute is private (3.13 adds compress_level and keeps this one as an alias).
                info._compresslevel = level
                with zf.open(info, "w", force_zip64=True) as f:
                    np.lib.format.write_array(f, np.ascontiguousarray(a), allow_pickle=False)
        digest = file_sha256(tmp)
    return digest, path.stat().st_size


def _atomic_write(path: Path, data: bytes) -> None:
    atomic.write_bytes(path, data)


# -- the summary ---------------------------------------------------------------------------------
def tau_edges(max_tau_s: float) -> list[float]:
    """τ intervals to count in: the paper's (10 ms for the dart, 100 ms for the ball)."""
    step = 0.01 if max_tau_s <= 0.1 else 0.1
    return [round(step * i, 6) for i in range(math.ceil(max_tau_s / step) + 1)]


def summarise(out: Path, plan: dict) -> dict:
    from edge_ttc.augment import Variant, cell_histogram

    labels = {s: _split_labels(out, plan, s) for s in SPLITS}
    max_tau = max((float(lab["tau_s"].max()) for lab in labels.values() if lab["n"]),
                  default=0.0)
    edges = tau_edges(max_tau)
    summary: dict[str, Any] = {"format": FORMAT, "splits": plan["splits"]}
    summary["examples"] = {s: labels[s]["n"] for s in SPLITS}
    cells = {s: _cells(labels[s]) for s in SPLITS}
    summary["cells"] = {s: cells[s].tolist() for s in SPLITS}
    summary["cells_before"] = {
        s: cell_histogram([Variant.from_dict(v) for v in plan["variants"][s]
                           if v["variant"] == "orig"]).tolist() for s in SPLITS}
    summary["balance"] = {s: _balance(cells[s]) for s in SPLITS}
    summary["per_bin"] = {s: {
        "r_bin": np.bincount(labels[s]["r_bin"], minlength=N_R_BINS).tolist(),
        "theta_bin": np.bincount(labels[s]["theta_bin"], minlength=N_THETA_BINS).tolist()}
        for s in SPLITS}
    bins = edges if len(edges) > 1 else [0.0, 0.01]
    summary["per_tau"] = {"edges_s": bins, **{
        s: np.histogram(labels[s]["tau_s"], bins=bins)[0].tolist() for s in SPLITS}}
    summary["in_view"] = {s: int(labels[s]["in_view"].sum()) for s in SPLITS}
    summary["variants"] = {s: len(plan["variants"][s]) for s in SPLITS}
    summary["shards"] = {s: [json.loads((out / "shards" / f"{shard_name(s, k)}.json")
                                        .read_text())
                             for k in range(len(plan["shards"][s]))] for s in SPLITS}
    total = sum(i["bytes"] for s in SPLITS for i in summary["shards"][s])
    n_all = sum(summary["examples"].values())
    summary["bytes"] = {"shards": total, "per_example": total / n_all if n_all else None}
    summary["skipped"] = plan["skipped"]
    summary["examples_are"] = ("every readout boundary b (readout_stride apart) with "
                               "t_first_event < b < T_impact; tensors of each variant's events "
                               "through filterbank.FilterBank; labels from labels.labels_at")
    summary["arrays"] = {"x": "uint8 (n, C, H, W), CHW", **{
        k: np.dtype(v).name if v is not np.str_ else "str" for k, v in SHARD_DTYPES.items()}}
    summary["profile"] = plan["profile"]
    summary["config"] = plan["config"]
    summary["commands"] = _commands(plan)
    summary["recording_sha256"] = plan["recording_sha256"]
    return summary


def _split_labels(out: Path, plan: dict, split: str) -> dict:
    keys = ("tau_s", "r_bin", "theta_bin", "in_view")
    parts: dict[str, list] = {k: [] for k in keys}
    for k in range(len(plan["shards"][split])):
        with np.load(out / "shards" / f"{shard_name(split, k)}.npz") as z:
            for key in keys:
                parts[key].append(z[key])
    lab = {key: np.concatenate(v) if v else np.zeros(0) for key, v in parts.items()}
    lab["r_bin"] = lab["r_bin"].astype(np.int64)
    lab["theta_bin"] = lab["theta_bin"].astype(np.int64)
    lab["n"] = int(lab["tau_s"].size)
    return lab


def _cells(lab: dict) -> np.ndarray:
    h = np.zeros((N_R_BINS, N_THETA_BINS), np.int64)
    np.add.at(h, (lab["r_bin"], lab["theta_bin"]), 1)
    return h


def _balance(cells: np.ndarray) -> dict:
    fair = cells.sum() / cells.size
    if fair == 0:
        return {"fair_share": 0.0, "min_ratio": None, "max_ratio": None, "within_0.5_2": False}
    lo, hi = cells.min() / fair, cells.max() / fair
    return {"fair_share": float(fair), "min_ratio": round(float(lo), 4),
            "max_ratio": round(float(hi), 4), "within_0.5_2": bool(lo >= 0.5 and hi <= 2.0)}


def _commands(plan: dict) -> dict:
    cfg = plan["config"]
    defaults = DatasetConfig().to_dict()
    sets = [f"--set {k}={_toml(v)}" for k, v in cfg.items()
            if k not in ("augment", "test_augment", "seed") and v != defaults[k]]
    canonical = " ".join([
        "edge-ttc dataset", f"--profile {plan['profile']['name']}",
        f"--recordings {plan['recordings']}", "--out DATA", f"--augment {cfg['augment']}",
        f"--seed {cfg['seed']}", *([f"--test-augment {cfg['test_augment']}"]
                                   if cfg["test_augment"] else []), *sets])
    out: dict[str, Any] = {"dataset": canonical, "seed": cfg["seed"]}
    index = Path(plan["recordings"]) / "index.json"
    if index.is_file():
        try:
            ix = json.loads(index.read_text())
            out["recordings"] = {"simulator_version": ix.get("simulator_version"),
                                 "object": ix.get("object"), "count": ix.get("count"),
                                 "seed": ix.get("seed"),
                                 "simulate": f"edge-ttc simulate --object {ix.get('object')} "
                                             f"--count {ix.get('count')} --seed {ix.get('seed')}"
                                             " (config: index.json)"}
        except ValueError:
            pass
    return out


def _toml(v) -> str:
    return ("true" if v else "false") if isinstance(v, bool) else repr(v)


# -- reading ---------------------------------------------------------------------------------
class DatasetReader:
    """A built dataset: its summary, profile and shards (numpy only, no torch)."""

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        path = self.folder / "summary.json"
        if not path.is_file():
            raise DatasetError(f"{self.folder}: not a dataset folder (no summary.json)")
        try:
            self.summary = json.loads(path.read_text())
        except ValueError as exc:
            raise DatasetError(f"{path}: not valid JSON ({exc})") from None
        if self.summary.get("format") != FORMAT:
            raise DatasetError(f"{path}: format {self.summary.get('format')!r}, expected "
                               f"{FORMAT!r}")
        self.profile = profile_from_dict(self.summary["profile"], where=str(path))

    def shards(self, split: str) -> list[Path]:
        return [self.folder / s["file"] for s in self._shard_info(split)]

    def shard_sizes(self, split: str) -> list[int]:
        return [int(s["n"]) for s in self._shard_info(split)]

    def n_examples(self, split: str) -> int:
        return int(self.summary["examples"][self._check(split)])

    def load_shard(self, path: str | os.PathLike, keys: Sequence[str] | None = None) -> dict:
        """The arrays of one shard (``keys``: only those; 'x' is the one that costs)."""
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in (keys or z.files)}
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
            raise DatasetError(f"{path}: unreadable shard ({exc})") from None

    def sources(self, split: str) -> np.ndarray:
        """The base recording of every example of the split, in shard order."""
        parts = [self.load_shard(p, ["source"])["source"] for p in self.shards(split)]
        return np.concatenate(parts) if parts else np.zeros(0, "<U1")

    def _shard_info(self, split: str) -> list[dict]:
        return self.summary["shards"][self._check(split)]

    def _check(self, split: str) -> str:
        if split not in SPLITS:
            raise DatasetError(f"split must be one of {list(SPLITS)}, got {split!r}")
        return split


def open_dataset(folder: str | os.PathLike) -> DatasetReader:
    return DatasetReader(folder)
