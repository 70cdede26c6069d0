"""The one ``--set SECTION.KEY=VALUE`` parser (edge_ttc.overrides): typed reading, the flat
spelling of a command's own keys, refusals of one line that name the key and what it expects."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import pytest

from edge_ttc import overrides as O
from edge_ttc.errors import ConfigError


@dataclass(frozen=True)
class Inner:
    on: bool = False
    count: int = 3
    gain: float = 1.0
    label: str = "a"
    sizes: tuple[int, ...] = (1, 2)
    pair: tuple[float, float] = (0.0, 1.0)
    depth: int = 1  # also a key of the root: a flat "depth" is ambiguous

    def __post_init__(self) -> None:
        if not 1 <= self.count <= 10:
            raise ConfigError(f"inner.count must be in [1, 10], got {self.count}")


@dataclass(frozen=True)
class Root:
    speed: float = 2.0
    depth: int = 0
    inner: Inner = field(default_factory=Inner)


def test_section_keys_are_typed():
    cfg = O.apply(Root(), ["inner.on=true", "inner.count=7", "inner.gain=2", "inner.label=b c",
                           "inner.sizes=[4, 5, 6]", "inner.pair=2.5,3", "root.speed=1e-3"],
                  "root")
    assert cfg.inner == Inner(True, 7, 2.0, "b c", (4, 5, 6), (2.5, 3.0))
    assert cfg.speed == 1e-3 and isinstance(cfg.inner.gain, float)
    assert O.apply(Root(), ["inner.label='x=y'", "inner.sizes="], "root").inner.sizes == ()
    assert O.apply(Root(), ["inner.label='x=y'"], "root").inner.label == "x=y"
    assert O.apply(Root(), ["inner.count=2", "inner.count=5"], "root").inner.count == 5


@pytest.mark.parametrize("text, value", [("true", True), ("1", True), ("false", False),
                                         ("0", False), ("True", True)])
def test_booleans_are_true_false_one_or_zero(text, value):
    assert O.apply(Root(), [f"inner.on={text}"], "root").inner.on is value


@pytest.mark.parametrize("item, message", [
    ("inner.on=yes", "--set inner.on=yes: expected true or false (or 1 or 0)"),
    ("inner.on=off", "--set inner.on=off: expected true or false (or 1 or 0)"),
    ("inner.on=", "--set inner.on=: expected true or false"),
    ("inner.count=2.5", "--set inner.count=2.5: expected an integer"),
    ("inner.count=1e3", "--set inner.count=1e3: expected an integer"),
    ("inner.gain=fast", "--set inner.gain=fast: expected a finite number"),
    ("inner.gain=nan", "--set inner.gain=nan: expected a finite number"),
    ("inner.gain=inf", "--set inner.gain=inf: expected a finite number"),
    ("inner.pair=1,2,3", "--set inner.pair=1,2,3: expected 2 comma-separated values"),
    ("inner.sizes=1,x", "--set inner.sizes=1,x: 'x': expected an integer"),
    ("inner.count=11", "--set inner.count: inner.count must be in [1, 10], got 11"),
    ("inner.cuont=2", "--set inner.cuont: unknown key (did you mean inner.count"),
    ("inner.zzz=2", "--set inner.zzz: unknown key; expected SECTION.KEY with a section of "
                    "inner, root"),
    ("other.count=2", "--set other.count: unknown key"),
    ("inner.count", "--set 'inner.count': expected SECTION.KEY=VALUE"),
    ("=2", "--set '=2': expected SECTION.KEY=VALUE"),
    ("count=2", "--set count: name the section: inner.count"),
    ("depth=2", "--set depth: name the section: root.depth or inner.depth"),
])
def test_refusals_are_one_line_naming_the_key_and_what_it_expects(item, message):
    with pytest.raises(ConfigError) as info:
        O.apply(Root(), [item], "root")
    text = str(info.value)
    assert text.startswith(message) and "\n" not in text


def test_the_flat_spelling_of_the_commands_own_keys():
    assert O.apply(Root(), ["speed=3"], "root").speed == 3.0  # only root has it
    assert O.parse(["speed=3", "inner.count=4"], Root, "root") == {"speed": 3.0,
                                                                   "inner.count": 4}


def test_internal_fields_are_not_keys():
    @dataclass(frozen=True)
    class Loaded:
        name: str = ""
        source: str = ""

    assert list(O.keys(Loaded, "top", internal=("source",))) == ["top.name"]
    with pytest.raises(ConfigError, match=r"top\.source: unknown key"):
        O.parse(["top.source=x"], Loaded, "top", internal=("source",))


def test_help_lines_spell_every_key_as_set_reads_it():
    lines = O.help_lines(Root(), "root")
    assert lines[:2] == ["root.speed=2.0", "root.depth=0"]
    assert "inner.on=false" in lines and "inner.sizes=1,2" in lines
    assert len(lines) == 2 + len(dataclasses.fields(Inner))
    # every line read back gives the same settings
    assert O.apply(Root(), lines, "root") == Root()
    assert O.wants_help(["x.y=1", "help"]) and O.wants_help(["help=1"])
    assert not O.wants_help(["helpful.key=1"])


def test_every_settings_class_round_trips_its_help_lines():
    from edge_ttc.dataset import DatasetConfig
    from edge_ttc.profiles import SmootherConfig
    from edge_ttc.rig.simrig import RigSimConfig
    from edge_ttc.sim.config import SimConfig
    from edge_ttc.train.config import TrainConfig, preset

    for cfg, root in ((SimConfig(object="dart"), "sim"), (DatasetConfig(), "dataset"),
                      (preset("ball"), "train"), (TrainConfig(), "train"),
                      (RigSimConfig(), "rig"), (SmootherConfig(), "smoother")):
        assert O.apply(type(cfg)(), O.help_lines(cfg, root), root) == cfg, root
