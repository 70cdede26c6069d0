"""The project's typed exceptions.

Every error a user can cause (a bad file, a bad option, a bad model) is an ``EdgeTTCError``;
the CLI turns one into a single line on stderr and exit status 2, never a traceback.
"""

from firmware_bridge.errors import BridgeError


class EdgeTTCError(Exception):
    """Base class of every error edge-ttc raises on purpose."""


class EventFormatError(EdgeTTCError, ValueError):
    """An event file cannot be read: unknown format, missing geometry, bad header or body."""


class EventFormatWarning(UserWarning):
    """A recording was readable but not clean: truncated, corrupt words skipped, events dropped."""


class ConfigError(EdgeTTCError, ValueError):
    """A profile or a configuration override is invalid (unknown key, wrong type, bad value)."""


# What the CLI reports as one line and exit status 2. firmware_bridge has its own base class (it
# runs without edge_ttc on the robot side), so its errors are listed beside ours, not derived.
USER_ERRORS: tuple[type[Exception], ...] = (EdgeTTCError, BridgeError)


class OutputPathError(EdgeTTCError, ValueError):
    """An output path cannot be written: a directory, a missing parent, no permission."""


def check_output_file(path, option: str = "output", make_parents: bool = False) -> None:
    """Refuse an output file path now, before any work: one that names a directory, sits in a
    folder that does not exist (``make_parents``: is created now), or cannot be written."""
    import os
    from pathlib import Path

    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise OutputPathError(f"{p}: {option} names a directory, not a file")
    if parent.exists() and not parent.is_dir():
        raise OutputPathError(f"{p}: cannot create its folder: {parent} is a file")
    if make_parents and not parent.exists():
        try:
            parent.mkdir(parents=True)
        except OSError as exc:
            raise OutputPathError(f"{p}: cannot make {option}'s folder: {exc.strerror}") from None
    if not parent.is_dir():
        raise OutputPathError(f"{p}: {option}'s folder {parent} does not exist")
    if (p.exists() and not os.access(p, os.W_OK)) or (not p.exists()
                                                        and not os.access(parent, os.W_OK)):
        raise OutputPathError(f"{p}: {option} cannot be written (permission denied)")
