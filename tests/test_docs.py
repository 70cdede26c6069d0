"""The user docs: the README stays short and undated, and every figure in the docs is what the
report files say (``results/make_results.py`` writes them; a stale document fails here)."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATE = re.compile(r"\b20\d\d-\d\d-\d\d\b")
GENERATED = re.compile(r"<!-- BEGIN GENERATED (\w+).*?<!-- END GENERATED \1 -->", re.S)
DOCS = ["README.md", "docs/design.md", "docs/benchmarks.md", "profiles/models/README.md",
        "RESULTS.md", "CHANGELOG.md", "firmware_bridge/PROTOCOL.md"]


def _make_results():
    spec = importlib.util.spec_from_file_location("make_results",
                                                  REPO / "results" / "make_results.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_readme_is_short_and_keeps_no_dated_log():
    text = (REPO / "README.md").read_text()
    assert len(text.splitlines()) <= 130
    hand_written = GENERATED.sub("", text)
    assert not DATE.findall(hand_written), "dated entries belong in CHANGELOG.md"
    assert {m.group(1) for m in GENERATED.finditer(text)} == {"accuracy", "latency"}


def test_the_docs_state_what_the_reports_say():
    """Each generated document equals what the report files give now (the day a report was
    committed aside: it depends on the checkout)."""
    pytest.importorskip("onnxruntime")
    for path, text in _make_results().documents().items():
        want, have = DATE.sub("DATE", text), DATE.sub("DATE", path.read_text())
        assert have == want, f"{path.relative_to(REPO)} is stale: python results/make_results.py"


@pytest.mark.parametrize("doc", DOCS)
def test_relative_links_resolve(doc):
    path = REPO / doc
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", path.read_text()):
        if "://" in target:
            continue
        assert (path.parent / target).exists(), f"{doc}: link to {target} resolves to nothing"
