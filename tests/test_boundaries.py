"""The package boundaries of docs/design.md §4 at run time (``lint-imports`` checks the imports).

Each child process gets a ``sitecustomize`` that puts an import blocker first on the meta path:
every import it refuses fails with ModuleNotFoundError and is written to a log, so a module that
catches the ImportError and carries on is still caught. The blocker is inherited by the
processes the child starts (the demo's receiver), because it rides on PYTHONPATH.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_bridge import protocol as proto
from firmware_bridge.codec import encode

REPO = Path(__file__).resolve().parents[1]

BLOCKER = '''
import importlib.abc
import os
import sys

_FORBID = [m for m in os.environ.get("BLOCK_FORBID", "").split(",") if m]
_ONLY = [m for m in os.environ.get("BLOCK_ONLY", "").split(",") if m]
_LOG = os.environ["BLOCK_LOG"]


def _blocked(name):
    if any(name == m or name.startswith(m + ".") for m in _FORBID):
        return True
    top = name.partition(".")[0]
    return bool(_ONLY) and top not in _ONLY and top not in sys.stdlib_module_names


class _Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if _blocked(name) and (_FORBID or self._exists(name, path)):
            with open(_LOG, "a") as log:
                log.write(name + "\\n")
            raise ModuleNotFoundError(f"{name} is blocked by the test", name=name)
        return None

    def _exists(self, name, path):
        # Probes for modules that exist nowhere (the standard library's "org" of Jython) are
        # not dependencies: leave them to fail on their own.
        return any(f.find_spec(name, path) for f in sys.meta_path
                   if f is not self and hasattr(f, "find_spec"))


sys.meta_path.insert(0, _Blocker())
'''

EDGE_FORBIDDEN = "torch,onnx,onnxscript,edge_ttc.train,export"


def _blocked_env(tmp_path: Path, path: list[Path], **block: str) -> tuple[dict, Path]:
    site = tmp_path / "blocker"
    site.mkdir()
    (site / "sitecustomize.py").write_text(BLOCKER)
    log = tmp_path / "blocked.log"
    log.touch()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(map(str, [site, *path])),
               BLOCK_LOG=str(log), **block)
    return env, log


def test_the_blocker_blocks(tmp_path):
    """The blocker itself works: a blocked import fails and is logged (else the tests below
    could pass with nothing blocked)."""
    env, log = _blocked_env(tmp_path, [REPO], BLOCK_FORBID="json")
    res = subprocess.run([sys.executable, "-c", "import json"], env=env, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode != 0 and "json is blocked by the test" in res.stderr
    assert log.read_text().split() == ["json"]


DEMO = """
import argparse, sys
from edge_ttc.runtime import cli_demo
parser = argparse.ArgumentParser()
cli_demo.configure(parser)
sys.exit(cli_demo.run(parser.parse_args([])))
"""


def test_demo_runs_with_torch_blocked(tmp_path):
    """The demo path (simulate, filterbank, onnxruntime, smoother, alerts over a pty to a
    receiver process) with torch, onnx, edge_ttc.train and export unimportable."""
    if not (REPO / "profiles" / "models" / "dart.onnx").is_file():
        pytest.skip("no bundled dart model (profiles/models/dart.onnx) in this tree")
    env, log = _blocked_env(tmp_path, [REPO], BLOCK_FORBID=EDGE_FORBIDDEN)
    res = subprocess.run([sys.executable, "-c", DEMO], env=env, cwd=REPO,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert log.read_text().split() == []  # not even tried
    assert "robot: HELLO  schema ok" in res.stdout and "0 malformed, 0 lost" in res.stdout
    assert "latency (ms, p50/p99)" in res.stdout


def test_the_command_line_builds_without_torch(tmp_path):
    """Every subcommand module is imported to build the parser; none may need torch for it
    (the training and export commands import it inside ``run``)."""
    env, log = _blocked_env(tmp_path, [REPO], BLOCK_FORBID="torch,onnx,onnxscript")
    for args in (["--help"], ["train", "--help"], ["export", "--help"]):
        res = subprocess.run([sys.executable, "-m", "edge_ttc.cli", *args], env=env, cwd=REPO,
                             capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stderr
    assert log.read_text().split() == []


def _robot_side(tmp_path: Path) -> tuple[Path, dict, Path]:
    """A copy of firmware_bridge alone, and an environment where only the standard library,
    pyserial and that copy can be imported."""
    robot = tmp_path / "robot"
    shutil.copytree(REPO / "firmware_bridge", robot / "firmware_bridge",
                    ignore=shutil.ignore_patterns("__pycache__"))
    env, log = _blocked_env(tmp_path, [robot], BLOCK_ONLY="serial,firmware_bridge")
    return robot, env, log


def test_firmware_bridge_listens_with_pyserial_alone(tmp_path):
    robot, env, log = _robot_side(tmp_path)
    frames = b"".join(encode(m) for m in (
        proto.Hello(proto.PROTOCOL_VERSION, proto.SCHEMA_HASH, model_id=7, session=3),
        proto.Alert(123, 2, 5, 200, 180, -30, 40, flags=1, seq=1),
    ))
    res = subprocess.run([sys.executable, "-m", "firmware_bridge", "--serial", "-", "--json"],
                         input=frames, env=env, cwd=robot, capture_output=True, timeout=60)
    assert res.returncode == 0, res.stderr.decode()
    lines = [json.loads(x) for x in res.stdout.decode().splitlines()]
    assert [r["type"] for r in lines] == ["HELLO", "ALERT", "COUNTERS"]
    assert lines[1]["tau_100us"] == 123 and lines[1]["impact_x_mm"] == -30
    assert lines[2]["frames"] == 2 and lines[2]["bad_crc"] == 0
    assert log.read_text().split() == []


def test_firmware_bridge_link_writes_a_pty_with_pyserial_alone(tmp_path):
    """The serial link (pyserial underneath) from the copy: an ALERT written to a pty and read
    back from its other end, decoded."""
    robot, env, log = _robot_side(tmp_path)
    script = """
import json, os, sys, time
import firmware_bridge
from firmware_bridge import protocol as proto
from firmware_bridge.codec import FrameDecoder
from firmware_bridge.link import LinkConfig, SerialLink

master, slave = os.openpty()
link = SerialLink(LinkConfig(os.ttyname(slave), hello_interval_s=0))
assert link.start(wait_connected_s=5.0)
link.send(proto.Alert(77, 1, 4, 250, 250, 10, -20))
assert link.flush(5.0)
os.set_blocking(master, False)
data, dec, got, deadline = b"", FrameDecoder(), [], time.monotonic() + 10
while not any(isinstance(m, proto.Alert) for m in got) and time.monotonic() < deadline:
    try:
        got += dec.feed(os.read(master, 4096))
    except BlockingIOError:
        time.sleep(0.01)
link.close()
print(json.dumps({"file": firmware_bridge.__file__,
                  "types": [type(m).__name__ for m in got],
                  "tau": [m.tau_100us for m in got if isinstance(m, proto.Alert)],
                  "serial": "serial" in sys.modules, "edge_ttc": "edge_ttc" in sys.modules}))
"""
    res = subprocess.run([sys.executable, "-c", script], env=env, cwd=robot,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert Path(out["file"]).parent == robot / "firmware_bridge"  # the copy, not the repo's
    assert out["types"][0] == "Hello" and out["tau"] == [77]
    assert out["serial"] and not out["edge_ttc"]
    assert log.read_text().split() == []
