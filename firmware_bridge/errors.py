"""firmware_bridge's own exceptions.

The robot side runs this library without edge-ttc (pyserial is its only dependency), so its
errors cannot derive from ``edge_ttc.errors``; edge-ttc's command line reports them the way it
reports its own (``edge_ttc.errors.USER_ERRORS``: one line on stderr, exit status 2).
"""


class BridgeError(Exception):
    """Base class of every error firmware_bridge raises on purpose."""


class LinkConfigError(BridgeError, ValueError):
    """Serial link settings are invalid: an unknown key, no port, a value out of range."""
