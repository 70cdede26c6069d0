"""Typed errors and warnings of the rig ingestion path (motion capture, sync, calibration)."""

from edge_ttc.errors import EdgeTTCError


class RigError(EdgeTTCError, ValueError):
    """Rig data cannot be used as asked: the message names the file and what is missing."""


class MocapError(RigError):
    """A motion-capture export is unreadable, lacks a marker, has unusable gaps or units."""


class SyncError(RigError):
    """No trustworthy clock relation between the DVS and the motion capture was found."""


class CalibrationError(RigError):
    """The LED board calibration failed or is too poor to label recordings with."""


class RigWarning(UserWarning):
    """Usable rig data with something worth knowing: gaps filled, views dropped, outliers."""
