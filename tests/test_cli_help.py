"""Every option of every command says what it is for, and every command that reads one
recording takes it as ``--source`` (a file or a folder)."""

from __future__ import annotations

import argparse

import pytest

from edge_ttc.cli import build_parser, main


def _commands(parser: argparse.ArgumentParser, prefix: str = "edge-ttc"):
    yield prefix, parser
    for action in parser._actions:  # argparse keeps its tree private; there is no public walk
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _commands(sub, f"{prefix} {name}")


def test_every_option_has_help_text():
    missing = []
    for name, parser in _commands(build_parser()):
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction | argparse._SubParsersAction):
                continue
            if not (action.help or "").strip() or action.help == argparse.SUPPRESS:
                missing.append(f"{name} {'/'.join(action.option_strings) or action.dest}")
    assert not missing, f"options without help text: {missing}"


def test_the_walk_sees_nested_commands():
    names = [name for name, _ in _commands(build_parser())]
    assert "edge-ttc recording simulate-session" in names and "edge-ttc run" in names


@pytest.mark.parametrize("command", ["info", "show", "run", "profile", "filterbank"])
def test_a_command_that_reads_one_recording_takes_source(command):
    parser = dict(_commands(build_parser()))[f"edge-ttc {command}"]
    assert any("--source" in a.option_strings for a in parser._actions)


def test_info_and_show_take_a_recording_folder_or_file(dart_recording, tmp_path, capsys):
    events = dart_recording / "events.raw"
    for spelling in (["--source", str(dart_recording)], ["--source", str(events)],
                     [str(events)]):
        assert main(["info", *spelling, "--json"]) == 0
        assert '"events":' in capsys.readouterr().out
    pytest.importorskip("matplotlib")
    for i, spelling in enumerate((["--source", str(events)], [str(dart_recording)])):
        # one frame too: the bottom row's two panels need two columns
        assert main(["show", *spelling, "--out", str(tmp_path / f"{i}.png"), "--frames",
                     str(i + 1)]) == 0
        assert (tmp_path / f"{i}.png").is_file()
    capsys.readouterr()


@pytest.mark.parametrize("argv, message", [
    (["info", "--source", "{missing}"], "no such file or folder; expected an event file or a "
                                        "recording folder"),
    (["info", "--source", "{lone}", "{lone}"], "give the recording once"),
    (["show", "--source", "{lone}", "--out", "x.png"], "a file with no recording.json beside "
                                                       "it (no ground truth); expected a "
                                                       "recording folder"),
    (["eval", "--recordings", "{lone}", "--profile", "dart", "--report", "r.json"],
     "a file with no recording.json beside it"),
    (["dataset", "--profile", "dart", "--recordings", "{lone}", "--out", "d", "--augment", "0",
      "--seed", "0"], "a file; expected a folder of recordings"),
])
def test_errors_name_what_was_expected(argv, message, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    lone = tmp_path / "lone.raw"
    lone.write_bytes(b"% evt 3.0\n")
    subs = {"{missing}": str(tmp_path / "nope.raw"), "{lone}": str(lone)}
    assert main([subs.get(a, a) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
