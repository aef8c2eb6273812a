"""Give the memory a departed browser used back to the OS (glibc only; elsewhere a no-op).

Every connection costs the server a few hundred kB of short-lived native
allocations (zstd compressors, message buffers, encoded frames) made from
several threads. glibc gives each contending thread its own malloc arena and
keeps freed memory in them, so after many clients came and went the process
stays at its high-water mark although Python holds none of it (tracemalloc
sees a few hundred kB). Capping the arenas and trimming the heap once the
clients have left brings the resident size back to where it was.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

__all__ = ["limit_arenas", "resident_mb", "trim"]

_log = logging.getLogger(__name__)
_M_ARENA_MAX = -8  # mallopt parameters (malloc.h)
_M_MMAP_THRESHOLD = -3


def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    try:
        lib = ctypes.CDLL(name or "libc.so.6")
        lib.malloc_trim  # noqa: B018 - glibc has it, musl and macOS do not
        lib.mallopt  # noqa: B018
    except (OSError, AttributeError):
        return None
    return lib


_LIBC = _libc()


def limit_arenas(n: int, mmap_threshold: int = 256 * 1024) -> bool:
    """Let glibc create at most ``n`` malloc arenas from now on, and give blocks of
    ``mmap_threshold`` bytes and more their own mappings (process-wide).

    A fixed threshold turns off glibc's sliding one, which after the first large
    buffer is freed serves later ones (each new page's scene, a few MB) from the
    heap, where they stay.

    Returns:
        True if glibc took the settings.
    """
    if _LIBC is None:
        return False
    return bool(_LIBC.mallopt(_M_ARENA_MAX, int(n))) and bool(_LIBC.mallopt(_M_MMAP_THRESHOLD, int(mmap_threshold)))


def trim() -> bool:
    """Return the heap's free memory to the OS (``malloc_trim(0)``; well under a millisecond).

    Returns:
        True if some memory was released.
    """
    if _LIBC is None:
        return False
    return bool(_LIBC.malloc_trim(0))


def resident_mb() -> float:
    """This process's resident set size [MB] (Linux ``/proc``; NaN elsewhere)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")
