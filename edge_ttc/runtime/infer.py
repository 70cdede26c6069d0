"""The model on the loop's side: its wire id, and inference without allocation.

Which file a profile means is ``edge_ttc.profiles.model_file`` (the one resolver, shared with
``edge-ttc eval``).

``BoundModel`` wraps a ``ModelRunner`` with one onnxruntime I/O binding per input slot: the
readout buffers are the input tensors and the outputs land in preallocated arrays, so a step
allocates nothing and, unlike ``session.run``, holds the GIL only to enter and leave (measured
here: the ingest thread kept running through 99 % of inferences; ``run()`` blocked it for a
third of them), and skips the copies ``run()`` makes (0.52 vs 0.79 ms median, same model).
"""

from __future__ import annotations

import numpy as np

from edge_ttc.hashing import file_sha256


def model_id(contract: dict, path: str) -> int:
    """A u32 naming the model on the wire (HELLO, STATUS): from the checkpoint's sha256."""
    sha = contract.get("checkpoint_sha256") or file_sha256(path)
    return int(str(sha)[:8], 16)


class BoundModel:
    """``run(k)``: inference on input slot ``k``; results in ``tau``, ``p_r``, ``p_theta``."""

    def __init__(self, runner, slots: list[np.ndarray]):
        self.runner = runner
        sess = runner.session
        shape = [d if isinstance(d, int) else 1 for d in runner.input_shape]
        outs = {o.name: o for o in sess.get_outputs()}
        self.tau = np.zeros(1, np.float32)
        self.p_r = np.zeros((1, _width(outs["p_r"], 4)), np.float32)
        self.p_theta = np.zeros((1, _width(outs["p_theta"], 12)), np.float32)
        self._bindings = []
        for buf in slots:
            if list(buf.shape) != shape or buf.dtype != np.uint8 or not buf.flags.c_contiguous:
                raise ValueError(f"slot {buf.shape} {buf.dtype} does not fit input {shape}")
            b = sess.io_binding()
            b.bind_input(runner.input_name, "cpu", 0, np.uint8, shape, buf.ctypes.data)
            for name, arr in (("tau", self.tau), ("p_r", self.p_r), ("p_theta", self.p_theta)):
                b.bind_output(name, "cpu", 0, np.float32, list(arr.shape), arr.ctypes.data)
            self._bindings.append(b)
        self._run = sess.run_with_iobinding
        self.p_r1, self.p_theta1 = self.p_r[0], self.p_theta[0]
        for k in range(len(slots)):  # warm each binding once
            self.run(k)

    def run(self, k: int) -> None:
        self._run(self._bindings[k])


def _width(out, default: int) -> int:
    shape = out.shape
    return shape[-1] if shape and isinstance(shape[-1], int) else default
