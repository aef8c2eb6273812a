"""Trial progress of a running command, for whoever drives it (``teleop sweep``).

A command reports how many of its trials are done; by default nobody listens and
a report costs one lookup. A sweep's worker listens while it runs one cell, so
the sweep can show trials within running cells without the command knowing it
runs in a sweep. The listener is process-wide, not per thread: ``teleop ship``
reports from its pool's threads.
"""

from __future__ import annotations

import contextlib
import threading
from typing import Callable, Iterator

__all__ = ["listening", "report"]

_listener: Callable[[int, int], None] | None = None
_lock = threading.Lock()


def report(done: int, total: int) -> None:
    """``done`` of ``total`` trials are finished (called by the command after each trial)."""
    listener = _listener
    if listener is not None:
        with _lock:  # one report at a time, in the order made
            listener(done, total)


@contextlib.contextmanager
def listening(listener: Callable[[int, int], None]) -> Iterator[None]:
    """Within the block, every :func:`report` in this process calls ``listener(done, total)``."""
    global _listener
    previous, _listener = _listener, listener
    try:
        yield
    finally:
        _listener = previous
