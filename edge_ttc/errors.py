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
