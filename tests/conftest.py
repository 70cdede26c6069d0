"""Shared fixtures: where the real recordings live, a simulated dart and its model, the pty
listeners."""

from __future__ import annotations

from pathlib import Path

import pytest

REAL_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


@pytest.fixture(scope="session")
def real_data() -> Path:
    if not REAL_DATA.is_dir():
        pytest.skip(f"real recordings not found at {REAL_DATA} (../shared/data/real is absent)")
    return REAL_DATA


@pytest.fixture(scope="session")
def dart_recording(tmp_path_factory) -> Path:
    """One simulated dart shot, shared by the runtime tests."""
    import runtime_util

    return runtime_util.simulated(tmp_path_factory, "dart")


@pytest.fixture(scope="session")
def dart_model(tmp_path_factory) -> Path:
    """A small exported dart model, shared by the runtime tests."""
    import runtime_util

    return runtime_util.exported_model(tmp_path_factory, "dart")


@pytest.fixture(scope="session")
def c_listener(tmp_path_factory) -> Path | None:
    """The C listener built once, or None without a C compiler."""
    from bridge_util import build_listener, compilers

    ccs = compilers()
    return build_listener(ccs[0], tmp_path_factory.mktemp("c_listener")) if ccs else None


@pytest.fixture(params=["c", "python"])
def kind(request, c_listener):
    """Which listener reads the pty: the C one or `edge-ttc listen`."""
    if request.param == "c" and c_listener is None:
        pytest.skip("no C compiler (clang, gcc or cc): the C listener cannot be built")
    return request.param


@pytest.fixture
def no_leftover_listeners():
    """Kill listener processes a failing test left behind."""
    from bridge_util import Listener

    yield
    Listener.kill_leftovers()
