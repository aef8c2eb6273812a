"""Where a server may listen: the address check that makes a busy or foreign address one line."""

from __future__ import annotations

import socket
from typing import Callable

from teleop.errors import ConfigError

__all__ = ["LOOPBACK", "check_host", "note_port_taken"]

def check_host(host: str, port: int) -> None:
    """Raises ConfigError unless a server could listen on ``host`` (a local address or name).

    viser retries a failed bind on the next port forever, and lets a port out of
    range kill its thread, so both would hang the command instead of failing.
    Whether the port itself is free is left to viser: it takes the next free one,
    and :func:`note_port_taken` says so.
    """
    if not 0 <= port <= 65535:
        raise ConfigError(f"port must be in 0..65535, got {port}")
    try:
        infos = socket.getaddrinfo(host or None, 0, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError) as exc:
        raise ConfigError(f"cannot serve on host {host!r}: {getattr(exc, 'strerror', None) or exc}") from None
    error: OSError | None = None
    for family, kind, proto, _, addr in infos:
        try:
            with socket.socket(family, kind, proto) as probe:
                probe.bind(addr)  # port 0: any free one; only the address is tested
            return
        except OSError as exc:
            error = exc
    raise ConfigError(f"cannot serve on host {host!r}: {error.strerror if error else 'no address'} "
                      "(not an address of this machine?)")


def note_port_taken(asked: int, got: int, out: Callable[[str], None]) -> None:
    """Say so when viser took another port than the one asked for (it was in use)."""
    if asked != 0 and got != asked:
        out(f"teleop: port {asked} is in use; serving on {got} instead")


LOOPBACK = ("127.0.0.1", "localhost", "::1")
