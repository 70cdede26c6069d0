"""The dataset builder, its reader and the torch Dataset: split by recording, no leakage, the
runtime's tensors, labels of the moved flights, balance, resumable and deterministic builds."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from edge_ttc.augment import Variant
from edge_ttc.cli import main as cli
from edge_ttc.dataset import (
    DatasetConfig,
    DatasetError,
    build_dataset,
    open_dataset,
    split_recordings,
)
from edge_ttc.events import read_events
from edge_ttc.filterbank import render
from edge_ttc.labels import labels_at, load_truth
from edge_ttc.profiles import load_profile
from edge_ttc.sim import SimConfig, simulate_set, with_noise

PROFILE = load_profile("dart")
SMALL = DatasetConfig(augment=2, seed=4, readout_stride=3, shard_examples=24)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    out = tmp_path_factory.mktemp("recs")
    simulate_set(SimConfig(object="dart"), 6, 17, out)  # default noise: a realistic stream
    return out


@pytest.fixture(scope="module")
def data(recordings, tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "dart"
    build_dataset(recordings, out, "dart", SMALL)
    return out


def all_labels(reader, split):
    parts = [reader.load_shard(p, [k for k in ("source", "variant", "t_us", "tau_s", "r_bin",
                                                "theta_bin", "impact_x_m", "impact_y_m")])
             for p in reader.shards(split)]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def test_summary_counts_add_up(data):
    s = json.loads((data / "summary.json").read_text())
    for key in ("splits", "examples", "cells", "per_bin", "per_tau", "profile", "commands"):
        assert key in s
    assert s["profile"] == PROFILE.to_dict()
    for split in ("train", "test"):
        n = s["examples"][split]
        assert n == sum(sh["n"] for sh in s["shards"][split]) > 0
        assert np.sum(s["cells"][split]) == n
        assert sum(s["per_bin"][split]["r_bin"]) == n == sum(s["per_bin"][split]["theta_bin"])
        assert sum(s["per_tau"][split]) == n
    assert len(s["splits"]["test"]) == 1 and len(s["splits"]["train"]) == 5  # 80/20 of 6
    assert "--augment 2 --seed 4" in s["commands"]["dataset"]
    assert "readout_stride=3" in s["commands"]["dataset"]
    assert s["commands"]["recordings"]["seed"] == 17
    assert s["bytes"]["per_example"] > 0


def test_no_recording_or_augmentation_of_it_is_in_both_splits(data):
    reader = open_dataset(data)
    s = reader.summary
    train, test = set(s["splits"]["train"]), set(s["splits"]["test"])
    assert not train & test and len(train | test) == 6
    src_train = set(all_labels(reader, "train")["source"].tolist())
    src_test = set(all_labels(reader, "test")["source"].tolist())
    assert src_train == train and src_test == test  # every variant stays with its recording
    assert not src_train & src_test
    assert set(reader.sources("train").tolist()) == train


def test_split_is_by_recording_and_seeded():
    names = [f"r{i:03d}" for i in range(36)]
    a = split_recordings(names, 1, 0.2)
    assert len(a["test"]) == 7 and len(a["train"]) == 29  # the dart reference: 29 / 7
    assert a == split_recordings(list(reversed(names)), 1, 0.2)  # order does not matter
    assert a != split_recordings(names, 2, 0.2)
    assert split_recordings(["a"], 1, 0.2) == {"train": ["a"], "test": []}


def test_shards_hold_the_contract_arrays(data):
    reader = open_dataset(data)
    z = reader.load_shard(reader.shards("train")[0])
    n = z["x"].shape[0]
    assert z["x"].dtype == np.uint8 and z["x"].shape == (n, 20, 112, 112)
    want = {"tau_s": np.float32, "r_bin": np.int64, "theta_bin": np.int64, "t_us": np.int64,
            "impact_x_m": np.float32, "impact_y_m": np.float32}
    for k, dt in want.items():
        assert z[k].dtype == dt and z[k].shape == (n,), k
    assert z["source"].dtype.kind == "U" and z["variant"].dtype.kind == "U"
    assert reader.n_examples("train") == sum(reader.shard_sizes("train"))
    with np.load(reader.shards("train")[0]) as plain:  # np.load as is, no pickle
        assert sorted(plain.files) == sorted(z)


def test_unaugmented_tensors_are_the_runtimes_byte_for_byte(data, recordings):
    """The one rule of docs/design.md §3: training tensors == render() of the same events."""
    reader = open_dataset(data)
    for split in ("train", "test"):
        for path in reader.shards(split):
            z = reader.load_shard(path)
            orig = np.flatnonzero(z["variant"] == "orig")
            if orig.size:
                break
        src = z["source"][orig[0]]
        rows = orig[z["source"][orig] == src]
        events = read_events(recordings / src / "events.raw")
        t_us, x = render(events, PROFILE)
        pick = np.searchsorted(t_us, z["t_us"][rows])
        assert np.array_equal(t_us[pick], z["t_us"][rows])
        assert np.array_equal(x[pick], z["x"][rows])
        assert z["x"][rows].any()


def test_labels_are_those_of_the_moved_flights(data, recordings):
    reader = open_dataset(data)
    plan = json.loads((data / "plan.json").read_text())
    lab = all_labels(reader, "train")
    seen_aug = 0
    for v in map(Variant.from_dict, plan["variants"]["train"]):
        rows = (lab["source"] == v.source) & (lab["variant"] == v.variant)
        assert rows.sum() == v.n_examples
        truth = load_truth(recordings / v.source).transformed(v.rotation_deg, v.shift_m)
        want = labels_at(truth, lab["t_us"][rows], PROFILE)
        assert np.allclose(lab["tau_s"][rows], want["tau_s"], atol=1e-6)
        assert np.array_equal(lab["r_bin"][rows], want["r_bin"])
        assert np.array_equal(lab["theta_bin"][rows], want["theta_bin"])
        assert np.allclose(lab["impact_x_m"][rows], v.impact_m[0], atol=1e-6)
        assert (want["r_bin"][0], want["theta_bin"][0]) == v.cell  # where the balancer aimed
        seen_aug += v.variant != "orig"
    assert seen_aug == 10


def test_augmented_tensors_differ_from_the_original(data):
    reader = open_dataset(data)
    for path in reader.shards("train"):
        z = reader.load_shard(path)
        for src in np.unique(z["source"]):
            vs = np.unique(z["variant"][z["source"] == src])
            if len(vs) > 1:
                a = z["x"][(z["source"] == src) & (z["variant"] == vs[0])]
                b = z["x"][(z["source"] == src) & (z["variant"] == vs[1])]
                assert not np.array_equal(a, b)
                return
    pytest.skip("no shard holds two variants of one recording")


def test_rerun_resumes_and_rebuilds_identical_bytes(data, recordings):
    s0 = (data / "summary.json").read_bytes()
    victim = data / "shards" / "train-00001.npz"
    digest = json.loads(victim.with_suffix(".json").read_text())["sha256"]
    victim.unlink()
    build_dataset(recordings, data, "dart", SMALL)
    assert json.loads(victim.with_suffix(".json").read_text())["sha256"] == digest
    assert (data / "summary.json").read_bytes() == s0  # the dataset hash is reproducible
    assert json.loads((data / "build.json").read_text())["shards_built"] == 1
    with pytest.raises(DatasetError, match="made differently"):
        build_dataset(recordings, data, "dart", DatasetConfig(augment=3, seed=4,
                                                              readout_stride=3))


def test_workers_do_not_change_the_result(recordings, tmp_path):
    cfg = DatasetConfig(augment=1, seed=9, readout_stride=8, shard_examples=8)
    one = build_dataset(recordings, tmp_path / "one", "dart", cfg, workers=1)
    two = build_dataset(recordings, tmp_path / "two", "dart", cfg, workers=2)
    digests = [[sh["sha256"] for sh in s["shards"]["train"]] for s in (one, two)]
    assert digests[0] == digests[1] and len(digests[0]) > 1
    assert (tmp_path / "one" / "summary.json").read_bytes() == (
        tmp_path / "two" / "summary.json").read_bytes()


def test_bad_input_is_one_line_at_the_cli(tmp_path, capsys, recordings):
    assert cli(["dataset", "--profile", "dart", "--recordings", str(tmp_path / "none"),
                "--out", str(tmp_path / "d"), "--augment", "1", "--seed", "0"]) == 2
    err = capsys.readouterr().err
    assert "no such recordings folder" in err and "Traceback" not in err
    assert cli(["dataset", "--profile", "dart", "--recordings", str(recordings),
                "--out", str(tmp_path / "d"), "--augment", "1", "--seed", "0",
                "--set", "bogus=1"]) == 2
    assert "--set bogus: unknown key" in capsys.readouterr().err
    assert cli(["dataset", "--profile", "ball", "--recordings", str(recordings),
                "--out", str(tmp_path / "d"), "--augment", "1", "--seed", "0",
                "--set", "readout_stride=1.5"]) == 2
    assert "--set dataset.readout_stride=1.5: expected an integer" in capsys.readouterr().err
    with pytest.raises(DatasetError, match="not a dataset folder"):
        open_dataset(tmp_path)


def test_cli_builds_and_reports_the_histograms(recordings, tmp_path, capsys):
    assert cli(["dataset", "--profile", "dart", "--recordings", str(recordings), "--out",
                str(tmp_path / "d"), "--augment", "1", "--seed", "2", "--set",
                "readout_stride=10"]) == 0
    err = capsys.readouterr().err
    assert "before balancing" in err and "after balancing" in err and "bytes/example" in err
    assert "examples" in err  # the progress bar


@pytest.mark.slow
def test_a_built_training_set_is_balanced(tmp_path):
    """Enough copies for two per cell on average: every cell within 0.5x-2x its fair share."""
    scale = float(os.environ.get("EDGE_TTC_SLOW_SCALE", "0.25"))
    n = max(12, round(36 * scale))
    recs = tmp_path / "recs"
    simulate_set(with_noise(SimConfig(object="dart"), "none"), n, 5, recs)
    n_aug = max(1, int(np.ceil(2 * 48 / (n - round(0.2 * n)))) - 1)
    cfg = DatasetConfig(augment=n_aug, seed=1, readout_stride=8, shard_examples=64)
    s = build_dataset(recs, tmp_path / "d", "dart", cfg)
    bal = s["balance"]["train"]
    assert bal["within_0.5_2"], (bal, s["cells"]["train"])
    before = np.array(s["cells_before"]["train"], float)
    assert before.min() == 0  # the originals alone leave cells empty


# -- torch ---------------------------------------------------------------------------------
def test_torch_dataset_and_sampler(data):
    torch = pytest.importorskip("torch")
    from edge_ttc.train.data import ShardBatchSampler, ShardDataset

    ds = ShardDataset(data, "train")
    assert len(ds) == open_dataset(data).n_examples("train")
    x, tau, r, th = ds[0]
    assert x.dtype == torch.uint8 and tuple(x.shape) == (20, 112, 112)
    assert tau.dtype == torch.float32 and r.dtype == torch.int64 and th.dtype == torch.int64
    some = sorted(set(ds.sources.tolist()))[:2]
    part = ShardDataset(data, "train", sources=some)
    assert set(part.sources.tolist()) == set(some) and 0 < len(part) < len(ds)

    sampler = ShardBatchSampler(ds, 16, shuffle=True, seed=3, open_shards=2)
    batches = list(sampler)
    assert len(batches) == len(sampler)
    flat = np.concatenate(batches)
    assert sorted(flat.tolist()) == list(range(len(ds)))  # each example once per epoch
    for b in batches:  # a batch touches the shards of at most two groups
        assert len(set(ds.shard_of[b].tolist())) <= 4
    sampler.set_epoch(1)
    assert np.concatenate(list(sampler)).tolist() != flat.tolist()
    loader = torch.utils.data.DataLoader(ds, batch_sampler=sampler)
    for xb, taub, _, _ in loader:
        assert xb.shape[1:] == (20, 112, 112) and xb.shape[0] == taub.shape[0]
        assert ds.open_shards <= ds.cache_shards

    ranks = [list(ShardBatchSampler(ds, 16, True, 3, rank=k, world=2)) for k in range(2)]
    assert len(ranks[0]) == len(ranks[1])  # DDP: the same number of steps on every rank
    seen = [set(np.concatenate(b).tolist()) for b in ranks]
    assert seen[0] | seen[1] == set(range(len(ds)))
    shards = [set(ds.shard_of[list(s)].tolist()) for s in seen]
    assert not shards[0] & shards[1]  # each rank reads its own shards

    val = list(ShardBatchSampler(ds, 16, shuffle=False, seed=0))
    assert np.concatenate(val).tolist() == list(range(len(ds)))


def test_kept_shards_give_the_same_bytes_within_their_budget(data):
    """ShardDataset(keep_gb=...): decompressed shards kept sparse rebuild every example byte
    for byte, and no shard is kept past the budget."""
    pytest.importorskip("torch")
    from edge_ttc.train.data import ShardDataset, SparseShard

    plain = ShardDataset(data, "train")
    kept = ShardDataset(data, "train", keep_gb=1.0)
    for _ in range(2):  # the second pass reads the kept shards
        for i in range(len(plain)):
            assert np.array_equal(kept[i][0].numpy(), plain[i][0].numpy())
    assert len(kept._kept) == len(kept.paths) and 0 < kept.kept_bytes <= kept.keep_bytes

    one = SparseShard(plain.reader.load_shard(plain.paths[0], ["x"])["x"]).nbytes
    tight = ShardDataset(data, "train", keep_gb=1.5 * one / 1e9)
    for i in range(len(tight)):
        assert np.array_equal(tight[i][0].numpy(), plain[i][0].numpy())
    assert len(tight._kept) == 1 and tight.kept_bytes <= tight.keep_bytes
    assert ShardDataset(data, "train")._kept == {}  # off by default


def test_a_sparse_shard_keeps_zeros_and_the_last_byte():
    from edge_ttc.train.data import SparseShard

    x = np.zeros((3, 2, 4, 4), np.uint8)
    x[0, 0, 0, 0], x[2, 1, 3, 3], x[1] = 7, 255, 1
    s = SparseShard(x)
    for j in range(3):
        assert np.array_equal(s.example(j), x[j])
    assert s.nbytes == 5 * np.count_nonzero(x) + s.start.nbytes  # uint32 place + uint8 value
