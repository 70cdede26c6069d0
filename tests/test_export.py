"""Export: checkpoint -> ONNX parity with torch, the contract, and the runtime loader's refusals."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch is in the [train] extra")
onnx = pytest.importorskip("onnx", reason="onnx is in the [train] extra")

from edge_ttc.profiles import load_profile  # noqa: E402
from edge_ttc.runtime.contract import CONTRACT_KEY, ModelContractError  # noqa: E402
from edge_ttc.runtime.model import ModelRunner  # noqa: E402
from edge_ttc.train.checkpoint import CheckpointError, load_checkpoint, save_checkpoint  # noqa: E402
from edge_ttc.train.model import ModelConfig, TTCNet  # noqa: E402

SMALL = ModelConfig(input_size=112, stem_channels=8, widths=(8, 8, 16, 16, 16), head_channels=8,
                    hidden=16, coord_channels=2)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    d = tmp_path_factory.mktemp("export")
    torch.manual_seed(0)
    profile = load_profile("dart")
    ckpt = save_checkpoint(d / "ckpt.pt", TTCNet(SMALL), profile.to_dict(),
                           meta={"dataset_hash": "test"})
    res = subprocess.run([sys.executable, "-m", "edge_ttc.cli", "export", str(ckpt), "--json"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout[res.stdout.index("{"):])
    return d, ckpt, report


def test_export_writes_both_variants_with_parity(exported):
    d, _, report = exported
    for name, batch in (("ckpt.onnx", 1), ("ckpt.batch.onnx", "N")):
        r = report[str(d / name)]
        assert r["batch"] == batch
        assert r["parity"]["max_abs_tau"] <= 1e-4 and r["parity"]["max_abs_p"] <= 1e-4
        assert r["parity"]["argmax_agreement"] == 1.0 and r["parity"]["n_inputs"] > 5


@pytest.mark.parametrize("opset", [17, 18])
def test_integer_stem_graph_matches_torch(opset):
    """The hand-written stem (integer matmul, integer max-pool) at both ReduceMax forms."""
    from export.onnx_export import build_onnx

    torch.manual_seed(1)
    net = TTCNet(SMALL).eval()
    with torch.no_grad():  # a bias so that some pooled maxima are negative
        net.stem.bias.uniform_(-0.5, 0.5)
    model = build_onnx(net, load_profile("dart"), opset=opset)
    _assert_onnx_matches_torch(model, net, np.random.default_rng(0), 1)
    ops = {n.op_type for n in model.graph.node}
    assert "Elu" not in ops and {"Exp", "Max", "Min"} <= ops  # the vectorised ELU form


def _assert_onnx_matches_torch(model, net, rng, n_inputs: int) -> None:
    """The batch-1 ONNX model and the torch network agree on sparse random readouts."""
    import onnxruntime as ort

    from edge_ttc.filterbank.quantise import chw_to_patch4

    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    for _ in range(n_inputs):
        x = (rng.random((1, 20, 112, 112)) < 0.05).astype(np.uint8) * rng.integers(
            0, 256, (1, 20, 112, 112), dtype=np.uint8)
        tau, p_r, p_theta = net.predict(torch.from_numpy(x))
        got = session.run(None, {"x": chw_to_patch4(x[0])[None]})
        assert abs(got[0][0] - tau.item()) <= 1e-5
        np.testing.assert_allclose(got[1], p_r.numpy(), atol=1e-5)
        np.testing.assert_allclose(got[2], p_theta.numpy(), atol=1e-5)


def test_a_keypoint_network_exports_with_parity():
    """The spatial soft-argmax readout (ModelConfig.keypoints) through the ONNX body."""
    import dataclasses

    from export.onnx_export import build_onnx

    torch.manual_seed(4)
    net = TTCNet(dataclasses.replace(SMALL, keypoints=4)).eval()
    model = build_onnx(net, load_profile("dart"))
    _assert_onnx_matches_torch(model, net, np.random.default_rng(5), 3)
    assert "Softmax" in {n.op_type for n in model.graph.node}


def test_an_exponential_tau_network_exports_with_parity():
    """τ = tau_scale_s · exp(z) (ModelConfig.tau_output) is part of the exported graph."""
    import dataclasses

    from export.onnx_export import build_onnx

    torch.manual_seed(6)
    net = TTCNet(dataclasses.replace(SMALL, tau_output="exp")).eval()
    model = build_onnx(net, load_profile("dart"))
    _assert_onnx_matches_torch(model, net, np.random.default_rng(7), 3)
    assert "Exp" in {n.op_type for n in model.graph.node}


@pytest.mark.parametrize("mode", ["flip_x", "d4"])
def test_a_symmetry_ensemble_exports_with_parity(mode):
    """The ensemble's stem kernels (T⁻¹ of the kernel per element, one wider integer product)
    and the transformed blocks give what torch gets by transforming the readout itself."""
    import dataclasses

    from export.onnx_export import build_onnx

    torch.manual_seed(8)
    net = TTCNet(dataclasses.replace(SMALL, keypoints=2, ensemble=mode)).eval()
    with torch.no_grad():
        net.stem.bias.uniform_(-0.5, 0.5)
    model = build_onnx(net, load_profile("dart"))
    _assert_onnx_matches_torch(model, net, np.random.default_rng(9), 3)
    n_el = {"flip_x": 2, "d4": 8}[mode]
    w = next(i for i in model.graph.initializer if i.name == "stem_w")
    assert list(w.dims) == [16 * 20, n_el * SMALL.stem_channels]


def _export_cli(ckpt, out, *args: str):
    """`edge-ttc export CKPT -o OUT ARGS` in a fresh interpreter; it must succeed."""
    res = subprocess.run([sys.executable, "-m", "edge_ttc.cli", "export", str(ckpt), "-o",
                          str(out), *args], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    return res


def test_export_sets_the_ensemble_and_records_it(exported, tmp_path):
    _, ckpt, _ = exported
    out = tmp_path / "ens.onnx"
    res = _export_cli(ckpt, out, "--ensemble", "flip_x")
    assert "argmax agreement 100%" in res.stdout
    runner = ModelRunner(out, load_profile("dart"))
    assert runner.contract["model_config"]["ensemble"] == "flip_x"
    assert load_checkpoint(ckpt).config.ensemble == "none"  # the checkpoint is left as it was


@pytest.mark.parametrize("qmax, w_type", [(127, "uint8"), (64, "int8")])
def test_stem_sums_are_exact_at_their_extremes(qmax, w_type):
    """Full-scale weights on full-scale inputs: ORT's uint8 x int8 kernel saturates each pair
    of products to int16 on CPUs without VNNI (255·127·2 > 32767); the exported stem must not,
    whether its weights are full int8 (stored as uint8, zero point 128) or |q| <= 64 (int8)."""
    import dataclasses

    import onnxruntime as ort
    import torch.nn.functional as F
    from onnx import TensorProto, helper

    from edge_ttc.filterbank.quantise import chw_to_patch4
    from export.onnx_export import build_onnx

    torch.manual_seed(2)
    net = TTCNet(dataclasses.replace(SMALL, stem_qmax=qmax)).eval()
    with torch.no_grad():
        net.stem.weight[0] = 1.0  # every weight +qmax after quantisation
        net.stem.weight[1] = -1.0  # every weight -qmax
        net.stem.weight[2, :, :, 0::2] = 1.0  # +qmax / -qmax side by side
        net.stem.weight[2, :, :, 1::2] = -1.0
    assert int(net.stem.quantised()[0].abs().max()) == qmax
    model = build_onnx(net, load_profile("dart"))
    w = next(i for i in model.graph.initializer if i.name == "stem_w")
    assert TensorProto.DataType.Name(w.data_type).lower() == w_type
    model.graph.output.append(helper.make_tensor_value_info("s", TensorProto.FLOAT, None))
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(3)
    for x in (np.full((1, 20, 112, 112), 255, np.uint8),
              rng.integers(200, 256, (1, 20, 112, 112), dtype=np.uint8)):
        with torch.no_grad():
            want = F.max_pool2d(net.stem(torch.from_numpy(x)), 2).numpy()
        got = session.run(None, {"x": chw_to_patch4(x[0])[None]})[-1]
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)


def test_elu_rewrite_equals_elu():
    import onnxruntime as ort
    from onnx import TensorProto, helper

    from export.onnx_export import _elu_as_max

    nodes, inits = _elu_as_max([helper.make_node("Elu", ["a"], ["b"]),
                                helper.make_node("Elu", ["b"], ["c"], alpha=0.5)])
    assert [n.op_type for n in nodes] == ["Min", "Exp", "Sub", "Max", "Elu"]  # alpha 0.5 kept
    vi = [helper.make_tensor_value_info(k, TensorProto.FLOAT, [1000]) for k in "ac"]
    model = helper.make_model(helper.make_graph(nodes, "g", vi[:1], vi[1:], inits),
                              opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    a = np.concatenate([np.linspace(-30, 30, 999), [0.0]]).astype(np.float32)
    got = ort.InferenceSession(model.SerializeToString(),
                               providers=["CPUExecutionProvider"]).run(None, {"a": a})[0]
    want = torch.nn.functional.elu(torch.nn.functional.elu(torch.from_numpy(a)), alpha=0.5)
    np.testing.assert_allclose(got, want.numpy(), rtol=1e-6, atol=1e-6)


def test_contract_is_in_the_metadata(exported):
    d, ckpt, _ = exported
    model = onnx.load(d / "ckpt.onnx")
    props = {p.key: p.value for p in model.metadata_props}
    c = json.loads(props[CONTRACT_KEY])
    assert c["profile"] == "dart" and c["filterbank"]["readout_period_us"] == 1000
    assert c["input"] == {"name": "x", "dtype": "uint8", "layout": "patch4",
                          "shape": [1, 28, 28, 4, 20, 4]}
    assert c["checkpoint_sha256"] == load_checkpoint(ckpt).sha256
    assert c["dataset_hash"] == "test" and c["opset"] == 17


def test_runner_reads_the_session_and_runs(exported):
    d, _, _ = exported
    runner = ModelRunner(d / "ckpt.onnx", load_profile("dart"))
    assert runner.input_shape == [1, 28, 28, 4, 20, 4] and runner.input_dtype is np.uint8
    tau, p_r, p_theta = runner.run(np.zeros((1, 28, 28, 4, 20, 4), np.uint8))
    assert tau.shape == (1,) and p_r.shape == (1, 4) and p_theta.shape == (1, 12)


def _rewrite_contract(src, dst, edit):
    model = onnx.load(src)
    props = {p.key: p.value for p in model.metadata_props}
    c = json.loads(props[CONTRACT_KEY])
    edit(c)
    del model.metadata_props[:]
    onnx.helper.set_model_props(model, {CONTRACT_KEY: json.dumps(c)})
    onnx.save(model, dst)


@pytest.mark.parametrize("case,match", [
    ("other_profile", "profile"),
    ("changed_filter", "filterbank.taus_us"),
    ("missing_key", "no 'filterbank'"),
    ("truncated", "not a valid ONNX"),
    ("not_onnx", "not a valid ONNX"),
    ("no_contract", "not an edge-ttc model"),
])
def test_wrong_models_are_refused(exported, tmp_path, case, match):
    d, _, _ = exported
    bad = tmp_path / "bad.onnx"
    src = d / "ckpt.onnx"
    profile = load_profile("dart")
    if case == "other_profile":
        profile = load_profile("ball")
        bad = src
    elif case == "changed_filter":
        _rewrite_contract(src, bad, lambda c: c["filterbank"]["taus_us"].__setitem__(0, 250))
    elif case == "missing_key":
        _rewrite_contract(src, bad, lambda c: c.pop("filterbank"))
    elif case == "truncated":
        bad.write_bytes(src.read_bytes()[:5000])
    elif case == "not_onnx":
        bad.write_text("hello, I am not a model\n")
    elif case == "no_contract":
        model = onnx.load(src)
        del model.metadata_props[:]
        onnx.save(model, bad)
    with pytest.raises(ModelContractError, match=match) as err:
        ModelRunner(bad, profile)
    assert "\n" not in str(err.value)


def test_export_makes_the_output_folder_or_says_why_not(exported, tmp_path, capsys):
    from edge_ttc.cli import main

    _, ckpt, _ = exported
    out = tmp_path / "new" / "dir" / "m.onnx"
    assert main(["export", str(ckpt), "-o", str(out)]) == 0
    assert out.is_file() and (out.parent / "m.batch.onnx").is_file()
    (tmp_path / "afile").write_text("x")
    assert main(["export", str(ckpt), "-o", str(tmp_path / "afile" / "m.onnx")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot create its folder" in err[0]


def test_bad_checkpoints_are_clear_errors(tmp_path):
    (tmp_path / "x.pt").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="not a readable"):
        load_checkpoint(tmp_path / "x.pt")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "y.pt")
    with pytest.raises(CheckpointError, match="not an edge-ttc checkpoint"):
        load_checkpoint(tmp_path / "y.pt")
    res = subprocess.run([sys.executable, "-m", "edge_ttc.cli", "export", str(tmp_path / "x.pt")],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1


def test_a_network_sized_for_another_readout_is_a_clear_error(tmp_path, capsys):
    """A 240x240 network saved with the 112x112 dart profile: one line naming both shapes."""
    import dataclasses

    from edge_ttc.cli import main

    ckpt = save_checkpoint(tmp_path / "big.pt", TTCNet(dataclasses.replace(SMALL, input_size=240)),
                           load_profile("dart").to_dict(), meta={"dataset_hash": "test"})
    assert main(["export", str(ckpt), "-o", str(tmp_path / "big.onnx")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "20x240x240" in err[0] and "20x112x112" in err[0]
    assert not (tmp_path / "big.onnx").exists()


def test_int8_model_is_written_and_honours_the_contract(exported, tmp_path):
    _, ckpt, _ = exported
    out = tmp_path / "m.onnx"
    res = _export_cli(ckpt, out, "--int8", "--json")
    report = json.loads(res.stdout[res.stdout.index("{"):])
    q = report["int8"]
    assert q["path"] == str(tmp_path / "m.int8.onnx")
    assert q["latency_ms"]["int8"]["p50"] > 0 and q["latency_ms"]["fp32"]["p50"] > 0
    model = onnx.load(q["path"])
    assert any(n.op_type == "QuantizeLinear" for n in model.graph.node)
    assert {n.op_type for n in model.graph.node} >= {"MatMulInteger", "Softmax"}
    runner = ModelRunner(q["path"], load_profile("dart"))
    tau, _, p_theta = runner.run(np.zeros((1, 28, 28, 4, 20, 4), np.uint8))
    assert np.isfinite(tau).all() and np.allclose(p_theta.sum(), 1.0, atol=1e-5)


def test_inference_bench_runs_every_case():
    import argparse

    from export.bench import run

    result = run(argparse.Namespace(checkpoint=None, profile="dart", repeat=5))
    assert set(result["cases"]) == {f"{k}_{t}t" for k in ("torch_eager", "ort_fp32", "ort_int8")
                                    for t in (1, 2)}
    assert all(c["p50"] > 0 for c in result["cases"].values())


def test_int8_refusal_names_every_metric_past_its_bound():
    from export.cli_export import int8_refusal

    fp32 = {"ttc_median_pct": 22.5, "theta_err_deg": 23.7, "r_err_mm": 20.3}
    near = {"ttc_median_pct": 24.0, "theta_err_deg": 24.0, "r_err_mm": 22.0}
    assert int8_refusal({"fp32": fp32, "int8": near}, 3, 3, 3) is None
    # the ball model's measured int8 change: τ error doubled, R grew 4 mm, θ barely moved
    ball = {"ttc_median_pct": 48.0, "theta_err_deg": 23.9, "r_err_mm": 24.3}
    why = int8_refusal({"fp32": fp32, "int8": ball}, 3, 3, 3)
    assert "median τ error grows +25.50 points" in why and "R error grows +4.00 mm" in why
    assert "theta" not in why
    assert int8_refusal({"fp32": fp32, "int8": ball}, 3, 5, 30) is None


def test_parity_inputs_read_at_most_limit_recordings_spread_over_the_set(tmp_path, monkeypatch):
    """A large development set is sampled, never rendered whole (500 ball drops rendered at
    once took 22 GB and the OOM killer)."""
    import export.parity as P
    from edge_ttc.events.example import looming_disc_events

    profile = load_profile("dart")
    for i in range(9):
        (tmp_path / f"rec_{i}").mkdir()
        (tmp_path / f"rec_{i}" / "events.raw").write_bytes(b"")
    read = []

    def fake(path):
        read.append(path.name)
        return looming_disc_events(profile.sensor.width, profile.sensor.height)

    monkeypatch.setattr(P, "_recording_events", fake)
    x = P.parity_inputs(profile, [tmp_path], limit=3)
    assert read == ["rec_0", "rec_4", "rec_8"]
    assert x.shape == (3, *profile.filterbank.shape) and x.reshape(3, -1).any(axis=1).all()
    read.clear()
    assert P.parity_inputs(profile, [tmp_path], limit=20).shape[0] <= 20 and len(read) == 9
