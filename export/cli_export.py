"""`edge-ttc export ckpt.pt`: checkpoint -> model.onnx (+ a dynamic-batch twin), checked."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from edge_ttc import atomic
from edge_ttc.errors import ConfigError
from edge_ttc.train.config import ENSEMBLES

HELP = "export a checkpoint to ONNX with its contract, check parity against torch"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", help="a checkpoint written by `edge-ttc train`")
    parser.add_argument("-o", "--out", help="model file (default: the checkpoint's name .onnx)")
    parser.add_argument("--opset", type=int, default=17, help="ONNX opset (default 17)")
    parser.add_argument("--layout", choices=("patch4", "chw"), default="patch4",
                        help="input layout: patch4 (what the runtime's readout writes, fastest) "
                             "or chw")
    parser.add_argument("--check", nargs="*", metavar="RECORDINGS",
                        help="recordings (folders or event files) whose readouts are used for "
                             "the parity check (default: a built-in recording)")
    parser.add_argument("--threads", type=int, default=1, help="onnxruntime intra-op threads")
    parser.add_argument("--ensemble", choices=ENSEMBLES,
                        help="average the model over this group of mirrors and rotations of "
                             "the readout (d4: all 8 of the square, E times the inference "
                             "work; default: the checkpoint's model.ensemble)")
    parser.add_argument("--json", action="store_true", help="also print the report as JSON")
    q = parser.add_argument_group("int8")
    q.add_argument("--int8", action="store_true",
                   help="also write an int8 (QDQ) model, <name>.int8.onnx, calibrated on real "
                        "readouts")
    q.add_argument("--calibration", nargs="+", metavar="DATA|RECORDINGS",
                   help="a dataset folder or recordings to calibrate on (default: --check's)")
    q.add_argument("--max-loss-deg", type=float, default=3.0,
                   help="refuse the int8 model if theta error grows by more (default 3 deg)")
    q.add_argument("--max-loss-mm", type=float, default=3.0,
                   help="refuse the int8 model if R error grows by more (default 3 mm)")
    q.add_argument("--max-loss-pct", type=float, default=3.0,
                   help="refuse the int8 model if the median τ error grows by more "
                        "(default 3 percentage points)")
    q.add_argument("--force", action="store_true", help="write the int8 model even so")


def provenance(ckpt, net, opset: int, threads: int) -> dict:
    import onnx
    import onnxruntime
    import torch

    from edge_ttc import __version__

    return {
        "checkpoint_sha256": ckpt.sha256,
        "dataset_hash": ckpt.meta.get("dataset_hash"),
        "model_config": net.config.to_dict(),
        "exporter": {"edge_ttc": __version__, "torch": torch.__version__,
                     "onnx": onnx.__version__, "mode": "torch.onnx legacy + integer stem"},
        "opset": opset,
        "ort": {"version": onnxruntime.__version__, "graph_optimization_level": "ORT_ENABLE_ALL",
                "intra_op_num_threads": threads, "execution_mode": "ORT_SEQUENTIAL"},
    }


def check_input_shape(config, profile, where: str) -> None:
    """The network's input must be the readout its own profile makes: say so, not a shape
    inference traceback from deep inside the ONNX graph."""
    fb = profile.filterbank
    have = (config.in_channels, config.input_size, config.input_size)
    if have != fb.shape:
        raise ConfigError(
            f"{where}: the network takes {'x'.join(map(str, have))} readouts but its profile "
            f"{profile.name!r} makes {'x'.join(map(str, fb.shape))} ([filterbank] crop "
            f"{list(fb.crop)}); the checkpoint is inconsistent")


def export(args: argparse.Namespace) -> dict:
    import onnx

    from edge_ttc.errors import check_output_file
    from edge_ttc.profiles import profile_from_dict
    from edge_ttc.runtime.model import ModelRunner
    from edge_ttc.train.checkpoint import load_checkpoint
    from export.onnx_export import build_onnx
    from export.parity import ParityError, check_parity, parity_inputs

    ckpt = load_checkpoint(args.checkpoint)
    profile = profile_from_dict(ckpt.profile, where=args.checkpoint)
    check_input_shape(ckpt.config, profile, args.checkpoint)
    net = ckpt.model.ensembled(args.ensemble, profile)
    out = Path(args.out) if args.out else Path(args.checkpoint).with_suffix(".onnx")
    # -o new/dir/model.onnx makes the folder; an unwritable -o is refused before the export
    check_output_file(out, "-o", make_parents=True)
    batch_out = out.with_name(out.stem + ".batch.onnx")
    meta = provenance(ckpt, net, args.opset, args.threads)
    x = parity_inputs(profile, args.check)
    report: dict = {"checkpoint": args.checkpoint, "profile": profile.name}
    for path, batch in ((out, 1), (batch_out, "N")):
        model = build_onnx(net, profile, args.layout, batch, args.opset, meta)
        with atomic.replacing(path) as tmp:
            onnx.save(model, tmp)
            runner = ModelRunner(tmp, profile, threads=args.threads)
            parity = check_parity(net, runner, x)
            if not parity.ok():
                raise ParityError(f"{path}: onnxruntime disagrees with torch: {parity.to_dict()}")
        report[str(path)] = {"batch": batch, "bytes": path.stat().st_size,
                             "parity": parity.to_dict()}
    if args.int8:
        report["int8"] = export_int8(args, profile, out, x)
    return report


def _calibration_tensors(args, profile, fallback: np.ndarray) -> np.ndarray:
    from export.parity import parity_inputs

    sources = args.calibration or args.check
    if not sources:
        return fallback
    first = Path(sources[0])
    if (first / "summary.json").is_file():  # a dataset: take readouts from its training shards
        from edge_ttc.dataset import open_dataset

        data = open_dataset(first)
        shards = data.shards("train")[:4]
        x = np.concatenate([data.load_shard(s)["x"] for s in shards])
        return x[np.linspace(0, len(x) - 1, min(len(x), 256)).astype(int)]
    return parity_inputs(profile, sources, limit=256)


def export_int8(args, profile, fp32_path: Path, x: np.ndarray) -> dict:
    from edge_ttc.errors import EdgeTTCError
    from edge_ttc.runtime.model import ModelRunner
    from export.quantize import latency_ms, quantize_model

    dst = fp32_path.with_name(fp32_path.stem + ".int8.onnx")
    with atomic.replacing(dst, keep_suffix=True) as tmp:  # evaluators go by the suffix
        quantize_model(fp32_path, tmp, _calibration_tensors(args, profile, x), args.layout)
        fp32 = ModelRunner(fp32_path, profile, threads=args.threads)
        int8 = ModelRunner(tmp, profile, threads=args.threads)
        result = {"path": str(dst), "latency_ms": {"fp32": latency_ms(fp32, x),
                                                   "int8": latency_ms(int8, x)}}
        result["latency_ratio"] = result["latency_ms"]["int8"]["p50"] / result["latency_ms"][
            "fp32"]["p50"]
        if args.check:
            result["accuracy"] = _accuracy_change(fp32_path, tmp, args.check, profile)
            refusal = int8_refusal(result["accuracy"], args.max_loss_deg, args.max_loss_mm,
                                   args.max_loss_pct)
            if refusal and not args.force:
                raise EdgeTTCError(f"int8 model not written: {refusal} (--force writes it anyway)")
        else:
            result["accuracy"] = "not measured: give --check RECORDINGS"
    return result


def int8_refusal(accuracy: dict, max_deg: float, max_mm: float, max_pct: float) -> str | None:
    """Why the int8 model is refused (what grew past its bound), or None when every metric
    stays within its bound of the fp32 model's."""
    bounds = (("ttc_median_pct", max_pct, "median τ error", "points"),
              ("theta_err_deg", max_deg, "theta error", "deg"),
              ("r_err_mm", max_mm, "R error", "mm"))
    over = []
    for key, bound, name, unit in bounds:
        grow = accuracy["int8"][key] - accuracy["fp32"][key]
        if grow > bound:
            over.append(f"{name} grows {grow:+.2f} {unit} (bound {bound:g})")
    return "; ".join(over) or None


def _accuracy_change(fp32_path: Path, int8_path: Path, recordings, profile) -> dict:
    from edge_ttc.train.evaluate import evaluate_recordings

    keys = ("ttc_median_pct", "theta_err_deg", "r_err_mm")
    out: dict = {"recordings": str(recordings[0])}  # one folder of recordings is scored
    for name, path in (("fp32", fp32_path), ("int8", int8_path)):
        rep = evaluate_recordings(str(path), recordings[0], profile)
        out[name] = {k: rep[k] for k in keys}
    return out


def run(args: argparse.Namespace) -> int:
    report = export(args)
    for key, value in report.items():
        if isinstance(value, dict) and "parity" in value:
            p = value["parity"]
            print(f"wrote {key} (batch {value['batch']}, {value['bytes'] / 1e6:.2f} MB): "
                  f"parity on {p['n_inputs']} readouts: max|Δτ| {p['max_abs_tau']:.2e} s, "
                  f"max|Δp| {p['max_abs_p']:.2e}, argmax agreement {p['argmax_agreement']:.0%}")
    if "int8" in report:
        q = report["int8"]
        lat = q["latency_ms"]
        print(f"wrote {q['path']}: inference p50 {lat['int8']['p50']:.3f} ms vs fp32 "
              f"{lat['fp32']['p50']:.3f} ms (x{q['latency_ratio']:.2f}); accuracy: {q['accuracy']}")
    if args.json:
        print(json.dumps(report, indent=2))
    return 0
