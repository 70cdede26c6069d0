"""Static int8 quantisation (QDQ) of the exported model's body, calibrated on real readouts.

The stem is already integer (``MatMulInteger``). Here the convolutions of the body get int8
weights (per channel) and uint8 activations, with scales calibrated on filterbank tensors of
real recordings; the dense heads and the softmaxes stay in float, where the last bits of
probability live. Measured here: ~20 % less inference time on one thread.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import onnx

from edge_ttc.filterbank import chw_to_patch4
from edge_ttc.runtime.contract import CONTRACT_KEY


class _Reader:
    """onnxruntime's calibration data reader over CHW readouts, fed in the model's layout."""

    def __init__(self, x: np.ndarray, layout: str):
        self._feeds = iter(
            {"x": np.ascontiguousarray(chw_to_patch4(x[i : i + 1]) if layout == "patch4"
                                       else x[i : i + 1])}
            for i in range(x.shape[0])
        )

    def get_next(self):
        return next(self._feeds, None)


def quantize_model(src: Path, dst: Path, calibration: np.ndarray, layout: str) -> Path:
    """Write ``dst``: ``src`` with its body convolutions quantised (QDQ), contract kept."""
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    model = onnx.load(src)
    props = {p.key: p.value for p in model.metadata_props}
    with tempfile.TemporaryDirectory() as tmp:
        pre = Path(tmp) / "pre.onnx"
        quant_pre_process(str(src), str(pre))
        convs = [n.name for n in onnx.load(pre).graph.node if n.op_type == "Conv"]
        quantize_static(str(pre), str(dst), _Reader(calibration, layout),
                        quant_format=QuantFormat.QDQ, activation_type=QuantType.QUInt8,
                        weight_type=QuantType.QInt8, per_channel=True,
                        nodes_to_quantize=convs, calibrate_method=CalibrationMethod.MinMax)
    q = onnx.load(dst)
    del q.metadata_props[:]
    contract = props[CONTRACT_KEY]
    onnx.helper.set_model_props(q, {CONTRACT_KEY: contract.replace(
        '"opset"', '"quantization": "int8 QDQ body (per-channel weights, MinMax)", "opset"', 1)})
    onnx.save(q, dst)
    return dst


def latency_ms(runner, x: np.ndarray, repeat: int = 300) -> dict:
    """Median and p99 of one-readout inference, after the runner's warm-up."""
    feed = np.ascontiguousarray(chw_to_patch4(x[:1]) if runner.layout == "patch4" else x[:1])
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        runner.run(feed)
        times.append(time.perf_counter_ns() - t0)
    ms = np.asarray(times) / 1e6
    return {"p50": float(np.median(ms)), "p99": float(np.percentile(ms, 99))}
