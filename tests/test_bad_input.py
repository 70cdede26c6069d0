"""The bad-input suite: each command × each class of bad input, as a user or a hostile file would.

Every case runs the CLI's ``main`` in this process (a fresh interpreter per case would cost a
numba and onnxruntime start each) and checks: the exit status; for a refusal, exactly one line
on stderr that names the file (or the setting) and no traceback (``main`` returned instead of
raising); for damage the command recovers from, that the good data was kept. Then hypothesis
feeds the stream decoders and the serial frame decoder byte streams cut at random points.

``pytest --collect-only -q tests/test_bad_input.py`` prints the number of cases (CI does).
"""

from __future__ import annotations

import json
import os
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge_ttc.cli import main
from edge_ttc.errors import EventFormatWarning
from edge_ttc.events import StreamDecoder, read_events, write_events
from edge_ttc.events.example import looming_disc_events

HEADER_END = b"% end\n"
FUZZ = settings(max_examples=60, deadline=None)


# ---- the bad inputs --------------------------------------------------------------------------


def _split(path):
    data = path.read_bytes()
    end = data.index(HEADER_END) + len(HEADER_END)
    return data[:end], data[end:]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """One file (or path) per class of bad input, and the good recording they come from."""
    d = tmp_path_factory.mktemp("bad")
    ev = looming_disc_events(duration_us=30_000)
    good = write_events(d / "good.raw", ev, 640, 480)
    head, body = _split(good)
    rng = np.random.default_rng(7)
    noise = rng.integers(0, 256, 4096, dtype=np.uint8)
    noise[0] = 0x11  # not a header
    out = {"good": good, "empty": d / "empty.raw", "random": d / "random.raw",
           "truncated": d / "truncated.raw", "time_jump": d / "jump.raw",
           "backwards": d / "backwards.raw", "wrong_geometry": d / "small.raw",
           "directory": d / "adir", "missing": d / "missing.raw"}
    out["empty"].write_bytes(b"")
    out["random"].write_bytes(noise.tobytes())
    out["truncated"].write_bytes(head + body[: len(body) // 2 + 1])  # a cut mid-word
    # EVT 2.0, the middle TIME_HIGH replaced by one for 2^33 µs (the probe)
    write_events(out["time_jump"], ev, 640, 480, format="evt2")
    h2, b2 = _split(out["time_jump"])
    w = np.frombuffer(b2, np.uint32).copy()
    th = np.nonzero((w >> 28) == 8)[0]
    w[th[len(th) // 2]] = (8 << 28) | (1 << 27)
    out["time_jump"].write_bytes(h2 + w.tobytes())
    # 30 ms at 5 s, then the same at 0 s: the clock steps back 5 s mid-file
    later = ev.copy()
    later["t"] += 5_000_000
    write_events(d / "later.raw", later, 640, 480)
    out["backwards"].write_bytes(_split(d / "later.raw")[0] + _split(d / "later.raw")[1]
                                 + body)
    small = ev[(ev["x"] < 320) & (ev["y"] < 240)]
    write_events(out["wrong_geometry"], small, 320, 240)  # a good file of another sensor
    out["directory"].mkdir()
    return out


INPUT_CLASSES = ("empty", "random", "truncated", "time_jump", "backwards", "wrong_geometry",
                 "directory", "missing")
REFUSED = {"empty", "random", "directory", "missing"}
# What each command does with each class: 2 = refused with one line; 0 = read, damage counted.
EXPECTED = {
    "info": {k: 2 if k in REFUSED else 0 for k in INPUT_CLASSES},
    # the filterbank renders every readout: a 2^33 µs span is refused (it says how to cut it)
    "filterbank": {k: 2 if k in REFUSED | {"wrong_geometry", "time_jump"} else 0
                   for k in INPUT_CLASSES},
    # the loop jumps over the gap (a counted discontinuity) and steps back with the clock
    "run": {k: 2 if k in REFUSED | {"wrong_geometry"} else 0 for k in INPUT_CLASSES},
}


def _argv(command: str, path, tmp_path) -> list[str]:
    if command == "info":
        return ["info", str(path), "--json"]
    if command == "filterbank":
        return ["filterbank", "--source", str(path), "--out", str(tmp_path / "x.npz"), "--json"]
    return ["run", "--source", str(path), "--quiet", "--report", str(tmp_path / "r.json")]


def _one_line_naming(err: str, name: str) -> str:
    lines = [line for line in err.strip().splitlines() if line]
    assert len(lines) == 1, err
    assert name in lines[0] and ": error: " in lines[0] and "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("command", list(EXPECTED))
@pytest.mark.parametrize("kind", INPUT_CLASSES)
def test_command_with_bad_input(files, tmp_path, capsys, command, kind):
    path = files[kind]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EventFormatWarning)  # said, and counted, elsewhere
        rc = main(_argv(command, path, tmp_path))
    out, err = capsys.readouterr()
    assert rc == EXPECTED[command][kind], err
    if rc == 2:
        _one_line_naming(err, str(path))
        assert not (tmp_path / "x.npz").exists() and not (tmp_path / "r.json").exists()
        return
    good = read_events(files["good"])
    if command in ("info", "filterbank"):
        n = json.loads(out)["events"]
    else:
        n = json.loads((tmp_path / "r.json").read_text())["counters"]["source_events"]
    if kind == "truncated":  # every complete event before the cut
        assert 0 < n < good.size
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", EventFormatWarning)
            assert np.array_equal(read_events(path), good[:n])
    elif kind == "backwards":
        assert n == 2 * good.size
    elif kind == "wrong_geometry":
        assert n == read_events(path).size
    else:
        assert n == good.size
    if command == "run" and kind in ("time_jump", "backwards"):
        report = json.loads((tmp_path / "r.json").read_text())
        jumps = report["counters"]["time_discontinuities"]
        assert jumps["forward"] + jumps["back"] >= 1 and report["steps"] < 200


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their permissions")
@pytest.mark.parametrize("command", list(EXPECTED))
def test_command_with_an_unreadable_file(files, tmp_path, capsys, command):
    path = tmp_path / "locked.raw"
    path.write_bytes(files["good"].read_bytes())
    path.chmod(0)
    assert main(_argv(command, path, tmp_path)) == 2
    _one_line_naming(capsys.readouterr().err, str(path))


# ---- bad output paths: refused before any work -------------------------------------------


@pytest.mark.parametrize("option, where", [
    ("--alerts", "directory"), ("--alerts", "missing_parent"), ("--predictions", "missing_parent"),
    ("--predictions", "directory"), ("--report", "directory")])
def test_run_refuses_a_bad_output_path_first(files, tmp_path, capsys, option, where):
    target = tmp_path if where == "directory" else tmp_path / "nope" / "out.x"
    rc = main(["run", "--source", str(files["good"]), "--quiet", option, str(target)])
    assert rc == 2
    _one_line_naming(capsys.readouterr().err, str(target))


def test_filterbank_out_is_written_by_the_name_given(files, tmp_path, capsys):
    assert main(["filterbank", "--source", str(files["good"]), "--out", str(tmp_path)]) == 2
    _one_line_naming(capsys.readouterr().err, str(tmp_path))
    plain = tmp_path / "tensors"  # no .npz suffix: written as named, not as tensors.npz
    assert main(["filterbank", "--source", str(files["good"]), "--out", str(plain)]) == 0
    assert plain.is_file() and not (tmp_path / "tensors.npz").exists()
    assert np.load(plain)["x"].ndim == 4


# ---- bad settings: a documented range, checked on load -----------------------------------


@pytest.mark.parametrize("setting", [
    "latency.timing_slots=1000000000000", "model.threads=100000", "latency.max_time_jump_us=0",
    "nosuch.key=1", "alerts.lost_after=0", "serial.baud=-1", "serial.queue_frames=100000000",
    "latency.budget_us=100000000000", "sensor.width=100000"])
@pytest.mark.parametrize("command", ["run", "filterbank"])
def test_bad_settings_are_refused_on_load(files, tmp_path, capsys, command, setting):
    argv = [*_argv(command, files["good"], tmp_path), "--set", setting]
    assert main(argv) == 2
    _one_line_naming(capsys.readouterr().err, setting.split("=")[0].split(".")[-1])


# ---- stdin: a headerless stream is refused, a regular file replays as a file --------------


@pytest.fixture
def stdin_from(monkeypatch):
    """Put a file (or bytes) on file descriptor 0 for one call of ``main``."""
    saved = os.dup(0)

    def put(path):
        fd = os.open(path, os.O_RDONLY)
        os.dup2(fd, 0)
        os.close(fd)
    yield put
    os.dup2(saved, 0)
    os.close(saved)


def test_random_bytes_on_stdin_are_refused(files, stdin_from, capsys):
    stdin_from(files["random"])
    assert main(["run", "--source", "-", "--quiet"]) == 2
    line = _one_line_naming(capsys.readouterr().err, "<stdin>")
    assert "--format" in line


def test_a_regular_file_on_stdin_replays_as_a_file(files, stdin_from, tmp_path, capsys):
    stdin_from(files["good"])
    assert main(["run", "--source", "-", "--quiet", "--report", str(tmp_path / "r.json")]) == 0
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["mode"] == "fast" and report["shed_readouts"] == 0
    assert report["counters"]["source_events"] == read_events(files["good"]).size


def test_random_bytes_with_a_stated_format_end_bounded(files, stdin_from, tmp_path, capsys):
    """Random words decode to random TIME_HIGHs: every jump is one counted discontinuity."""
    stdin_from(files["random"])
    rc = main(["run", "--source", "-", "--quiet", "--format", "evt3",
               "--report", str(tmp_path / "r.json")])
    assert rc == 0
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["steps"] < 4096  # at most a few per TIME_HIGH word, not millions


# ---- other commands -----------------------------------------------------------------------


def test_info_takes_a_recording_folder(files, tmp_path, capsys):
    (tmp_path / "rec").mkdir()
    (tmp_path / "rec" / "events.raw").write_bytes(files["good"].read_bytes())
    assert main(["info", str(tmp_path / "rec"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["events"] == read_events(files["good"]).size


def test_serial_port_that_never_takes_a_frame(files, tmp_path, capsys):
    """A wrong --serial: a warning on stderr, delivered/dropped in the summary, exit 3."""
    port = str(tmp_path / "no" / "ttyUSB9")
    rc = main(["run", "--source", str(files["good"]), "--serial", port, "--set",
               "serial.reconnect_max_s=0.1"])
    err = capsys.readouterr().err
    assert rc == 3, err
    assert "warning: serial" in err and port in err
    assert "0 frame(s) delivered" in err and "no frame reached the serial port" in err
    assert "Traceback" not in err


def test_a_model_whose_head_does_not_fit_the_bins_is_refused(tmp_path):
    onnx = pytest.importorskip("onnx", reason="building a test graph needs onnx")
    from onnx import TensorProto, helper

    from edge_ttc.profiles import load_profile
    from edge_ttc.runtime.contract import CONTRACT_KEY, ModelContractError, make_contract
    from edge_ttc.runtime.model import ModelRunner

    profile = load_profile("dart")

    def graph(n_r: int):
        shape = [1, 28, 28, 4, 20, 4]
        nodes = [helper.make_node("Cast", ["x"], ["xf"], to=TensorProto.FLOAT),
                 helper.make_node("ReduceMean", ["xf"], ["tau"], axes=[1, 2, 3, 4, 5],
                                  keepdims=0),
                 helper.make_node("Constant", [], ["p_r"], value=helper.make_tensor(
                     "r", TensorProto.FLOAT, [1, n_r], [1.0 / n_r] * n_r)),
                 helper.make_node("Constant", [], ["p_theta"], value=helper.make_tensor(
                     "t", TensorProto.FLOAT, [1, 12], [1.0 / 12] * 12))]
        g = helper.make_graph(nodes, "g", [helper.make_tensor_value_info(
            "x", TensorProto.UINT8, shape)], [
            helper.make_tensor_value_info("tau", TensorProto.FLOAT, None),
            helper.make_tensor_value_info("p_r", TensorProto.FLOAT, None),
            helper.make_tensor_value_info("p_theta", TensorProto.FLOAT, None)])
        m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)])
        m.ir_version = 8
        helper.set_model_props(m, {CONTRACT_KEY: json.dumps(make_contract(profile, "patch4", 1))})
        path = tmp_path / f"r{n_r}.onnx"
        onnx.save(m, path)
        return path

    ModelRunner(graph(4), profile)  # the same graph with the profile's 4 bins is accepted
    with pytest.raises(ModelContractError, match=r"p_r.*\[1, 7\]"):
        ModelRunner(graph(7), profile)


# ---- fuzzing: decoders fed byte streams cut anywhere ----------------------------------------


def _decode(fmt: str, data: bytes, cuts) -> tuple[np.ndarray, dict]:
    dec = StreamDecoder(fmt, 640, 480)
    parts, last = [], 0
    for cut in [*sorted(c for c in cuts if c <= len(data)), len(data)]:
        parts.append(dec.feed(data[last:cut]))
        last = cut
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EventFormatWarning)
        dec.close()
    return np.concatenate(parts), dec.counters


@FUZZ
@given(st.sampled_from(["evt3", "evt2", "evt21", "dat"]), st.binary(max_size=1200),
       st.lists(st.integers(0, 1200), max_size=6))
def test_stream_decoders_on_random_bytes_cut_anywhere(fmt, data, cuts):
    whole, counters = _decode(fmt, data, [])
    cut, cut_counters = _decode(fmt, data, cuts)
    assert np.array_equal(whole, cut) and counters == cut_counters
    assert ((whole["x"] < 640) & (whole["y"] < 480)).all()


@FUZZ
@given(st.lists(st.integers(0, 0xFFF), min_size=1, max_size=40),
       st.lists(st.integers(0, 600), max_size=4))
def test_evt3_time_high_words_never_move_the_clock_by_more_than_they_say(highs, cuts):
    """Any run of TIME_HIGH words (corrupt ones included): each step is read as at most half
    the 24-bit range either way, so the clock never runs away from the words."""
    words = np.array([0x8000 | h for h in highs] + [0x0000 | 5, 0x2000 | 7], "<u2")
    ev, _ = _decode("evt3", words.tobytes(), cuts)
    steps = np.diff(np.array(highs))
    steps = np.where(steps > 2048, steps - 4096, np.where(steps < -2048 + 1, steps + 4096, steps))
    assert ev.size == 1 and int(ev["t"][0]) == (highs[0] + int(steps.sum())) << 12


@FUZZ
@given(st.binary(max_size=600), st.lists(st.integers(0, 600), max_size=6))
def test_frame_decoder_on_random_bytes_cut_anywhere(data, cuts):
    from firmware_bridge.codec import FrameDecoder

    def frames(chunks):
        dec, out = FrameDecoder(), []
        for c in chunks:
            out.extend(dec.feed(c))
        return out, dec

    whole, _ = frames([data])
    points = sorted(c for c in cuts if c <= len(data))
    pieces = [data[a:b] for a, b in zip([0, *points], [*points, len(data)], strict=True)]
    cut, _ = frames(pieces)
    assert [repr(f) for f in whole] == [repr(f) for f in cut]


# ---- eval on damaged recordings --------------------------------------------------------------


@pytest.fixture(scope="module")
def sim_recording(tmp_path_factory):
    from runtime_util import simulated

    return simulated(tmp_path_factory)


def _copy_recording(src, dst):
    dst.mkdir()
    for name in ("recording.json", "trajectory.csv", "events.raw"):
        (dst / name).write_bytes((src / name).read_bytes())
    return dst


@pytest.mark.slow
@pytest.mark.parametrize("damage", ["header_only", "backwards", "distortion_list"])
def test_eval_on_a_damaged_recording(sim_recording, tmp_path, capsys, damage):
    rec = _copy_recording(sim_recording, tmp_path / "rec")
    raw = rec / "events.raw"
    head, body = _split(raw)
    if damage == "header_only":
        raw.write_bytes(head)
    elif damage == "backwards":  # the second half of the body again: the clock steps back
        words = np.frombuffer(body, "<u2")
        raw.write_bytes(head + body + words[words.size // 2:].tobytes())
    else:  # OpenCV's [k1, k2, p1, p2, k3], as calibration tools write it
        meta = json.loads((rec / "recording.json").read_text())
        d = meta["camera"]["distortion"]
        meta["camera"]["distortion"] = [d["k1"], d["k2"], 0.0, 0.0, 0.0]
        (rec / "recording.json").write_text(json.dumps(meta))
    report = tmp_path / "eval.json"
    rc = main(["eval", "--profile", "dart", "--recordings", str(rec), "--report", str(report),
               "--quiet"])
    err = capsys.readouterr().err
    if damage == "distortion_list":
        assert rc == 0, err
        assert json.loads(report.read_text())["n_readouts"] > 0
    else:
        assert rc == 2
        _one_line_naming(err, str(raw))


def _ncars_dat(path, n: int = 50):
    """A DAT file as N-CARS ships them: an Event2d header without any geometry."""
    t = np.arange(n, dtype=np.uint64) * 100
    x, y, p = np.arange(n, dtype=np.uint64) % 120, np.arange(n, dtype=np.uint64) % 100, 1
    words = t | (((x | (y << np.uint64(14)) | (np.uint64(p) << np.uint64(28)))) << np.uint64(32))
    path.write_bytes(b"% Data file containing Event2d events.\n% Version 2\n" + bytes([0, 8])
                     + words.astype("<u8").tobytes())
    return path


def test_dat_without_geometry_is_readable_and_asked_for_where_pixels_are_mapped(tmp_path,
                                                                               capsys):
    path = _ncars_dat(tmp_path / "obj_004397_td.dat")
    ev = read_events(path)
    assert ev.size == 50 and int(ev["x"].max()) == 49
    assert main(["info", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["geometry_source"] == "unstated"
    for argv in (["filterbank", "--source", str(path), "--out", str(tmp_path / "x.npz")],
                 ["run", "--source", str(path), "--quiet"]):
        assert main(argv) == 2
        assert "--geometry" in _one_line_naming(capsys.readouterr().err, str(path))
    assert main(["filterbank", "--source", str(path), "--geometry", "640x480",
                 "--out", str(tmp_path / "x.npz")]) == 0
