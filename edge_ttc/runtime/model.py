"""Loading a model for the edge: onnxruntime session, contract check, warm-up (no torch).

The runner reads the input name, shape and dtype from the session itself (not from what it
expects), validates the model's contract against the profile before anything runs, and warms
up once so the first real readout does not pay for lazy initialisation.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from edge_ttc.bins import R_EDGES_M, THETA_EDGES_DEG
from edge_ttc.runtime.contract import (
    CONTRACT_KEY,
    OUTPUT_NAMES,
    ModelContractError,
    check_contract,
    input_shape,
    parse_contract,
)

_DTYPES = {"tensor(uint8)": np.uint8, "tensor(float)": np.float32}


def session_options(threads: int = 1):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # Spinning workers burn the core the filterbank needs between readouts.
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return so


def open_session(path: str | os.PathLike, threads: int = 1):
    """An onnxruntime session, with unreadable files turned into one clear error."""
    import onnxruntime as ort

    p = Path(path)
    if not p.is_file():
        raise ModelContractError(f"{p}: no such model file")
    try:
        return ort.InferenceSession(str(p), session_options(threads),
                                    providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own Fail/InvalidProtobuf types
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ModelContractError(f"{p}: not a valid ONNX model ({first[:200]})") from None


def read_contract(session, source: str) -> dict:
    meta = session.get_modelmeta().custom_metadata_map
    return parse_contract(meta.get(CONTRACT_KEY), source)


class ModelRunner:
    """One model, checked against one profile, ready to run readouts."""

    def __init__(self, path: str | os.PathLike, profile, threads: int = 1, warmup: int = 5):
        self.path = str(path)
        self.session = open_session(path, threads)
        self.contract = read_contract(self.session, self.path)
        check_contract(self.contract, profile, self.path)
        inp = self.session.get_inputs()
        if len(inp) != 1:
            raise ModelContractError(f"{self.path}: expected one input, found {len(inp)}")
        self.input_name = inp[0].name
        self.input_shape = list(inp[0].shape)
        self.input_dtype = _DTYPES.get(inp[0].type)
        if self.input_dtype is not np.uint8:
            raise ModelContractError(f"{self.path}: input is {inp[0].type}, expected uint8")
        names = [o.name for o in self.session.get_outputs()]
        if tuple(names) != OUTPUT_NAMES:
            raise ModelContractError(f"{self.path}: outputs {names}, expected {list(OUTPUT_NAMES)}")
        self.layout = self.contract["input"]["layout"]
        self.batch_dynamic = not isinstance(self.input_shape[0], int)
        self._feed = {self.input_name: None}
        self._check_shapes(profile)
        self.warm_up(warmup)

    def _check_shapes(self, profile) -> None:
        """The graph itself against the profile, not only its contract's word: the input's
        fixed dimensions, and every output's shape on one run (a head with 7 R bins under a
        dart contract must not alert)."""
        want = input_shape(profile, self.layout)
        got = self.input_shape
        if len(got) != len(want) or any(isinstance(g, int) and g != w
                                        for g, w in zip(got[1:], want[1:], strict=True)):
            raise ModelContractError(f"{self.path}: the graph's input shape {got} does not fit "
                                     f"the profile's {self.layout} tensor {want}")
        n = got[0] if isinstance(got[0], int) else 1
        x = np.zeros([n, *want[1:]], np.uint8)
        tau, p_r, p_theta = self.session.run(None, {self.input_name: x})
        n_r, n_t = len(R_EDGES_M) - 1, len(THETA_EDGES_DEG) - 1
        for name, out, shapes in (("tau", tau, ((n,), (n, 1))), ("p_r", p_r, ((n, n_r),)),
                                  ("p_theta", p_theta, ((n, n_t),))):
            if tuple(out.shape) not in shapes:
                raise ModelContractError(
                    f"{self.path}: output {name!r} has shape {list(out.shape)}, expected "
                    f"{' or '.join(str(list(s)) for s in shapes)} (one τ per readout, the "
                    "profile's R and θ bins)")

    def warm_up(self, n: int) -> None:
        shape = [1 if not isinstance(d, int) else d for d in self.input_shape]
        x = np.zeros(shape, dtype=np.uint8)
        for _ in range(n):
            self.session.run(None, {self.input_name: x})

    def run(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(τ seconds (N,), p(R) (N, 4), p(θ) (N, 12)) for a batch in the model's layout."""
        self._feed[self.input_name] = x
        tau, p_r, p_theta = self.session.run(None, self._feed)
        return tau.reshape(-1), p_r, p_theta
