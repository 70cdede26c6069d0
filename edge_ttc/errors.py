"""The project's typed exceptions.

Every error a user can cause (a bad file, a bad option, a bad model) is an ``EdgeTTCError``;
the CLI turns one into a single line on stderr and exit status 2, never a traceback.
"""


class EdgeTTCError(Exception):
    """Base class of every error edge-ttc raises on purpose."""


class EventFormatError(EdgeTTCError, ValueError):
    """An event file cannot be read: unknown format, missing geometry, bad header or body."""


class EventFormatWarning(UserWarning):
    """A recording was readable but not clean: truncated, corrupt words skipped, events dropped."""


class ConfigError(EdgeTTCError, ValueError):
    """A profile or a configuration override is invalid (unknown key, wrong type, bad value)."""
