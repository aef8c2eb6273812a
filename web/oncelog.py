"""Log a repeated fault once per kind, then only its count.

A browser can send the same bad input twenty times a second, and a frame that
fails fails again the next frame: a traceback each time would bury the console
and cost the machine more than the fault itself. The first occurrence of each
kind is logged in full; later ones are counted and the count is logged at 10,
100, 1000, ... occurrences.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

__all__ = ["OncePerKind"]


class OncePerKind:
    """Counts faults by kind and logs the first of each (with its traceback, if any).

    Args:
        logger: Where the lines go.
        level: Level of the lines (WARNING by default).
    """

    def __init__(self, logger: logging.Logger, level: int = logging.WARNING) -> None:
        self._logger = logger
        self._level = level
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        """Occurrences so far, by kind."""

    def report(self, kind: str, message: str, *args: Any, exc_info: Any = None) -> int:
        """Count one occurrence of ``kind``; log ``message % args`` if it is the first.

        Returns:
            How many times ``kind`` has occurred, this one included.
        """
        with self._lock:
            n = self.counts.get(kind, 0) + 1
            self.counts[kind] = n
        if n == 1:
            self._logger.log(self._level, message + " (repeats are counted, not logged)", *args, exc_info=exc_info)
        elif _is_power_of_ten(n):
            self._logger.log(self._level, "%s: %d times so far", kind, n)
        return n

    def exception(self, kind: str, message: str, *args: Any) -> int:
        """:meth:`report` with the exception being handled (call it from an ``except`` block)."""
        return self.report(kind, message, *args, exc_info=True)

    def total(self, prefix: str = "") -> int:
        """Occurrences of every kind that starts with ``prefix``."""
        with self._lock:
            return sum(n for k, n in self.counts.items() if k.startswith(prefix))


def _is_power_of_ten(n: int) -> bool:
    while n >= 10 and n % 10 == 0:
        n //= 10
    return n == 1
