"""Training: configuration, the split by recording, the loss, and --quick end to end (the loss
falls, the logs are well formed, the checkpoint loads with weights_only), resume."""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch is in the [train] extra")

import train_util as U  # noqa: E402

from edge_ttc.cli import main as cli  # noqa: E402
from edge_ttc.errors import ConfigError  # noqa: E402
from edge_ttc.profiles import load_profile  # noqa: E402
from edge_ttc.train import config as C  # noqa: E402
from edge_ttc.train.checkpoint import load_checkpoint  # noqa: E402
from edge_ttc.train.loop import (  # noqa: E402
    TrainError,
    dataset_hash,
    init_weights,
    is_complete,
    loss_terms,
    lr_at,
    model_config,
    planned_epochs,
    side_paths,
    split_by_recording,
    train,
)


def test_presets_and_typed_overrides():
    paper = C.TrainConfig()  # the trainer's own defaults are the paper's
    assert (paper.batch_size, paper.lr, paper.tau_loss) == (160, 1e-4, "mse")
    for name in ("dart", "ball"):
        assert C.preset(name).batch_size == 64 and C.preset(name).max_minutes == 45
    cfg = C.apply_overrides(C.preset("quick"), ["lr=3e-4", "model.widths=[8,8,8,8,8]",
                                                "select=loss"])
    assert cfg.lr == 3e-4 and cfg.model.widths == (8, 8, 8, 8, 8) and cfg.select == "loss"
    assert C.TrainConfig.from_dict(cfg.to_dict()) == cfg
    for bad, match in (("lrr=1", "unknown key"), ("epochs=1.5", "integer"),
                       ("model.widths=[1,2]", "5 comma-separated values"),
                       ("select=best", "select"),
                       ("batch_size=0", "batch_size"), ("model.depth=3", "unknown key")):
        with pytest.raises(ConfigError, match=match):
            C.apply_overrides(C.preset("dart"), [bad])
    with pytest.raises(ConfigError, match="no training preset"):
        C.preset("huge")
    # the ball's inference ensemble travels from the preset into the model it builds
    assert C.preset("ball").model.ensemble == "d2" and C.preset("dart").model.ensemble == "none"
    assert model_config(C.preset("ball"), load_profile("ball")).ensemble == "d2"
    with pytest.raises(ConfigError, match="ensemble"):
        model_config(C.apply_overrides(C.preset("ball"), ["model.ensemble=c8"]),
                     load_profile("ball"))


def test_split_is_by_whole_recording_and_seeded():
    sources = np.repeat([f"rec{i}" for i in range(10)], 7)
    tr, va = split_by_recording(sources, 0.2, seed=1)
    assert len(va) == 2 and set(tr).isdisjoint(va) and sorted(tr + va) == sorted(set(sources))
    assert split_by_recording(sources, 0.2, seed=1) == (tr, va)
    assert split_by_recording(sources, 0.2, seed=2) != (tr, va)
    with pytest.raises(TrainError, match="at least 2"):
        split_by_recording(np.array(["only"] * 5), 0.2, 0)


def test_loss_is_weighted_mse_plus_two_cross_entropies():
    cfg = C.TrainConfig(w_tau=2.0, w_r=0.5, w_theta=3.0)
    tau_hat = torch.tensor([0.01, 0.03])
    tau = torch.tensor([0.02, 0.02])
    r_logits, th_logits = torch.zeros(2, 4), torch.zeros(2, 12)
    total, (lt, lr, lth) = loss_terms((tau_hat, r_logits, th_logits), tau,
                                      torch.tensor([0, 1]), torch.tensor([3, 4]), cfg, 0.01)
    assert float(lt) == pytest.approx(1.0)  # errors of one unit (0.01 s) each
    assert float(lr) == pytest.approx(np.log(4)) and float(lth) == pytest.approx(np.log(12))
    assert float(total) == pytest.approx(2.0 + 0.5 * np.log(4) + 3.0 * np.log(12))
    rel = C.TrainConfig(tau_loss="mse_rel")
    _, (lt_rel, _, _) = loss_terms((tau_hat, r_logits, th_logits), tau, torch.tensor([0, 1]),
                                   torch.tensor([3, 4]), rel, 0.01)
    assert float(lt_rel) == pytest.approx(0.25)  # 0.01 / 0.02 = 50 % each
    l1 = C.TrainConfig(tau_loss="l1_rel")
    _, (lt_l1, _, _) = loss_terms((tau_hat, r_logits, th_logits), tau, torch.tensor([0, 1]),
                                  torch.tensor([3, 4]), l1, 0.01)
    assert float(lt_l1) == pytest.approx(0.5)


def test_kaiming_init_lets_the_heads_see_the_sparse_input():
    """Why training starts from He-normal weights: with torch's default init the biases drown
    the sparse filterbank input and every example gets nearly the same outputs."""
    from edge_ttc.train.model import ModelConfig, TTCNet

    g = torch.Generator().manual_seed(0)
    x = (torch.rand(16, 20, 240, 240, generator=g) < 0.02).to(torch.uint8) * 60

    def spread(model):
        with torch.no_grad():
            _, r, th = model.eval()(x)
        return float(torch.cat([r, th], 1).std(0).mean())

    torch.manual_seed(1)
    default = TTCNet(ModelConfig())
    torch.manual_seed(1)
    he = init_weights(TTCNet(ModelConfig()), "kaiming")
    assert all(float(m.bias.detach().abs().max()) == 0 for m in he.modules()
               if isinstance(m, torch.nn.Conv2d | torch.nn.Linear))
    assert spread(he) > 30 * spread(default)
    assert init_weights(default, "torch") is default


def test_cosine_schedule_ends_at_the_final_fraction():
    cfg = C.TrainConfig(epochs=5, lr=1e-3, lr_final_fraction=0.1)
    assert lr_at(cfg, 0) == pytest.approx(1e-3) and lr_at(cfg, 4) == pytest.approx(1e-4)
    assert lr_at(C.TrainConfig(lr=1e-4), 7) == 1e-4
    assert lr_at(cfg, 2, planned=3) == pytest.approx(1e-4)  # a shorter plan ends the decay


def test_a_budget_schedule_plans_the_epochs_that_fit_in_max_minutes():
    cfg = C.TrainConfig(epochs=40, lr_schedule="budget", max_minutes=45)
    assert planned_epochs(cfg, []) == 40  # nothing measured yet
    two = [{"elapsed_s": 150.0}, {"elapsed_s": 310.0}]  # 155 s an epoch: 2700 s fit 17
    assert planned_epochs(cfg, two) == 17
    assert planned_epochs(dataclasses.replace(cfg, epochs=12), two) == 12  # never more than epochs
    assert planned_epochs(dataclasses.replace(cfg, lr_schedule="epochs"), two) == 40
    with pytest.raises(ConfigError, match="needs max_minutes"):
        C.TrainConfig(lr_schedule="budget")
    with pytest.raises(ConfigError, match="lr_schedule"):
        C.TrainConfig(lr_schedule="linear")


def test_a_run_trains_the_planned_epochs_and_ends_its_decay_there(tmp_path, monkeypatch):
    # the plan as a budget of two epochs would make it (the timing itself is tested above)
    from edge_ttc.train import loop

    monkeypatch.setattr(loop, "planned_epochs", lambda cfg, history: 2)
    cfg = C.apply_overrides(C.preset("quick"), ["epochs=4", "max_minutes=30", "lr=1e-3",
                                                "lr_final_fraction=0.1", "lr_schedule=budget"])
    result = train(U.dataset("dart"), tmp_path / "b.pt", None, cfg, log=_Null())
    assert len(result.history) == 2 and result.stopped_early
    assert [e["lr"] for e in result.history] == pytest.approx([1e-3, 1e-4])
    log = json.loads(side_paths(tmp_path / "b.pt")["json"].read_text())
    assert log["stopped_at_max_minutes"] and log["epochs"][1]["planned_epochs"] == 2


def test_quick_training_end_to_end_loss_falls_and_logs_are_well_formed():
    ckpt = U.quick_model("dart")
    paths = side_paths(ckpt)
    log = json.loads(paths["json"].read_text())
    epochs = log["epochs"]
    assert log["completed"] and is_complete(ckpt)
    assert len(epochs) == C.preset("quick").epochs or log["stopped_at_max_minutes"]
    losses = [e["train_loss"] for e in epochs]
    assert losses[-1] < 0.8 * losses[0], losses  # it learns
    rows = list(csv.DictReader(paths["csv"].open()))
    assert len(rows) == len(epochs) and float(rows[0]["train_loss"]) == pytest.approx(losses[0],
                                                                                    rel=1e-5)
    for key in ("val_loss", "val_ttc_median_pct", "val_theta_err_deg", "val_r_err_mm",
                "epoch_s", "lr"):
        assert all(np.isfinite(e[key]) for e in epochs), key
    assert set(log["split"]["train"]).isdisjoint(log["split"]["val"])
    best = [e["epoch"] for e in epochs if e["best"]][-1]
    assert log["best_epoch"] == best
    # the checkpoint: weights_only, rebuilt from itself, carrying the dataset's hash
    raw = torch.load(ckpt, weights_only=True)
    assert isinstance(raw, dict)
    c = load_checkpoint(ckpt)
    assert c.meta["dataset_hash"] == dataset_hash(U.dataset("dart"))
    assert c.meta["epoch"] == best and c.config.in_channels == 20
    assert c.meta["validation"]["val_score"] == epochs[best - 1]["val_score"]
    x = torch.zeros(1, 20, 112, 112, dtype=torch.uint8)
    assert c.config.input_size == 112 and c.model(x)[0].shape == (1,)


def test_resume_continues_the_same_run(tmp_path):
    data = U.dataset("dart")
    cfg = C.apply_overrides(C.preset("quick"), ["epochs=2", "max_minutes=0"])
    straight = train(data, tmp_path / "a.pt", None, cfg, log=_Null())
    first = train(data, tmp_path / "b.pt", None, C.apply_overrides(cfg, ["epochs=1"]),
                  log=_Null())
    assert len(first.history) == 1
    resumed = train(data, tmp_path / "b.pt", None, cfg, resume=True, log=_Null())
    a = [e["train_loss"] for e in straight.history]
    b = [e["train_loss"] for e in resumed.history]
    assert len(b) == 2 and b == pytest.approx(a, rel=1e-4)
    assert load_checkpoint(tmp_path / "b.pt").meta["epoch"] == resumed.best_epoch
    with pytest.raises(TrainError, match="different training config"):
        train(data, tmp_path / "b.pt", None, C.apply_overrides(cfg, ["lr=1e-2"]), resume=True,
              log=_Null())


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert cli(["train", "--data", str(tmp_path), "--out", str(tmp_path / "x.pt")]) == 2
    err = capsys.readouterr().err
    assert "not a dataset folder" in err and "Traceback" not in err
    assert cli(["train", "--data", str(U.dataset("dart")), "--out", str(tmp_path / "x.pt"),
                "--set", "nope=1"]) == 2
    assert "unknown key" in capsys.readouterr().err
    assert cli(["train", "--data", str(U.dataset("dart")), "--out", str(tmp_path / "x.pt"),
                "--profile", "ball"]) == 2
    assert "differs" in capsys.readouterr().err
    assert cli(["train", "--data", str(U.dataset("dart")), "--out", str(tmp_path / "x.pt"),
                "--quick", "--show-config"]) == 0
    assert json.loads(capsys.readouterr().out)["preset"] == "quick"


class _Null:
    def write(self, s):
        return len(s)

    def flush(self):
        pass

    def isatty(self):
        return False


def test_a_warm_start_begins_from_the_checkpoint_and_refuses_another_network(tmp_path):
    from edge_ttc.train.loop import Trainer, TrainError

    ckpt = load_checkpoint(U.quick_model())
    cfg = C.apply_overrides(C.preset("quick"), [f"init_from={U.quick_model()}"])
    trainer = Trainer(U.dataset(), tmp_path / "warm.pt", None, cfg)
    mine, theirs = trainer.model.state_dict(), ckpt.model.state_dict()
    assert all(torch.equal(mine[k], theirs[k]) for k in theirs)
    assert trainer._header()["init_sha256"] == ckpt.sha256
    other = C.apply_overrides(C.preset("quick"), [f"init_from={U.quick_model()}",
                                                   "model.hidden=8"])
    with pytest.raises(TrainError, match="different network"):
        Trainer(U.dataset(), tmp_path / "other.pt", None, other)
