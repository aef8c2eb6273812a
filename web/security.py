"""Who may connect to the teleop server, and what a connected page may send.

**Tokens.** ``teleop serve`` prints two links, like Jupyter's: the operator's,
``http://HOST:PORT/<operator token>``, and a watch-only one with its own token.
The token is the first segment of the page's path because viser's client opens
its websocket at the page's own address minus the query string, so the path
reaches the websocket upgrade and a query would not. A cookie would reach it
too, but a cookie belongs to the whole browser profile, not to one tab: an
operator who also opened the watch link in another tab would turn every tab of
that browser into a watcher (or an operator). Without a valid token the server
answers 401 with a one-line page and refuses the upgrade: no scene, no panel.

**Headers.** A websocket upgrade whose ``Origin`` is not this server's own
(``Origin`` must name the host the ``Host`` header names) is refused, as is any
request whose ``Host`` is a name other than ``localhost`` or one allowed with
``--allow-host`` (DNS rebinding: a page on ``evil.example`` resolved to
127.0.0.1 still says ``Host: evil.example``). IP literals cannot be rebound;
loopback ones are always allowed, others when the server binds a non-loopback
interface. The number of open websockets is capped.

**Messages.** Every frame a page sends is checked before viser decodes it: its
type must be one the page's role may send (a watcher: its camera only), its
fields exactly the ones viser's message class declares, each of the declared
type (numbers finite, tuples of their length), and a ``GuiUpdateMessage`` may
set only ``value``, of the input's own type, on an enabled input of that page.
Anything else is dropped, counted and logged once per kind. viser's share
tunnel is refused whoever asks.

**The hook.** viser 1.1.1 has no option for any of this. Everything passes
through one call: ``websockets.asyncio.server.serve(ws_handler, host, port,
process_request=viser_http_server, max_size=...)`` in
``viser/infra/_infra.py: WebsockServer._background_worker``. :func:`start_server`
replaces ``websockets.asyncio.server.serve`` only while viser's constructor
makes that call (under a lock, and only for viser's own handler) and wraps
what viser passes: ``process_request`` (Host, Origin, token, connection cap),
the connection handler (frames are checked in the connection's ``recv``, the
only way viser reads them) and ``max_size``. :func:`check_viser_internals`
names every viser internal this module relies on; ``tests/test_security.py``
fails when one of them changes.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import dataclasses
import hashlib
import hmac
import http
import inspect
import io
import ipaddress
import logging
import math
import re
import secrets
import socket
import threading
import time
import typing
from typing import Any, Callable, Iterator, Literal, Mapping

import msgspec.msgpack
import viser
import websockets.asyncio.server
from viser import _messages
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

from teleop.errors import ConfigError
from web import memory
from web.oncelog import OncePerKind

__all__ = [
    "OPERATOR_MESSAGES", "WATCH_MESSAGES", "AccessPolicy", "Guard", "Role", "Tokens", "check_token",
    "check_viser_internals", "start_server",
]

_log = logging.getLogger(__name__)

Role = Literal["operator", "watch"]

OPERATOR_MESSAGES: frozenset[str] = frozenset({
    "ViewerCameraMessage",
    "GuiUpdateMessage",
    "CommandTriggerMessage",  # the hotkeys (I J K L, G, H, Space, R)
    "SceneNodeDragMessage",  # dragging the handle on the gripper, or the backdrop
    "SceneNodeClickMessage",
})
"""Message types a page holding the operator token may send (the app still obeys only
the operator in control). Add a type here when the app starts to use one."""
WATCH_MESSAGES: frozenset[str] = frozenset({"ViewerCameraMessage"})
"""Message types a watch-only page may send: its camera, which viser needs to count it connected."""

_TOKEN = re.compile(r"[A-Za-z0-9_-]{16,128}")
_MAX_STR = 1024
_MAX_TUPLE = 64
_MAX_INT = 2**31
_ARENAS = 2  # see web/memory.py
_TRIM_AFTER = 2.0  # [s] after the last disconnect of a burst


def check_token(token: str, what: str = "--token") -> str:
    """``token`` if it can be a teleop token (16..128 of ``A-Z a-z 0-9 _ -``: it goes in a URL path).

    Raises:
        ConfigError: Otherwise, saying what is allowed.
    """
    if not isinstance(token, str) or not _TOKEN.fullmatch(token):
        raise ConfigError(f"{what} must be 16 to 128 characters from A-Z, a-z, 0-9, '_' and '-' "
                          f"(it goes into the URL); got {len(token) if isinstance(token, str) else token!r}"
                          f"{' characters' if isinstance(token, str) else ''}")
    return token


@dataclasses.dataclass(frozen=True)
class Tokens:
    """The secrets in the two links; ``operator=None`` means no token at all (loopback only)."""

    operator: str | None
    """Pages opened with it may become the operator."""
    watch: str | None
    """Pages opened with it watch, and can never become the operator."""

    def __post_init__(self) -> None:
        if (self.operator is None) != (self.watch is None):
            raise ConfigError("give both tokens or neither")
        if self.operator is not None:
            check_token(self.operator, "the operator token")
            check_token(self.watch or "", "the watch token")
            if hmac.compare_digest(self.operator, self.watch or ""):
                raise ConfigError("the watch token must differ from the operator token")

    @classmethod
    def generate(cls) -> Tokens:
        """A fresh random operator token (``secrets.token_urlsafe``) and its watch token."""
        return cls.from_operator(secrets.token_urlsafe(24))

    @classmethod
    def from_operator(cls, token: str) -> Tokens:
        """The operator token given and the watch token derived from it (HMAC-SHA256).

        The same ``--token`` always gives the same two links, and the watch link
        tells nothing about the operator token.
        """
        check_token(token)
        digest = hmac.new(token.encode(), b"teleop watch token", hashlib.sha256).digest()
        watch = base64.urlsafe_b64encode(digest).decode().rstrip("=")[:32]
        return cls(operator=token, watch=watch)

    @classmethod
    def disabled(cls) -> Tokens:
        """No token: every page on ``/`` may operate (``--no-token``, loopback only)."""
        return cls(operator=None, watch=None)

    @property
    def enabled(self) -> bool:
        return self.operator is not None

    def role(self, candidate: str) -> Role | None:
        """The role ``candidate`` grants (compared in constant time), or None."""
        if self.operator is None:
            return "operator" if candidate == "" else None
        got: Role | None = None
        # Both comparisons always run: the time taken says nothing about which matched.
        if hmac.compare_digest(candidate.encode(), self.operator.encode()):
            got = "operator"
        if hmac.compare_digest(candidate.encode(), (self.watch or "").encode()):
            got = "watch"
        return got

    def path(self, role: Role) -> str:
        """The path of the page for ``role`` (``/`` without tokens)."""
        if self.operator is None:
            return "/"
        return "/" + (self.operator if role == "operator" else self.watch or "")


@dataclasses.dataclass(frozen=True)
class AccessPolicy:
    """What the server accepts from browsers."""

    tokens: Tokens
    """The two secrets (or none, on loopback)."""
    bind_host: str = "127.0.0.1"
    """The interface the server binds; decides which ``Host`` headers are this server's."""
    allow_hosts: tuple[str, ...] = ()
    """More host names the server answers to (a reverse proxy's public name)."""
    max_clients: int = 16
    """Open websockets at most; further upgrades are refused with 503."""
    max_message_bytes: int = 256 * 1024
    """Largest frame a page may send [bytes] (viser's own limit is 50 MB)."""
    max_message_rate: float = 200.0
    """Frames per second a page may send on average; more are dropped [1/s]."""
    operator_messages: frozenset[str] = OPERATOR_MESSAGES
    """Message types pages with the operator token may send."""
    watch_messages: frozenset[str] = WATCH_MESSAGES
    """Message types watch-only pages may send."""

    def __post_init__(self) -> None:
        if isinstance(self.max_clients, bool) or not isinstance(self.max_clients, int) or not 1 <= self.max_clients <= 1000:
            raise ConfigError(f"max_clients must be an integer in 1..1000, got {self.max_clients!r}")
        if not 1024 <= self.max_message_bytes <= 50 * 1024 * 1024:
            raise ConfigError(f"max_message_bytes must be in 1 kB..50 MB, got {self.max_message_bytes!r}")
        if not (math.isfinite(self.max_message_rate) and self.max_message_rate > 0):
            raise ConfigError(f"max_message_rate must be a positive number, got {self.max_message_rate!r}")
        for name in self.allow_hosts:
            if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9.-]{1,253}", name):
                raise ConfigError(f"--allow-host takes a host name (letters, digits, '.', '-'), got {name!r}")
        if not self.tokens.enabled and not _is_loopback(self.bind_host):
            raise ConfigError(f"--no-token is allowed on loopback only, not on {self.bind_host!r}: "
                              "anyone who reaches the port could steer the arm")

    @property
    def remote(self) -> bool:
        """Whether the server binds an interface other machines can reach."""
        return not _is_loopback(self.bind_host)


def _is_loopback(host: str) -> bool:
    if host in ("localhost",):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _split_host(value: str) -> tuple[str, int | None] | None:
    """``("name", port)`` of a ``Host`` header or an origin's netloc; None if malformed."""
    v = value.strip().lower()
    if not v or len(v) > 300:
        return None
    if v.startswith("["):
        end = v.find("]")
        if end < 0:
            return None
        host, rest = v[1:end], v[end + 1:]
        if rest and not rest.startswith(":"):
            return None
        port_text = rest[1:] if rest else None
    elif v.count(":") == 1:
        host, port_text = v.split(":")
    elif ":" in v:
        return None  # an IPv6 literal without brackets
    else:
        host, port_text = v, None
    port = None
    if port_text is not None:
        if not port_text.isdigit() or not 0 < int(port_text) < 65536:
            return None
        port = int(port_text)
    host = host.rstrip(".")
    return (host, port) if host else None


# -- message checks -------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Schema:
    required: frozenset[str]
    fields: Mapping[str, Any]


def _schemas() -> dict[str, _Schema]:
    out: dict[str, _Schema] = {}
    for cls in _messages.Message.get_subclasses():
        if not dataclasses.is_dataclass(cls):
            continue
        hints = typing.get_type_hints(cls)
        fields = {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.name in hints}
        required = frozenset(
            f.name for f in dataclasses.fields(cls)
            if f.init and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        )
        out[cls.__name__] = _Schema(required=required, fields=fields)
    return out


def _conforms(value: Any, annotation: Any) -> bool:
    """Whether a decoded msgpack value is of a viser message field's declared type."""
    if annotation is str:
        return isinstance(value, str) and len(value) <= _MAX_STR
    if annotation is bool:
        return isinstance(value, bool)
    if annotation is int:
        return isinstance(value, int) and not isinstance(value, bool) and abs(value) <= _MAX_INT
    if annotation is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if annotation is type(None):
        return value is None
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is typing.Union:
        return any(_conforms(value, a) for a in args)
    if origin is Literal:
        return any(type(value) is type(a) and value == a for a in args)
    if origin is tuple:
        if not isinstance(value, (list, tuple)) or len(value) > _MAX_TUPLE:
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_conforms(v, args[0]) for v in value)
        return len(value) == len(args) and all(_conforms(v, a) for v, a in zip(value, args))
    return False  # Any, dicts, arrays: nothing a page may send unchecked


def _gui_value_problem(handle: Any, value: Any) -> str | None:
    """Why ``value`` cannot be a new value of GUI input ``handle`` (None: it can)."""
    if handle.disabled:
        return "the input is disabled"
    current = handle.value
    if isinstance(current, bool):
        ok = isinstance(value, bool)
    elif isinstance(current, (int, float)):
        ok = _conforms(value, float)
    elif isinstance(current, str):
        ok = isinstance(value, str) and len(value) <= _MAX_STR
        options = getattr(handle, "options", None)
        if ok and options is not None and value not in tuple(options):
            return "not one of the input's options"
    elif isinstance(current, tuple) and current:
        kind = bool if isinstance(current[0], bool) else float if isinstance(current[0], (int, float)) else str
        ok = isinstance(value, (list, tuple)) and len(value) == len(current) and all(_conforms(v, kind) for v in value)
    else:
        ok = False
    return None if ok else f"a {type(value).__name__} for an input holding a {type(current).__name__}"


class _CheckedConnection:
    """What viser's connection handler sees of one websocket: frames it reads were checked first.

    Everything but ``recv`` is the websocket's own (``send``, ``close``, ``subprotocol``, ...).
    """

    def __init__(self, connection: Any, guard: Guard, role: Role) -> None:
        self._connection = connection
        self._guard = guard
        self.role: Role = role
        self.client_id: int | None = None
        self._allowance = guard.policy.max_message_rate
        self._last = time.monotonic()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._connection, name)

    async def recv(self, *args: Any, **kwargs: Any) -> Any:
        while True:
            raw = await self._connection.recv(*args, **kwargs)
            while self._guard.server is None:  # frames that beat start_server's return wait for it
                await asyncio.sleep(0.005)
            problem = self._guard._check_frame(self, raw)
            if problem is None:
                return raw
            kind, detail = problem
            self._guard.faults.report(f"dropped: {kind}", "dropped a message from browser %s (%s): %s: %s",
                                      self.client_id, self.role, kind, detail)

    def _rate_ok(self) -> bool:
        rate = self._guard.policy.max_message_rate
        now = time.monotonic()
        self._allowance = min(rate, self._allowance + (now - self._last) * rate)  # a burst of up to 1 s
        self._last = now
        if self._allowance < 1.0:
            return False
        self._allowance -= 1.0
        return True


_PAGE_401 = (b"<!doctype html><meta charset=utf-8><title>teleop</title>"
             b"<p>This teleop server needs the link with its token: open the address <code>teleop serve</code> "
             b"printed.</p>")
_PAGE_HEADERS = {
    "Cache-Control": "no-store",
    "Referrer-Policy": "no-referrer",  # the page's address holds the token
    "X-Frame-Options": "DENY",
    "Content-Security-Policy": "frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
}


def _response(status: http.HTTPStatus, body: bytes = b"", content_type: str = "text/plain; charset=utf-8") -> Response:
    headers = Headers({"Content-Type": content_type, "Content-Length": str(len(body)), **_PAGE_HEADERS})
    return Response(status.value, status.phrase, headers, body)


class Guard:
    """The checks of one server: HTTP requests, websocket upgrades and every incoming frame.

    Args:
        policy: What to accept.
    """

    def __init__(self, policy: AccessPolicy) -> None:
        self.policy = policy
        self.server: viser.ViserServer | None = None
        """The viser server, once :func:`start_server` returned."""
        self.faults = OncePerKind(_log)
        """Refused requests, dropped messages and errors, counted by kind."""
        self._schemas = _schemas()
        self._live = 0
        self._trim_handle: asyncio.TimerHandle | None = None
        names = {"localhost", *(h.lower().rstrip(".") for h in policy.allow_hosts)}
        if policy.remote:
            names.add(socket.gethostname().lower())
            try:
                ipaddress.ip_address(policy.bind_host)
            except ValueError:
                names.add(policy.bind_host.lower())
        self._names = frozenset(names)

    # -- what the app asks ----------------------------------------------------------
    @property
    def live(self) -> int:
        """Open websockets."""
        return self._live

    def role_of(self, client_id: int) -> Role | None:
        """The role of connected browser ``client_id`` (None if it is not connected)."""
        if self.server is None:
            return None
        connection = self.server._websock_server._live_connections.get(client_id)
        return connection.role if isinstance(connection, _CheckedConnection) else None

    def dropped(self, kind: str = "") -> int:
        """Messages dropped so far whose kind starts with ``kind`` (e.g. ``"SceneNodeDragMessage"``)."""
        return self.faults.total(f"dropped: {kind}")

    def refused(self, kind: str = "") -> int:
        """Requests refused so far whose reason starts with ``kind`` (e.g. ``"Origin"``)."""
        return self.faults.total(f"refused: {kind}")

    # -- HTTP and upgrades ------------------------------------------------------------
    def _host_ok(self, name: str) -> bool:
        try:
            ip = ipaddress.ip_address(name)
        except ValueError:
            return name in self._names
        return ip.is_loopback or self.policy.remote

    def _token_of(self, path: str) -> str | None:
        """The token a request's path carries: its first segment; None if the path has more."""
        segments = [s for s in path.partition("?")[0].split("/") if s]
        if not segments:
            return ""
        return segments[0] if len(segments) == 1 else None

    def _refuse(self, connection: Any, status: http.HTTPStatus, kind: str, detail: str) -> Response:
        peer = getattr(connection, "remote_address", None)
        self.faults.report(f"refused: {kind}", "refused a request from %s: %s", peer[0] if peer else "?", detail)
        return _response(status, (detail + "\n").encode())

    def _process_request(self, viser_http: Callable[[Any, Request], Response | None] | None
                         ) -> Callable[[Any, Request], Response | None]:
        def process_request(connection: Any, request: Request) -> Response | None:
            try:
                host_header = request.headers.get("Host")
                origin = request.headers.get("Origin")
            except Exception:  # noqa: BLE001 - repeated headers (MultipleValuesError)
                return self._refuse(connection, http.HTTPStatus.BAD_REQUEST, "repeated header",
                                    "a Host or Origin header given twice")
            host = _split_host(host_header or "")
            if host is None or not self._host_ok(host[0]):
                return self._refuse(connection, http.HTTPStatus.FORBIDDEN, "Host",
                                    f"Host {host_header!r} is not this server's name (--allow-host adds one)")
            upgrade = "websocket" in (request.headers.get("Upgrade") or "").lower()
            token = self._token_of(request.path)
            role = self.policy.tokens.role(token) if token is not None else None
            if upgrade:
                if origin is not None:
                    theirs = _origin_host(origin)
                    if theirs is None or theirs[0] != host[0] or (host[1] is not None and theirs[1] != host[1]):
                        return self._refuse(connection, http.HTTPStatus.FORBIDDEN, "Origin",
                                            f"a websocket from the page {origin!r}, not from this server")
                if role is None:
                    return self._refuse(connection, http.HTTPStatus.FORBIDDEN, "token",
                                        "a websocket without a valid token")
                if self._live >= self.policy.max_clients:
                    return self._refuse(connection, http.HTTPStatus.SERVICE_UNAVAILABLE, "full",
                                        f"already {self._live} connections (the most this server takes)")
                return None
            if role is None:
                if token == "":  # the bare address: say what is missing, show nothing
                    return _response(http.HTTPStatus.UNAUTHORIZED, _PAGE_401, "text/html; charset=utf-8")
                return self._refuse(connection, http.HTTPStatus.NOT_FOUND, "path", "no such page")
            if viser_http is None:
                return _response(http.HTTPStatus.NOT_FOUND)
            response = viser_http(connection, dataclasses.replace(request, path="/"))
            if response is not None:
                for k, v in _PAGE_HEADERS.items():
                    response.headers[k] = v
            return response

        return process_request

    def _handler(self, viser_handler: Callable[[Any], Any]) -> Callable[[Any], Any]:
        async def handler(connection: Any) -> None:
            token = self._token_of(connection.request.path)
            role = self.policy.tokens.role(token) if token is not None else None
            if role is None:  # process_request refused it already; belt and braces
                await connection.close(1008, "token")
                return
            if self._live >= self.policy.max_clients:  # upgrades that raced past process_request
                self.faults.report("refused: full", "refused a websocket: already %d connections", self._live)
                await connection.close(1013, "server full")
                return
            self._live += 1
            try:
                await viser_handler(_CheckedConnection(connection, self, role))
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # noqa: BLE001 - one line per kind, not a traceback per client
                self.faults.report(f"error: connection: {type(exc).__name__}",
                                   "a browser's connection ended with %s: %s", type(exc).__name__, exc, exc_info=True)
            finally:
                self._live -= 1
                self._schedule_trim()

        return handler

    def _schedule_trim(self) -> None:
        loop = asyncio.get_running_loop()
        if self._trim_handle is not None:
            self._trim_handle.cancel()
        self._trim_handle = loop.call_later(_TRIM_AFTER, memory.trim)

    # -- frames ----------------------------------------------------------------------
    def _check_frame(self, conn: _CheckedConnection, raw: Any) -> tuple[str, str] | None:
        """(kind, detail) of what is wrong with one frame a page sent; None if viser may have it."""
        if conn.client_id is None:
            for cid, c in self.server._websock_server._live_connections.items():  # type: ignore[union-attr]
                if c is conn:
                    conn.client_id = int(cid)
        if not conn._rate_ok():
            return "rate", f"more than {self.policy.max_message_rate:g} messages a second"
        if not isinstance(raw, bytes):
            return "text frame", "viser's messages are binary"
        try:
            message = msgspec.msgpack.decode(raw)
        except (msgspec.DecodeError, ValueError, TypeError) as exc:
            return "undecodable", str(exc)[:100]
        if not isinstance(message, dict):
            return "not a message", type(message).__name__
        kind = message.get("type")
        if not isinstance(kind, str):
            return "not a message", "no type"
        allowed = self.policy.operator_messages if conn.role == "operator" else self.policy.watch_messages
        if kind not in allowed:
            shown = kind if kind in self._schemas else "unknown type"
            return f"{shown}", f"not a message a page with the {conn.role} link may send"
        schema = self._schemas.get(kind)
        if schema is None:
            return "unknown type", kind[:60]
        fields = {k: v for k, v in message.items() if k != "type"}
        extra = set(fields) - set(schema.fields)
        missing = schema.required - set(fields)
        if extra or missing:
            return kind, f"fields {sorted(extra)[:5]} not expected, {sorted(missing)[:5]} missing"
        if kind == "GuiUpdateMessage":
            return self._check_gui_update(conn, fields)
        for name, value in fields.items():
            if not _conforms(value, schema.fields[name]):
                return f"{kind}: {name}", f"{_short(value)} is not a {_type_name(schema.fields[name])}"
        return None

    def _check_gui_update(self, conn: _CheckedConnection, fields: Mapping[str, Any]) -> tuple[str, str] | None:
        uuid, updates = fields.get("uuid"), fields.get("updates")
        if not isinstance(uuid, str) or not isinstance(updates, dict):
            return "GuiUpdateMessage", "malformed"
        if set(updates) != {"value"}:
            # viser would set any attribute named here on the input's state (its callbacks included)
            return "GuiUpdateMessage: not a value", f"sets {sorted(map(str, updates))[:5]}"
        server = self.server
        assert server is not None
        client = server._connected_clients.get(conn.client_id)  # type: ignore[arg-type]
        handle = None
        for gui in ((client.gui,) if client is not None else ()) + (server.gui,):
            handle = gui._gui_input_handle_from_uuid.get(uuid)
            if handle is not None:
                break
        if handle is None:
            return "GuiUpdateMessage: no such input", "an input this page does not have"
        problem = _gui_value_problem(handle, updates["value"])
        if problem is not None:
            return "GuiUpdateMessage: value", problem
        return None

    # -- errors on viser's event loop --------------------------------------------------
    def _loop_exception(self, loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        exc = context.get("exception")
        where = ""
        if exc is not None and exc.__traceback__ is not None:
            tb = exc.__traceback__
            while tb.tb_next is not None:
                tb = tb.tb_next
            where = f" at {tb.tb_frame.f_code.co_filename.rsplit('/', 1)[-1]}:{tb.tb_lineno}"
        kind = f"error: event loop: {type(exc).__name__ if exc else 'message'}{where}"
        self.faults.report(kind, "viser's event loop: %s%s", context.get("message", ""), where,
                           exc_info=(type(exc), exc, exc.__traceback__) if exc is not None else None)

    def _refuse_share(self, *args: Any, **kwargs: Any) -> None:
        self.faults.report("refused: share", "refused to open viser's public share tunnel")
        return None


def _origin_host(origin: str) -> tuple[str, int] | None:
    scheme, sep, rest = origin.strip().lower().partition("://")
    if not sep or scheme not in ("http", "https") or "/" in rest:
        return None
    hp = _split_host(rest)
    if hp is None:
        return None
    return hp[0], hp[1] if hp[1] is not None else (443 if scheme == "https" else 80)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _type_name(annotation: Any) -> str:
    if typing.get_origin(annotation) is None and hasattr(annotation, "__name__"):
        return annotation.__name__
    return str(annotation).replace("typing.", "")


# -- starting viser with the hook ------------------------------------------------------

_HOOK_LOCK = threading.Lock()
_VISER_HANDLER = "WebsockServer._background_worker.<locals>.ws_handler"
"""``__qualname__`` of the connection handler viser passes to ``serve``."""


@contextlib.contextmanager
def _hooked_serve(guard: Guard) -> Iterator[list[int]]:
    """Wrap what viser passes to ``websockets.asyncio.server.serve`` while the block runs.

    Yields a list that gets one entry per wrapped call: empty afterwards means
    viser did not start its server the way this module expects.
    """
    module = websockets.asyncio.server
    real = module.serve
    calls: list[int] = []

    def serve(handler: Any, *args: Any, **kwargs: Any) -> Any:
        if getattr(handler, "__qualname__", "") != _VISER_HANDLER:
            return real(handler, *args, **kwargs)
        calls.append(1)
        kwargs["process_request"] = guard._process_request(kwargs.get("process_request"))
        kwargs["max_size"] = guard.policy.max_message_bytes
        return real(guard._handler(handler), *args, **kwargs)

    with _HOOK_LOCK:
        module.serve = serve  # type: ignore[assignment]
        try:
            yield calls
        finally:
            module.serve = real  # type: ignore[assignment]


def start_server(guard: Guard, *, host: str, port: int, verbose: bool = False) -> viser.ViserServer:
    """A running ``viser.ViserServer`` whose requests and messages ``guard`` checks.

    Raises:
        RuntimeError: viser no longer starts its websocket server the way this
            module hooks it (see :func:`check_viser_internals`); the server is stopped.
    """
    memory.limit_arenas(_ARENAS)
    # viser prints a banner with the bare address, which answers 401 without the
    # token: unless asked for, keep it off the console, where the links are printed.
    quiet = contextlib.nullcontext() if verbose else contextlib.redirect_stdout(io.StringIO())
    with _hooked_serve(guard) as calls, quiet:
        server = viser.ViserServer(host=host, port=port, verbose=verbose)
    try:
        missing = check_viser_internals(server, deep=False)
        if not calls:
            missing.append("viser did not start its websocket server through websockets.asyncio.server.serve")
        if missing:
            raise RuntimeError("web.security cannot guard this viser version: " + "; ".join(missing))
        ws = server._websock_server
        for cls in (_messages.ShareUrlRequest, _messages.ShareUrlDisconnect):
            if cls in ws._incoming_handlers:
                ws.unregister_handler(cls)
        server.request_share_url = guard._refuse_share  # type: ignore[method-assign]
        server._event_loop.call_soon_threadsafe(server._event_loop.set_exception_handler, guard._loop_exception)
    except BaseException:
        server.stop()
        raise
    guard.server = server
    return server


def check_viser_internals(server: viser.ViserServer | None = None, *, deep: bool = True) -> list[str]:
    """What this module relies on in viser and cannot find; empty when all is in place.

    Args:
        server: A server to check instance attributes on (None: classes and sources only).
        deep: Also read viser's source for the calls the hook depends on.
    """
    from viser.infra import _infra

    missing: list[str] = []
    if deep:
        worker = inspect.getsource(_infra.WebsockServer._background_worker)
        for needle in ("websockets.asyncio.server.serve(", "ws_handler,", "process_request=", "max_size=",
                       "self._live_connections[client_id] = connection",
                       "_message_consumer(connection, handle_incoming, message_class)"):
            if needle not in worker:
                missing.append(f"WebsockServer._background_worker no longer has {needle!r}")
        if "await websocket.recv()" not in inspect.getsource(_infra._message_consumer):
            missing.append("_message_consumer no longer reads frames with websocket.recv()")
        for name in ("ShareUrlRequest", "ShareUrlDisconnect", "GuiUpdateMessage", "ViewerCameraMessage",
                     "SceneNodeDragMessage", "CommandTriggerMessage"):
            if not hasattr(_messages, name):
                missing.append(f"viser._messages.{name} is gone")
    if server is not None:
        ws = getattr(server, "_websock_server", None)
        for obj, attr in ((server, "_websock_server"), (server, "_connected_clients"), (server, "_event_loop"),
                          (server, "request_share_url"), (server.gui, "_gui_input_handle_from_uuid"),
                          (ws, "_live_connections"), (ws, "_incoming_handlers")):
            if obj is None or not hasattr(obj, attr):
                missing.append(f"{type(obj).__name__}.{attr} is gone")
    return missing
