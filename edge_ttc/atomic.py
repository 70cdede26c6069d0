"""Writing a file so that a reader (or a resumed run) sees the old file or the whole new one,
never a torn one: write beside it, then ``os.replace`` (atomic on one filesystem).

Stdlib only, so every package may use it (the edge path, training, export).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["replacing", "write_bytes", "write_json", "write_text"]


@contextmanager
def replacing(path: str | os.PathLike, keep_suffix: bool = False) -> Iterator[Path]:
    """A temporary path beside ``path`` to write; it becomes ``path`` when the block ends
    without an exception, and is removed when one escapes (the old file stays).

    ``keep_suffix``: ``m.part.onnx`` rather than ``m.onnx.part``, for a file that is read
    before it is kept by a tool that goes by the suffix."""
    path = Path(path)
    tmp = path.with_name(f"{path.stem}.part{path.suffix}" if keep_suffix else path.name + ".part")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    with replacing(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str) -> Path:
    with replacing(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_json(path: str | os.PathLike, obj: Any, **dumps: Any) -> Path:
    """``obj`` as indented JSON and a final newline (``dumps``: more json.dumps arguments)."""
    return write_text(path, json.dumps(obj, indent=2, **dumps) + "\n")
