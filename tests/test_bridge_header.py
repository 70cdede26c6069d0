"""One source of truth: the committed C header and PROTOCOL.md tables are what protocol.py makes."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys

from bridge_util import REPO

from firmware_bridge import gen_header
from firmware_bridge import protocol as proto


def test_committed_header_and_spec_are_current():
    problems = gen_header.stale_files()
    assert problems == [], "\n".join(problems)


def test_check_command_passes_on_the_committed_files():
    res = subprocess.run([sys.executable, "-m", "firmware_bridge.gen_header", "--check"],
                         cwd=REPO, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_check_command_fails_on_a_stale_header(tmp_path):
    header, spec = tmp_path / "edge_ttc_link.h", tmp_path / "PROTOCOL.md"
    header.write_text(gen_header.render_header().replace("ETL_ALERT_OFF_FLAGS 18u",
                                                         "ETL_ALERT_OFF_FLAGS 17u"))
    spec.write_text(gen_header.SPEC_PATH.read_text())
    res = subprocess.run([sys.executable, "-m", "firmware_bridge.gen_header", "--check",
                          "--header", str(header), "--spec", str(spec)],
                         cwd=REPO, capture_output=True, text=True)
    assert res.returncode == 1 and "edge_ttc_link.h: stale" in res.stderr
    spec.write_text(spec.read_text().replace("| 18 | 1 | u8 | `flags`", "| 17 | 1 | u8 | `flags`"))
    header.write_text(gen_header.render_header())
    problems = gen_header.stale_files(header, spec)
    assert len(problems) == 1 and "PROTOCOL.md" in problems[0]


def test_a_layout_change_makes_the_committed_files_stale(monkeypatch):
    # Widen ALERT.flags to u16 as a developer might: header, tables and hash must all move.
    fields = tuple(dataclasses.replace(f, kind="u16") if f.name == "flags" else f
                   for f in proto.ALERT.fields)
    monkeypatch.setattr(proto, "MESSAGES", (proto.HELLO, dataclasses.replace(
        proto.ALERT, fields=fields), proto.STATUS))
    assert proto.schema_hash() != proto.SCHEMA_HASH
    monkeypatch.setattr(proto, "SCHEMA_HASH", proto.schema_hash())
    assert len(gen_header.stale_files()) == 2


def test_header_constants_agree_with_protocol():
    text = gen_header.HEADER_PATH.read_text()
    assert f"#define ETL_SCHEMA_HASH 0x{proto.SCHEMA_HASH:08X}UL" in text
    assert f"#define ETL_ALERT_WIRE_SIZE {proto.ALERT.wire_size}u" in text
    assert f"#define ETL_MAX_PAYLOAD {proto.MAX_PAYLOAD}u" in text
    for path in (gen_header.HEADER_PATH, gen_header.HERE / "c" / "edge_ttc_link.c"):
        code = re.sub(r"/\*.*?\*/", "", path.read_text(), flags=re.S)  # drop comments
        assert not re.search(r"\b(float|double|malloc|calloc|realloc|free)\b", code), path
