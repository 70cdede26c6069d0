"""The dataset as torch sees it: examples from the compressed shards, with bounded memory.

    ds = ShardDataset("data/dart", "train", sources=train_recordings)
    sampler = ShardBatchSampler(ds, 160, shuffle=True, seed=0, rank=rank, world=world)
    loader = torch.utils.data.DataLoader(ds, batch_sampler=sampler)
    for epoch in range(n):
        sampler.set_epoch(epoch)
        for x, tau_s, r_bin, theta_bin in loader: ...

A shard's ``x`` is decompressed whole when first touched and kept in a small LRU cache, so
random access over the whole set would decompress a shard per example. The sampler therefore
walks the shards in groups of ``open_shards``: shard order shuffled per epoch, examples shuffled
within a group (a group mixes several recordings, since every shard already does). A batch that
straddles two groups touches at most both, so a cache of ``2 * open_shards`` shards (the
default) never thrashes: memory stays at about 2 · open_shards · shard_examples · C·H·W bytes
(8 · 128 · 1.15 MB ≈ 1.2 GB for the dart defaults) whatever the dataset's size. With DataLoader
workers each worker holds its own cache.

Decompressing a shard costs about as much CPU as the training step that uses it, every epoch,
on the same two cores. So a shard, once decompressed, is also kept in sparse form (the flat
positions and values of its non-zero bytes: a readout is mostly zeros, 1-10 % set) while the
kept ones fit in ``keep_gb``; later epochs rebuild its examples from that, several times faster
and byte-identical. Beyond the budget, shards go through the LRU cache as before.

Under DDP every rank gets its own shards (round robin over the shuffled order) and the same
number of batches (a rank with fewer examples repeats some of its own).
"""

from __future__ import annotations

import math
import os
from collections import OrderedDict
from collections.abc import Iterable, Iterator

import numpy as np
import torch

from edge_ttc.dataset import DatasetError, open_dataset


class ShardDataset(torch.utils.data.Dataset):
    """Examples of one split: ``[i] -> (x uint8 (C, H, W), tau_s float32, r_bin int64,
    theta_bin int64)`` as tensors. ``sources`` keeps only the examples of those recordings
    (whole recordings: a validation split by recording); ``.sources`` is the base recording of
    each kept example."""

    def __init__(self, data: str | os.PathLike, split: str, sources: Iterable[str] | None = None,
                 cache_shards: int = 8, keep_gb: float = 0.0):
        self.reader = open_dataset(data)
        self.split = split
        self.paths = self.reader.shards(split)
        labels = [self.reader.load_shard(p, ["source", "tau_s", "r_bin", "theta_bin"])
                  for p in self.paths]
        sizes = [lab["source"].size for lab in labels]
        shard = np.repeat(np.arange(len(sizes)), sizes)
        row = np.concatenate([np.arange(n) for n in sizes]) if sizes else np.zeros(0, np.int64)
        src = np.concatenate([lab["source"] for lab in labels]) if sizes else np.zeros(0, "<U1")
        keep = np.ones(src.size, bool)
        if sources is not None:
            wanted = {str(s) for s in sources}
            unknown = wanted - set(src.tolist())
            if unknown:
                raise DatasetError(f"{data}: no {split} examples of {sorted(unknown)}")
            keep = np.isin(src, sorted(wanted))
        self.shard_of = shard[keep]
        self.row_of = row[keep]
        self.sources = src[keep]
        cat = {k: np.concatenate([lab[k] for lab in labels]) if sizes else np.zeros(0)
               for k in ("tau_s", "r_bin", "theta_bin")}
        self.tau_s = cat["tau_s"].astype(np.float32)[keep]
        self.r_bin = cat["r_bin"].astype(np.int64)[keep]
        self.theta_bin = cat["theta_bin"].astype(np.int64)[keep]
        self.cache_shards = max(int(cache_shards), 1)
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self.keep_bytes = int(max(float(keep_gb), 0.0) * 1e9)
        self.kept_bytes = 0
        self._kept: dict[int, SparseShard] = {}

    def __len__(self) -> int:
        return int(self.shard_of.size)

    def __getitem__(self, i: int):
        k, j = int(self.shard_of[i]), int(self.row_of[i])
        kept = self._kept.get(k)
        x = torch.from_numpy(kept.example(j) if kept is not None else self._x(k)[j].copy())
        return (x, torch.tensor(self.tau_s[i]), torch.tensor(self.r_bin[i]),
                torch.tensor(self.theta_bin[i]))

    def _x(self, k: int) -> np.ndarray:
        if k in self._cache:
            self._cache.move_to_end(k)
            return self._cache[k]
        x = self.reader.load_shard(self.paths[k], ["x"])["x"]
        self._cache[k] = x
        if self.kept_bytes < self.keep_bytes:
            kept = SparseShard(x)
            if self.kept_bytes + kept.nbytes <= self.keep_bytes:
                self._kept[k] = kept
                self.kept_bytes += kept.nbytes
        while len(self._cache) > self.cache_shards:
            self._cache.popitem(last=False)
        return x

    @property
    def open_shards(self) -> int:
        """Shards whose tensors are in memory now."""
        return len(self._cache)


class SparseShard:
    """One shard's (N, C, H, W) uint8 tensors as the positions and values of their non-zero
    bytes; ``example(j)`` rebuilds example j exactly."""

    def __init__(self, x: np.ndarray):
        self.shape, self.dtype = x.shape[1:], x.dtype
        self.size = int(np.prod(self.shape))
        flat = np.ascontiguousarray(x).reshape(-1)
        if flat.size >= 2**32:
            raise ValueError(f"a shard of {flat.size} bytes is too large to keep sparse")
        pos = np.flatnonzero(flat)
        self.val = flat[pos]
        self.start = np.searchsorted(pos, np.arange(x.shape[0] + 1) * self.size)
        self.pos = pos.astype(np.uint32)  # the shard's flat position: < 2**32, checked above
        self.nbytes = self.pos.nbytes + self.val.nbytes + self.start.nbytes

    def example(self, j: int) -> np.ndarray:
        out = np.zeros(self.size, self.dtype)
        a, b = self.start[j], self.start[j + 1]
        out[self.pos[a:b] - np.uint32(j * self.size)] = self.val[a:b]
        return out.reshape(self.shape)


class ShardBatchSampler(torch.utils.data.Sampler):
    """Batches of dataset indices that visit the shards ``open_shards`` at a time."""

    def __init__(self, dataset: ShardDataset, batch_size: int, shuffle: bool, seed: int,
                 rank: int = 0, world: int = 1, open_shards: int = 4, drop_last: bool = False):
        if batch_size < 1 or open_shards < 1:
            raise ValueError("batch_size and open_shards must be >= 1")
        if not 0 <= rank < world:
            raise ValueError(f"rank {rank} outside world {world}")
        self.dataset, self.batch_size, self.shuffle = dataset, int(batch_size), bool(shuffle)
        self.seed, self.rank, self.world = int(seed), int(rank), int(world)
        self.open_shards, self.drop_last = int(open_shards), bool(drop_last)
        self.epoch = 0
        shard = dataset.shard_of
        self._members = {int(k): np.flatnonzero(shard == k) for k in np.unique(shard)}

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def _rank_orders(self) -> list[np.ndarray]:
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(self.epoch,)))
        shards = sorted(self._members)
        if self.shuffle:
            shards = [shards[i] for i in rng.permutation(len(shards))]
        orders = []
        for r in range(self.world):
            mine = shards[r::self.world]
            parts = []
            for g in range(0, len(mine), self.open_shards):
                idx = np.concatenate([self._members[k] for k in mine[g:g + self.open_shards]])
                parts.append(rng.permutation(idx) if self.shuffle else idx)
            orders.append(np.concatenate(parts) if parts else np.zeros(0, np.int64))
        return orders

    def _n_batches(self, lengths: list[int]) -> int:
        if self.drop_last:
            return min(lengths) // self.batch_size
        return math.ceil(max(lengths) / self.batch_size) if max(lengths) else 0

    def __iter__(self) -> Iterator[list[int]]:
        orders = self._rank_orders()
        n = self._n_batches([o.size for o in orders])
        mine = orders[self.rank]
        if mine.size == 0:
            return
        want = n * self.batch_size if (self.drop_last or self.world > 1) else mine.size
        if mine.size < want:  # DDP: every rank takes as many steps; repeat some of ours
            mine = np.concatenate([mine, np.resize(mine, want - mine.size)])
        mine = mine[:want]
        for b in range(0, mine.size, self.batch_size):
            yield mine[b:b + self.batch_size].tolist()

    def rank_examples(self) -> int:
        """Examples this rank's epoch yields (under DDP every rank is padded to the same
        number of batches, so the ranks together see more than the set holds)."""
        orders = self._rank_orders()
        mine = orders[self.rank]
        if mine.size == 0:
            return 0
        n = self._n_batches([o.size for o in orders])
        return n * self.batch_size if (self.drop_last or self.world > 1) else int(mine.size)

    def __len__(self) -> int:
        lengths = [o.size for o in self._rank_orders()]
        if not lengths or not lengths[self.rank]:
            return 0
        return self._n_batches(lengths)
