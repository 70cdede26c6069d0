"""`edge-ttc bench inference`: one readout through the network, fp32 and int8 onnxruntime at 1 and
2 threads, against torch eager on the same inputs (the baseline of the ratios), in one run.

Weights do not change the cost, so without ``--checkpoint`` a freshly initialised network of the
default configuration is timed; inputs are real filterbank readouts (the built-in recording).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

HELP = "network latency: onnxruntime fp32/int8 at 1 and 2 threads vs torch eager"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", help="a trained checkpoint (default: a fresh network)")
    parser.add_argument("--profile", default="dart", help="profile (default dart)")
    parser.add_argument("--repeat", type=int, default=500, help="timed runs per case")


def _stats(ns: list[int]) -> dict:
    ms = np.asarray(ns) / 1e6
    return {"p50": round(float(np.median(ms)), 4), "p99": round(float(np.percentile(ms, 99)), 4)}


def _time(fn, feeds: list, repeat: int) -> dict:
    for f in feeds[:20]:
        fn(f)
    ns = []
    for k in range(repeat):
        f = feeds[k % len(feeds)]
        t0 = time.perf_counter_ns()
        fn(f)
        ns.append(time.perf_counter_ns() - t0)
    return _stats(ns)


def run(args: argparse.Namespace) -> dict:
    import onnx
    import torch

    from edge_ttc.filterbank import chw_to_patch4
    from edge_ttc.profiles import load_profile
    from edge_ttc.runtime.model import ModelRunner
    from edge_ttc.train.checkpoint import load_checkpoint
    from edge_ttc.train.model import ModelConfig, TTCNet, count_macs
    from export.onnx_export import build_onnx
    from export.parity import parity_inputs
    from export.quantize import quantize_model

    profile = load_profile(args.profile)
    if args.checkpoint:
        net = load_checkpoint(args.checkpoint).model
    else:
        torch.manual_seed(0)
        c, h, _ = profile.filterbank.shape
        net = TTCNet(ModelConfig(in_channels=c, input_size=h)).eval()
    x = parity_inputs(profile, None, limit=64)
    patches = [np.ascontiguousarray(chw_to_patch4(x[i : i + 1])) for i in range(len(x))]
    chw = [torch.from_numpy(x[i : i + 1]) for i in range(len(x))]
    result: dict = {"macs": count_macs(net.config), "inputs": len(x), "cases": {}}
    with tempfile.TemporaryDirectory() as tmp:
        fp32 = Path(tmp) / "m.onnx"
        onnx.save(build_onnx(net, profile), fp32)
        int8 = quantize_model(fp32, Path(tmp) / "m.int8.onnx", x, "patch4")
        for threads in (1, 2):
            torch.set_num_threads(threads)
            with torch.no_grad():
                result["cases"][f"torch_eager_{threads}t"] = _time(net, chw, args.repeat)
            for name, path in (("fp32", fp32), ("int8", int8)):
                runner = ModelRunner(path, profile, threads=threads)
                result["cases"][f"ort_{name}_{threads}t"] = _time(runner.run, patches, args.repeat)
    for threads in (1, 2):
        base = result["cases"][f"torch_eager_{threads}t"]["p50"]
        for name in ("fp32", "int8"):
            case = result["cases"][f"ort_{name}_{threads}t"]
            case["speedup_vs_torch_p50"] = round(base / case["p50"], 2)
    return result
