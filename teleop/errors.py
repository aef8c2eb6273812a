"""One exception root for every error a user can cause.

The CLI turns any :class:`TeleopError` into one line on stderr and a non-zero
exit; anything else is a bug and keeps its traceback.
"""

__all__ = ["ConfigError", "ModelError", "RecordingError", "TeleopError"]


class TeleopError(Exception):
    """Root of the errors a user can cause (bad flag, bad file, bad value)."""


class ConfigError(TeleopError):
    """A parameter is outside what is allowed; the message names both."""


class ModelError(TeleopError):
    """An MJCF model file is missing, does not parse or misses a named element."""


class RecordingError(TeleopError):
    """A recording cannot be written or read (not a recording, corrupted, incompatible)."""
