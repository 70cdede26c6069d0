"""The training progress bar's total is what the ranks together will count (issue 27: under
torchrun it counted 2080 of 1830, every rank's padded examples against the set's size)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("torch", reason="the training sampler needs the [train] extra")


@pytest.mark.parametrize("world", [1, 2, 3])
def test_rank_examples_times_world_is_what_the_bar_counts(world):
    from edge_ttc.train.data import ShardBatchSampler

    sizes = [40, 7, 23, 61, 5, 18, 33]  # uneven shards: DDP pads the shorter ranks
    ds = SimpleNamespace(shard_of=np.repeat(np.arange(len(sizes)), sizes))
    samplers = [ShardBatchSampler(ds, 16, True, 3, rank=k, world=world) for k in range(world)]
    counted = [sum(len(b) for b in s) for s in samplers]
    assert len(set(counted)) == 1  # every rank takes as many steps
    assert all(s.rank_examples() == n for s, n in zip(samplers, counted, strict=True))
    if world == 1:
        assert counted[0] == sum(sizes)
    else:
        assert counted[0] * world >= sum(sizes)
