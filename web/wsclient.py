"""A raw viser websocket client: what a script can send without a browser.

The tests use it to speak viser's protocol by hand (hostile messages, bad
headers, many connections) and ``teleop bench soak`` for its connect/disconnect
cycles. It sends msgpack dicts with a ``"type"`` (viser's
``infra/_messages.py: Message.deserialize`` reads them) and reads the server's
frames only to keep its send buffer from filling.
"""

from __future__ import annotations

import socket
import threading
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import msgspec.msgpack
import viser
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

__all__ = ["CAMERA", "RawClient", "Refused", "open_raw"]

CAMERA: dict[str, Any] = {
    "type": "ViewerCameraMessage",
    "wxyz": [1.0, 0.0, 0.0, 0.0],
    "position": [0.0, -1.5, 0.5],
    "fov": 0.7,
    "near": 0.01,
    "far": 100.0,
    "image_height": 480,
    "image_width": 640,
    "look_at": [0.3, 0.0, 0.3],
    "up_direction": [0.0, 0.0, 1.0],
}
"""A valid camera message: viser counts a client as connected after its first one."""


class Refused(Exception):
    """The server refused the websocket upgrade; ``status`` is its HTTP status."""

    def __init__(self, status: int, body: bytes) -> None:
        super().__init__(f"HTTP {status}: {body[:200]!r}")
        self.status = status
        self.body = body


class RawClient:
    """One open websocket to a viser server, its frames drained by a thread."""

    def __init__(self, ws: ClientConnection) -> None:
        self.ws = ws
        self.frames = 0
        """Frames received from the server so far."""
        self.close_code: int | None = None
        self._reader = threading.Thread(target=self._drain, name="raw-client", daemon=True)
        self._reader.start()

    def _drain(self) -> None:
        try:
            for _ in self.ws:
                self.frames += 1
        except ConnectionClosed:
            pass
        finally:
            self.close_code = self.ws.close_code

    def send(self, message: dict[str, Any]) -> None:
        """Send one message (a dict with a ``"type"``) as viser's client does."""
        self.ws.send(msgspec.msgpack.encode(message))

    def send_raw(self, data: bytes | str) -> None:
        """Send bytes (or text) as they are."""
        self.ws.send(data)

    @property
    def open(self) -> bool:
        return self._reader.is_alive()

    def close(self) -> None:
        try:
            self.ws.close()
        finally:
            self._reader.join(5.0)


def open_raw(
    url: str,
    *,
    origin: str | None = None,
    host: str | None = None,
    subprotocol: str | None = None,
    camera: bool = True,
    timeout: float = 10.0,
) -> RawClient:
    """Open a websocket the way viser's client does and, by default, send a camera message.

    Args:
        url: ``ws://host:port/PATH`` (the path carries the token, as the page's does).
        origin: ``Origin`` header to send (a browser always sends one); None sends none.
        host: ``Host`` header to send instead of the URL's.
        subprotocol: The viser version protocol; the installed viser's by default.
        camera: Send :data:`CAMERA` once connected, so the server builds a panel.
        timeout: Handshake timeout [s].

    Raises:
        Refused: The server answered the upgrade with an HTTP status instead.
    """
    sock = None
    if host is not None:
        # The Host header comes from the URI: connect the socket to the real
        # address and name the other host in the URI.
        parts = urlsplit(url)
        sock = socket.create_connection((parts.hostname, parts.port or 80), timeout=timeout)
        url = urlunsplit(parts._replace(netloc=host))
    try:
        ws = connect(
            url,
            sock=sock,
            origin=origin,  # type: ignore[arg-type]
            subprotocols=[subprotocol or f"viser-v{viser.__version__}"],  # type: ignore[list-item]
            open_timeout=timeout,
            max_size=None,
            compression=None,
        )
    except InvalidStatus as exc:
        raise Refused(exc.response.status_code, exc.response.body or b"") from None
    client = RawClient(ws)
    if camera:
        client.send(CAMERA)
    return client
