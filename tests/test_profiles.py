"""Profiles: TOML -> frozen dataclasses, every key checked, loadable by name, path or object."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from edge_ttc.errors import ConfigError
from edge_ttc.filterbank.quantise import burst_peak, burst_scales, reference_burst_events
from edge_ttc.profiles import (
    FilterbankConfig,
    Profile,
    available_profiles,
    load_profile,
    parse_overrides,
    profile_from_dict,
)

REPO = Path(__file__).resolve().parents[1]
TAUS = (200, 477, 1130, 2710, 6470, 15440, 36840, 87871, 200000, 500000)


def test_bundled_profiles_by_name_path_and_object():
    assert {"dart", "ball"} <= set(available_profiles())
    dart = load_profile("dart")
    assert load_profile(REPO / "profiles" / "dart.toml") == dart
    assert load_profile(str(REPO / "profiles" / "dart.toml")) == dart
    assert load_profile(dart) is dart
    fb = dart.filterbank
    assert (fb.step_us, fb.readout_period_us, fb.downscale) == (200, 1000, 4)
    assert fb.taus_us == tuple(float(t) for t in TAUS)
    assert fb.crop == (24, 4, 112, 112)
    assert fb.shape == (20, 112, 112)
    assert fb.channel_order == "polarity-major" and fb.representation == "exp"
    assert fb.channel_names()[0] == "OFF_tau200us" and fb.channel_names()[10] == "ON_tau200us"
    ball = load_profile("ball")
    assert ball.filterbank.readout_period_us == 3000
    assert (dart.sensor.width, dart.sensor.height) == (640, 480)


def test_profiles_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        load_profile("dart").filterbank.step_us = 100


@pytest.mark.parametrize("name, period", [("dart", 1000), ("ball", 3000)])
def test_scales_are_the_documented_burst_rule(name, period):
    """The TOML comment says how the scales were made; hold it to that."""
    fb = load_profile(name).filterbank
    events = reference_burst_events(fb.downscale)
    assert fb.scale == burst_scales(TAUS, 200, events, period)
    # The reference burst reads 255 (give or take the 4-digit rounding: 5e-4) in every channel.
    peak = burst_peak(TAUS, 200, events, period)
    assert all(abs(p * s - 255) <= 255 * 5e-4 for p, s in zip(peak, fb.scale[:10], strict=True))


def _write(tmp_path: Path, text: str, name: str = "p.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _dart_text() -> str:
    return (REPO / "profiles" / "dart.toml").read_text()


@pytest.mark.parametrize("edit, words", [
    (("[filterbank]\n", "[filterbank]\nstep_size = 3\n"), ["step_size", "[filterbank]"]),
    (("[sensor]\n", "[sensor]\ndepth = 3\n"), ["depth", "[sensor]"]),
    (("[sensor]\n", "[frisbee]\nalpha = 1\n[sensor]\n"), ["frisbee", "top level"]),
    (('name = "dart"\n', 'name = "dart"\ncolour = "red"\n'), ["colour"]),
])
def test_unknown_keys_name_the_key_and_the_file(tmp_path, edit, words):
    path = _write(tmp_path, _dart_text().replace(*edit, 1))
    with pytest.raises(ConfigError) as err:
        load_profile(path)
    for w in [*words, str(path)]:
        assert w in str(err.value)


@pytest.mark.parametrize("edit, words", [
    (("step_us = 200", "step_us = 200.5"), ["step_us", "integer"]),
    (("step_us = 200", "step_us = true"), ["step_us", "integer"]),
    (("downscale = 4", 'downscale = "4"'), ["downscale", "integer"]),
    (("crop = [24, 4, 112, 112]", "crop = [24, 4, 112]"), ["crop", "4 values"]),
    (("readout_period_us = 1000", "readout_period_us = 1100"), ["multiple of step_us"]),
    (("crop = [24, 4, 112, 112]", "crop = [24, 4, 114, 112]"), ["multiple of 4"]),
    (("crop = [24, 4, 112, 112]", "crop = [60, 4, 112, 112]"), ["does not fit"]),
    (('representation = "exp"', 'representation = "voxels"'), ["voxels"]),
    (('channel_order = "polarity-major"', 'channel_order = "tau-major"'), ["tau-major"]),
    (("scale = [13.37,", "scale = [-1.0,"), ["positive"]),
    (("taus_us = [200,", "taus_us = [10,"), ["readout_period_us", "float32"]),
    (("step_us = 200\n", ""), ["missing", "step_us"]),
])
def test_bad_values_are_config_errors(tmp_path, edit, words):
    assert edit[0] in _dart_text()
    path = _write(tmp_path, _dart_text().replace(*edit, 1))
    with pytest.raises(ConfigError) as err:
        load_profile(path)
    for w in [*words, str(path)]:
        assert w in str(err.value)


def test_scale_length_must_match_the_representation():
    with pytest.raises(ConfigError, match="needs 2"):
        load_profile("dart", {"filterbank.representation": "bins477"})
    p = load_profile("dart", {"filterbank.representation": "bins477",
                              "filterbank.scale": [16, 16]})
    assert p.filterbank.shape == (2, 112, 112) and p.filterbank.bins_us == 477
    assert p.filterbank.channel_names() == ["OFF_bin477us", "ON_bin477us"]


def test_invalid_toml_and_missing_files(tmp_path):
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_profile(_write(tmp_path, "[filterbank\n"))
    with pytest.raises(ConfigError, match="not found"):
        load_profile(tmp_path / "absent.toml")
    with pytest.raises(ConfigError, match="no profile named 'frisbee'"):
        load_profile("frisbee")


def test_overrides_are_typed_like_the_file():
    p = load_profile("dart", {"filterbank.readout_period_us": 3000, "name": "dart3"})
    assert p.filterbank.readout_period_us == 3000 and p.name == "dart3"
    with pytest.raises(ConfigError, match="must be an integer"):
        load_profile("dart", {"filterbank.readout_period_us": "3000"})
    with pytest.raises(ConfigError, match="unknown key 'bogus'"):
        load_profile("dart", {"filterbank.bogus": 1})
    with pytest.raises(ConfigError, match=r"unknown override key 'nosection\.key'"):
        load_profile("dart", {"nosection.key": 1})
    # Overrides on an object re-validate it.
    with pytest.raises(ConfigError):
        load_profile(load_profile("dart"), {"filterbank.downscale": 0})


def test_parse_overrides():
    assert parse_overrides(["filterbank.readout_period_us=3000",
                            "filterbank.representation=bins477",
                            "filterbank.scale=[16, 16.5]", "name=mine"]) == {
        "filterbank.readout_period_us": 3000, "filterbank.representation": "bins477",
        "filterbank.scale": (16.0, 16.5), "name": "mine"}
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_overrides(["filterbank.scale"])
    with pytest.raises(ConfigError, match=r"name the section: filterbank\.readout_period_us"):
        parse_overrides(["readout_period_us=3000"])
    with pytest.raises(ConfigError, match=r"profile\.source: unknown key"):
        parse_overrides(["profile.source=x"])  # filled in by the loader


def test_dict_round_trip_is_json():
    for name in ("dart", "ball"):
        p = load_profile(name)
        d = json.loads(json.dumps(p.to_dict()))
        assert profile_from_dict(d) == p
    with pytest.raises(ConfigError, match="unknown key 'extra'"):
        profile_from_dict({**load_profile("dart").to_dict(), "extra": 1}, where="model.onnx")


def test_profile_dirs_from_environment(tmp_path, monkeypatch):
    _write(tmp_path, _dart_text().replace('name = "dart"', 'name = "mine"'), "mine.toml")
    monkeypatch.setenv("EDGE_TTC_PROFILES", str(tmp_path))
    p = load_profile("mine")
    assert p.name == "mine" and p.source == str(tmp_path / "mine.toml")
    assert "mine" in available_profiles()


def test_sections_are_one_dataclass_each():
    """What later stages rely on to add their own section: Profile fields typed by dataclass."""
    fields = {f.name: f.type for f in dataclasses.fields(Profile)}
    assert "filterbank" in fields and "sensor" in fields
    assert dataclasses.is_dataclass(FilterbankConfig)
