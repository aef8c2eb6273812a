"""One exception root for every error a user can cause.

The CLI turns any :class:`TeleopError` into one line on stderr and a non-zero
exit; anything else is a bug and keeps its traceback.
"""

import math
import numbers

__all__ = ["ConfigError", "ModelError", "RecordingError", "TeleopError", "check_count", "check_number"]


class TeleopError(Exception):
    """Root of the errors a user can cause (bad flag, bad file, bad value)."""


class ConfigError(TeleopError):
    """A parameter is outside what is allowed; the message names both."""


class ModelError(TeleopError):
    """An MJCF model file is missing, does not parse or misses a named element."""


class RecordingError(TeleopError):
    """A recording cannot be written or read (not a recording, corrupted, incompatible)."""


def check_number(name: str, value: object, *, lo: float | None = None, hi: float | None = None,
                 positive: bool = False, where: str = "") -> float:
    """``value`` as a float if it is a finite real number (a bool is not) in [lo, hi],
    and > 0 if ``positive``; else a ConfigError naming it (after ``where``, e.g. "ship: ")."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ConfigError(f"{where}{name} must be a finite number, got {value!r}")
    if positive and not value > 0:
        raise ConfigError(f"{where}{name} must be a positive number, got {value!r}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        span = f">= {lo:g}" if hi is None else f"in [{lo:g}, {hi:g}]" if lo is not None else f"<= {hi:g}"
        raise ConfigError(f"{where}{name} must be {span}, got {value!r}")
    return float(value)


def check_count(name: str, value: object, lo: int, *, where: str = "") -> int:
    """``value`` if it is an integer (a bool is not) >= ``lo``; else a ConfigError naming it."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < lo:
        raise ConfigError(f"{where}{name} must be an integer >= {lo}, got {value!r}")
    return int(value)
