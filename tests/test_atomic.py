"""The one atomic write (edge_ttc.atomic) and the one model resolver (profiles.model_file)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from edge_ttc import atomic
from edge_ttc.profiles import ModelFileError, load_profile, model_file


def test_a_write_is_whole_or_not_at_all(tmp_path):
    path = tmp_path / "r.json"
    atomic.write_json(path, {"a": 1})
    assert json.loads(path.read_text()) == {"a": 1} and path.read_text().endswith("\n")
    with pytest.raises(RuntimeError), atomic.replacing(path) as tmp:
        tmp.write_text("half a rep")
        raise RuntimeError("interrupted")
    assert json.loads(path.read_text()) == {"a": 1}  # the old file stays
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]  # no leftover .part
    with atomic.replacing(tmp_path / "m.int8.onnx", keep_suffix=True) as tmp:
        assert tmp.name == "m.int8.part.onnx"
        tmp.write_bytes(b"x")
    assert (tmp_path / "m.int8.onnx").read_bytes() == b"x"


def test_one_model_resolver(tmp_path):
    dart = load_profile("dart")
    if not (Path(dart.source).parent / dart.model.file).is_file():
        pytest.skip("no bundled dart model (profiles/models/dart.onnx) in this tree")
    found = model_file(dart)
    assert found.name == "dart.onnx" and found.parent.name == "models"
    given = tmp_path / "m.onnx"
    given.write_bytes(b"")
    assert model_file(dart, given) == given == model_file(None, given)
    with pytest.raises(ModelFileError, match="no such model file"):
        model_file(dart, tmp_path / "missing.onnx")
    with pytest.raises(ModelFileError, match="pass --model"):
        model_file(None)
    other = dataclasses.replace(dart, model=dataclasses.replace(dart.model, file="nope.onnx"))
    with pytest.raises(ModelFileError, match="no such file exists"):
        model_file(other)
