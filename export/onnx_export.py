"""Checkpoint -> ONNX with its contract (docs/design.md §9.2).

The graph is built in two parts. The body (everything after the first pool) is traced by
``torch.onnx.export``. The stem is written by hand as integer ONNX nodes the tracer cannot
produce: the uint8 patch tensor the filterbank readout writes (N, 60, 60, 4, C, 4) is reshaped to
(N, 3600, 16·C) and multiplied by the stem weights with ``MatMulInteger`` (int8 weights when
the model's ``stem_qmax`` <= 64, else stored as uint8 with a zero point of 128, see
``_stem_nodes``); the int32 sums
are max-pooled 2×2 as integers (the per-channel scale is positive, so pooling first gives the
same maximum on a quarter of the values), then cast, scaled and biased exactly as
``IntStem.forward`` does, as (N, C0, 30, 30) for ``TTCNet.after_pool``. The CHW layout is also
available (for tools that feed plain readouts); it converts to patches inside the graph.
"""

from __future__ import annotations

import io
import json
import warnings
from typing import Any

import numpy as np
import onnx
import torch
from onnx import TensorProto, helper, numpy_helper

from edge_ttc import __version__
from edge_ttc.runtime.contract import CONTRACT_KEY, OUTPUT_NAMES, make_contract
from edge_ttc.train.model import U8S8_EXACT_QMAX, TTCNet
from edge_ttc.train.symmetry import ELEMENTS, inverse_transform, theta_map, transform

DEFAULT_OPSET = 17
STEM_ZERO_POINT = 128


class _Body(torch.nn.Module):
    """The traced part: pooled stem pre-activation -> (τ, p(R), p(θ)).

    With a symmetry ensemble (``ModelConfig.ensemble``, E elements) the stem has E times the
    channels, block k computed with the kernel of element k undone (``stem_kernels``), so that
    transforming block k gives exactly the pooled stem of the transformed readout: the eight
    copies cost one wider integer product, not eight, and the body runs them as one batch."""

    def __init__(self, net: TTCNet):
        super().__init__()
        self.net = net
        self.elements = ELEMENTS[net.config.ensemble]
        n_theta = net.config.n_theta
        self.register_buffer("back", torch.tensor([theta_map(e, n_theta) for e in self.elements]))

    def forward(self, s: torch.Tensor):
        n_el = len(self.elements)
        if n_el == 1:
            tau, r, theta = self.net.after_pool(s)
            return tau, torch.softmax(r, dim=1), torch.softmax(theta, dim=1)
        blocks = torch.chunk(s, n_el, dim=1)
        tau, r, theta = self.net.after_pool(
            torch.cat([transform(b, e) for b, e in zip(blocks, self.elements, strict=True)],
                      dim=0))
        p_r = torch.softmax(r, dim=1).reshape(n_el, -1, r.shape[1])
        p_theta = torch.softmax(theta, dim=1).reshape(n_el, -1, theta.shape[1])
        p_theta = torch.stack([p_theta[k][:, self.back[k]] for k in range(n_el)])
        return tau.reshape(n_el, -1).mean(0), p_r.mean(0), p_theta.mean(0)


def stem_kernels(net: TTCNet) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(integer kernels, multipliers, biases) of the exported stem: one block per ensemble
    element. A 4×4 stride-4 patch convolution commutes with the square's symmetries on whole
    patches, conv(T x, w) = T conv(x, T⁻¹ w), so block k carries T_k⁻¹ of the kernel."""
    q, mult, bias = net.stem.quantised()
    elements = ELEMENTS[net.config.ensemble]
    kernels = torch.cat([inverse_transform(q, e) for e in elements])
    return kernels, mult.repeat(len(elements)), bias.repeat(len(elements))


def _trace_body(net: TTCNet, batch: int | str, opset: int) -> onnx.ModelProto:
    c = net.config
    side = c.input_size // 8
    dummy = torch.zeros(1, c.stem_channels * len(ELEMENTS[c.ensemble]), side, side)
    dynamic = None
    if not isinstance(batch, int):
        dynamic = {"s": {0: batch}, **{name: {0: batch} for name in OUTPUT_NAMES}}
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the legacy exporter announces its deprecation
        torch.onnx.export(_Body(net).eval(), dummy, buf, input_names=["s"],
                          output_names=list(OUTPUT_NAMES), opset_version=opset,
                          dynamic_axes=dynamic, dynamo=False)
    return onnx.load_from_string(buf.getvalue())


def _pairwise_max(src: str, shape: str, dst: str, opset: int) -> list:
    """Reshape ``src`` to (-1, 2, K) by ``shape`` and take the maximum of the two halves.

    ReduceMax over interleaved axes measured several times slower in ORT than a Split and an
    element-wise Max of contiguous halves."""
    halves = [f"{dst}_a", f"{dst}_b"]
    extra = {"num_outputs": 2} if opset >= 18 else {}  # 18 wants the count stated
    return [helper.make_node("Reshape", [src, shape], [f"{dst}_pairs"]),
            helper.make_node("Split", [f"{dst}_pairs"], halves, axis=1, **extra),
            helper.make_node("Max", halves, [dst])]  # (-1, 1, K): the next Reshape drops the 1


def _stem_nodes(net: TTCNet, layout: str, opset: int) -> tuple[list, list]:
    c = net.config
    side = c.input_size // 4
    q, mult, bias = stem_kernels(net)
    c0 = q.shape[0]  # the stem's channels, times the ensemble's elements
    # Patch rows are in (dy, c, dx) order (filterbank.quantise.chw_to_patch4): permute the
    # [O, C, dy, dx] weight to match, giving a (16·C, C0) matrix.
    w = q.permute(0, 2, 1, 3).reshape(c0, -1).T.contiguous().numpy()
    inits = [
        *_stem_weights(w, c.stem_qmax),
        # stated, not left empty: ORT's symbolic shape inference (int8 export) needs it
        numpy_helper.from_array(np.array(0, np.uint8), "stem_x_zero_point"),
        # per channel over (C0, 30, 30): ORT broadcasts a scalar over a contiguous plane fast,
        # a 12-value vector over the last axis slowly
        numpy_helper.from_array(mult.numpy().astype(np.float32).reshape(-1, 1, 1), "stem_mult"),
        numpy_helper.from_array(bias.numpy().astype(np.float32).reshape(-1, 1, 1), "stem_bias"),
        numpy_helper.from_array(np.array([-1, side * side, 16 * c.in_channels], np.int64),
                                "stem_rows"),
        # 2×2 max-pool as two pairwise maxima of halves: rows (dy) then columns (dx)
        numpy_helper.from_array(np.array([-1, 2, side * c0], np.int64), "pool_rows"),
        numpy_helper.from_array(np.array([-1, 2, c0], np.int64), "pool_cols"),
        numpy_helper.from_array(np.array([-1, side // 2, side // 2, c0], np.int64),
                                "pool_grid"),
    ]
    nodes = []
    src = "x"
    if layout == "chw":  # (N, C, H, W) -> (N, H/4, W/4, 4, C, 4) inside the graph
        inits.append(numpy_helper.from_array(
            np.array([-1, c.in_channels, side, 4, side, 4], np.int64), "chw_split"))
        nodes += [helper.make_node("Reshape", ["x", "chw_split"], ["x6"]),
                  helper.make_node("Transpose", ["x6"], ["xp"], perm=[0, 2, 4, 3, 1, 5])]
        src = "xp"
    nodes += [
        helper.make_node("Reshape", [src, "stem_rows"], ["stem_in"]),
        helper.make_node("MatMulInteger", ["stem_in", "stem_w", "stem_x_zero_point",
                                           "stem_w_zero_point"],
                         ["stem_acc"]),
        *_pairwise_max("stem_acc", "pool_rows", "stem_rowmax", opset),
        *_pairwise_max("stem_rowmax", "pool_cols", "stem_pool", opset),
        helper.make_node("Reshape", ["stem_pool", "pool_grid"], ["stem_pool_nhwc"]),
        helper.make_node("Transpose", ["stem_pool_nhwc"], ["stem_pool_nchw"], perm=[0, 3, 1, 2]),
        helper.make_node("Cast", ["stem_pool_nchw"], ["stem_poolf"], to=TensorProto.FLOAT),
        helper.make_node("Mul", ["stem_poolf", "stem_mult"], ["stem_scaled"]),
        helper.make_node("Add", ["stem_scaled", "stem_bias"], ["s"]),
    ]
    return nodes, inits


def _stem_weights(w: np.ndarray, qmax: int) -> list:
    """The stem matrix and its zero point, in the form ORT sums exactly on this CPU.

    On x86 without VNNI, ORT's uint8 x int8 kernel (vpmaddubsw) adds each pair of products into
    a saturating int16: with |q| <= 64 the largest pair, 2·255·64 = 32 640, fits, so int8
    weights are exact and fast. Full int8 (|q| <= 127: 255·127·2 came out as 32 767, and a
    trained ball model's τ moved by 3e-4 s) is stored as uint8 with zero point 128 instead:
    the uint8 x uint8 kernel widens to 16 bits first, exact on every CPU but slower (the dart
    model 0.60 -> 0.68 ms)."""
    if qmax <= U8S8_EXACT_QMAX:
        return [numpy_helper.from_array(w.astype(np.int8), "stem_w"),
                numpy_helper.from_array(np.array(0, np.int8), "stem_w_zero_point")]
    return [numpy_helper.from_array((w.astype(np.int16) + STEM_ZERO_POINT).astype(np.uint8),
                                    "stem_w"),
            numpy_helper.from_array(np.array(STEM_ZERO_POINT, np.uint8), "stem_w_zero_point")]


def _elu_as_max(nodes: list) -> tuple[list, list]:
    """ELU(x) = max(x, exp(min(x, 0)) − 1) for α = 1 (e^x − 1 >= x, equal at 0).

    ORT's Elu kernel is scalar and sits between the NCHWc convolutions; the four element-wise
    nodes are vectorised. Measured on the dart model, 1 thread, sessions alternated in one
    process: 0.90× the time per inference (0.494 -> 0.442 ms), outputs within 5e-7."""
    out, used = [], False
    for n in nodes:
        alpha = next((a.f for a in n.attribute if a.name == "alpha"), 1.0)
        if n.op_type != "Elu" or alpha != 1.0:
            out.append(n)
            continue
        x, y, b = n.input[0], n.output[0], f"{n.output[0]}_elu"
        out += [helper.make_node("Min", [x, "elu_zero"], [f"{b}_neg"]),
                helper.make_node("Exp", [f"{b}_neg"], [f"{b}_exp"]),
                helper.make_node("Sub", [f"{b}_exp", "elu_one"], [f"{b}_em1"]),
                helper.make_node("Max", [x, f"{b}_em1"], [y])]
        used = True
    inits = [numpy_helper.from_array(np.array(0.0, np.float32), "elu_zero"),
             numpy_helper.from_array(np.array(1.0, np.float32), "elu_one")] if used else []
    return out, inits


def build_onnx(net: TTCNet, profile, layout: str = "patch4", batch: int | str = 1,
               opset: int = DEFAULT_OPSET, provenance: dict[str, Any] | None = None
               ) -> onnx.ModelProto:
    """The whole model as ONNX, with the contract in ``metadata_props``."""
    net = net.eval()
    body = _trace_body(net, batch, opset)
    nodes, inits = _stem_nodes(net, layout, opset)
    body_nodes, elu_inits = _elu_as_max(list(body.graph.node))
    contract = make_contract(profile, layout, batch, **{"opset": opset, **(provenance or {})})
    shape = contract["input"]["shape"]
    graph = helper.make_graph(
        nodes + body_nodes,
        "edge_ttc",
        [helper.make_tensor_value_info("x", TensorProto.UINT8, shape)],
        list(body.graph.output),
        inits + elu_inits + list(body.graph.initializer),
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)],
                              producer_name="edge-ttc", producer_version=__version__)
    model.ir_version = body.ir_version
    helper.set_model_props(model, {CONTRACT_KEY: json.dumps(contract)})
    onnx.checker.check_model(model, full_check=True)
    return model
