"""Issue 13, the server's half: nobody steers, writes files or publishes the server without the secret,
and hostile input costs nothing.

Driven as an attacker would: a raw websocket client speaking viser's msgpack protocol
(``web/wsclient.py``), HTTP requests with forged headers, and real Chromium pages. No test
reaches viser's share service: the tunnel is replaced by one that fails the test, and one
case runs in a network namespace of its own.
"""

from __future__ import annotations

import http.client
import logging
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from conftest import wait_until
from teleop.errors import ConfigError
from web import security
from teleop.recording.session import recording_path
from web.files import LearnerFolder, learner_name
from web.wsclient import CAMERA, Refused, open_raw

ROOT = Path(__file__).resolve().parents[1]


def _ws(app: Any, role: str = "operator") -> str:
    url = app.url if role == "operator" else app.watch_url
    return url.replace("http://", "ws://")


def _raw(app: Any, role: str = "operator", **kwargs: Any) -> tuple[Any, int]:
    """A raw client with ``role``'s link, and its client id once the app built its panel."""
    before = set(app._panels)
    client = open_raw(_ws(app, role), **kwargs)
    new = wait_until(lambda: set(app._panels) - before, timeout=10)
    return client, max(new)


def _get(app: Any, path: str, headers: dict[str, str] | None = None) -> tuple[int, bytes]:
    conn = http.client.HTTPConnection("127.0.0.1", app.port, timeout=10)
    try:
        conn.putrequest("GET", path, skip_host=headers is not None and "Host" in headers)
        for k, v in (headers or {}).items():
            conn.putheader(k, v)
        conn.endheaders()
        r = conn.getresponse()
        return r.status, r.read()
    finally:
        conn.close()


def _uuid(app: Any, cid: int, name: str) -> str:
    return app._panels[cid].handles[name]._impl.uuid


# -- the secret ---------------------------------------------------------------------------


def test_without_the_token_a_connection_gets_no_scene_and_no_control(make_app) -> None:
    app = make_app()
    bare = app.url.rsplit("/", 1)[0].replace("http://", "ws://") + "/"
    for url in (bare, bare + "not-the-token-0123456789", bare + app.tokens.operator + "/x"):
        with pytest.raises(Refused) as info:
            open_raw(url)
        assert info.value.status == 403
    time.sleep(0.3)
    assert app._panels == {} and app.operator_id is None
    status, body = _get(app, "/")
    assert status == 401 and b"token" in body and b"<script" not in body  # no client, no scene
    status, body = _get(app, "/" + app.tokens.operator)
    assert status == 200 and b"<script" in body  # the link serves the page
    assert app.guard.refused("token") == 3


def test_a_script_that_connects_first_is_not_the_operator(make_app) -> None:
    app = make_app()
    watcher, wid = _raw(app, "watch")  # first, and without the operator link
    time.sleep(0.3)
    assert app.operator_id is None
    op, oid = _raw(app, "operator")
    assert app.operator_id == oid
    op.close()
    wait_until(lambda: oid not in app._panels, timeout=10)
    time.sleep(0.3)
    assert app.operator_id is None  # the watcher does not inherit the role
    assert "operator is nobody" in app._panels[wid].handles["role"].content
    watcher.close()


def test_the_newest_page_with_the_operator_link_takes_over(make_app) -> None:
    app = make_app(web={"operator_grace": 0.0})
    first, a = _raw(app)
    second, b = _raw(app)
    watch, w = _raw(app, "watch")
    assert app.operator_id == b  # the newest operator page (a reload, another machine)
    # Hand-over goes to pages with the operator link only.
    assert app._panels[b].handles["handover_to"].options == (f"browser {a}",)
    app.on_handover(b, f"browser {w}")
    assert app.operator_id == b
    second.close()
    wait_until(lambda: app.operator_id == a, timeout=10)  # the remaining operator page, not the watcher
    for c in (first, watch):
        c.close()


@pytest.mark.browser
def test_a_page_opened_from_the_operator_link_steers_and_the_watch_link_only_watches(make_app, open_viewer) -> None:
    app = make_app(web={"operator_grace": 0.0})
    watcher = open_viewer(app, role="watch")
    wait_until(lambda: "watch-only link" in watcher.page.inner_text("body"), timeout=10)
    assert app.operator_id is None and "/teleop/handle" not in watcher.node_names()
    op = open_viewer(app)
    wait_until(lambda: app.operator_id == op.client_id, timeout=10)
    wait_until(lambda: "You are the operator" in op.page.inner_text("body"), timeout=10)
    assert not op.page.url.endswith("/") and app.tokens.operator in op.page.url
    op.page.close()
    wait_until(lambda: op.client_id not in app._panels, timeout=10)
    time.sleep(0.5)
    assert app.operator_id is None
    page = watcher.page.context.new_page()  # the bare address: no scene
    page.goto(app.url.rsplit("/", 1)[0] + "/")
    assert "needs the link with its token" in page.inner_text("body")


def test_a_foreign_origin_or_host_is_refused(make_app) -> None:
    app = make_app()
    url = _ws(app)
    for origin in ("http://evil.example", "null", f"http://127.0.0.1:{app.port + 1}", "http://localhost.evil.example"):
        with pytest.raises(Refused) as info:
            open_raw(url, origin=origin)
        assert info.value.status == 403
    assert app.guard.refused("Origin") == 4
    for host in ("evil.example", f"evil.example:{app.port}", f"127.0.0.1.evil.example:{app.port}"):
        with pytest.raises(Refused) as info:
            open_raw(url, host=host, origin=f"http://{host}")  # DNS rebinding: the page's own name
        assert info.value.status == 403
        status, _ = _get(app, "/" + app.tokens.operator, {"Host": host})
        assert status == 403
    assert app.guard.refused("Host") == 6
    # The server's own origin is accepted, under either of its names, as is a script that sends none.
    for origin, host in ((f"http://127.0.0.1:{app.port}", None), (f"http://localhost:{app.port}", f"localhost:{app.port}"),
                         (None, None)):
        open_raw(url, origin=origin, host=host).close()


@pytest.mark.browser
def test_a_web_page_elsewhere_cannot_open_the_websocket_even_with_the_token(make_app, browser) -> None:
    """A page from another origin (here another port of this machine, so the browser itself lets it try)."""
    import http.server

    import viser

    app = make_app()

    class Evil(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 - http.server's API
            body = b"<title>evil</title>"
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: Any) -> None:
            pass

    evil = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Evil)
    threading.Thread(target=evil.serve_forever, daemon=True).start()
    ctx = browser.new_context()
    try:
        page = ctx.new_page()
        page.goto(f"http://127.0.0.1:{evil.server_address[1]}/")
        result = page.evaluate(
            """(url) => new Promise((done) => { const ws = new WebSocket(url, ['viser-v' + %r]);
                 ws.onopen = () => done('open'); ws.onerror = () => done('refused'); })""" % viser.__version__,
            _ws(app),
        )
        assert result == "refused"
        assert app.guard.refused("Origin") == 1 and app._panels == {}
    finally:
        ctx.close()
        evil.shutdown()


def test_the_number_of_connections_is_capped(make_app) -> None:
    app = make_app(web={"max_clients": 3})
    clients = [_raw(app, "watch")[0] for _ in range(3)]
    with pytest.raises(Refused) as info:
        open_raw(_ws(app, "watch"))
    assert info.value.status == 503
    clients.pop().close()
    wait_until(lambda: app.guard.live == 2, timeout=10)
    clients.append(_raw(app, "watch")[0])
    for c in clients:
        c.close()


# -- files: names, never paths --------------------------------------------------------------


@pytest.mark.parametrize("bad", ["../x", "a/b", "/etc/passwd", "~/x", "~root", "x\x00y", ".hidden", "..", "a b", "", "é"])
def test_a_learner_name_that_could_leave_the_folder_is_refused(bad: str) -> None:
    with pytest.raises(ConfigError, match="learner's name is|give the learner a name"):
        learner_name(bad)


def test_the_page_saves_and_loads_learners_by_name_only(make_app, tmp_path: Path) -> None:
    """Through the real message path: the operator's page types a name and presses the buttons."""
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "victim.npz").write_bytes(b"not yours")
    folder = tmp_path / "learners"
    app = make_app(learner_dir=folder)
    op, cid = _raw(app)
    for name in (str(outside / "victim.npz"), "../outside/victim", "~/victim", "sub/../../outside/victim"):
        op.send({"type": "GuiUpdateMessage", "uuid": _uuid(app, cid, "learner_name"), "updates": {"value": name}})
        wait_until(lambda name=name: app._panels[cid].handles["learner_name"].value == name, timeout=10)
        op.send({"type": "GuiUpdateMessage", "uuid": _uuid(app, cid, "save"), "updates": {"value": True}})
        op.send({"type": "GuiUpdateMessage", "uuid": _uuid(app, cid, "load"), "updates": {"value": True}})
    time.sleep(1.0)
    assert (outside / "victim.npz").read_bytes() == b"not yours"
    assert not folder.exists() or list(folder.iterdir()) == []
    op.send({"type": "GuiUpdateMessage", "uuid": _uuid(app, cid, "learner_name"), "updates": {"value": "mine"}})
    wait_until(lambda: app._panels[cid].handles["learner_name"].value == "mine", timeout=10)
    op.send({"type": "GuiUpdateMessage", "uuid": _uuid(app, cid, "save"), "updates": {"value": True}})
    wait_until(lambda: (folder / "mine.npz").is_file(), timeout=10)
    wait_until(lambda: "mine" in app._panels[cid].handles["learners"].content, timeout=10)
    op.close()


def test_errors_never_tell_whether_a_path_outside_exists(tmp_path: Path) -> None:
    folder = LearnerFolder(tmp_path / "learners")
    (tmp_path / "learners").mkdir()
    texts = set()
    for path in ("/etc/shadow", "/etc/no-such-file", "../../etc/shadow", "../../etc/nothing-here"):
        with pytest.raises(ConfigError) as info:
            folder.load(None, path)
        texts.add(str(info.value))
    assert len(texts) == 1  # one refusal, whatever is there
    os.symlink("/etc/passwd", tmp_path / "learners" / "there.npz")
    os.symlink("/etc/not-there", tmp_path / "learners" / "gone.npz")
    said = []
    for name in ("there", "gone"):
        with pytest.raises(ConfigError) as info:
            folder.load(None, name)
        said.append(str(info.value).replace(name, "NAME"))
    assert said[0] == said[1] and "/etc" not in said[0]


def test_a_symlink_out_of_the_folder_is_never_followed(make_app, tmp_path: Path) -> None:
    outside = tmp_path / "outside"
    outside.mkdir()
    app = make_app(learner_dir=tmp_path / "learners")
    app.session.save_learner(outside / "real.npz")  # a valid learner, outside the folder
    before = (outside / "real.npz").read_bytes()
    (tmp_path / "learners").mkdir()
    os.symlink(outside / "real.npz", tmp_path / "learners" / "link.npz")
    with pytest.raises(ConfigError, match="symlink"):
        app.learners.load(app.session, "link")
    with pytest.raises(ConfigError, match="not a learner file"):
        app.learners.save(app.session, "link")
    assert (outside / "real.npz").read_bytes() == before
    assert (tmp_path / "learners" / "link.npz").is_symlink()


def test_a_fifo_or_stdin_as_a_learner_does_not_freeze_the_server(make_app, tmp_path: Path) -> None:
    folder = tmp_path / "learners"
    folder.mkdir()
    os.mkfifo(folder / "fifo.npz")
    os.symlink("/proc/self/fd/0", folder / "stdin.npz")
    os.symlink("/dev/zero", folder / "zero.npz")
    app = make_app(learner_dir=folder)
    for name in ("fifo", "stdin", "zero"):
        done = threading.Event()

        def load(name: str = name) -> None:
            app.on_learner_file(0, "load", name)  # the handler the Load button calls
            done.set()

        t = threading.Thread(target=load, daemon=True)
        steps = app.loop.steps
        t.start()
        assert done.wait(10), f"loading {name!r} hangs"
        wait_until(lambda: app.loop.steps > steps + 5, timeout=10)  # the control loop goes on
    assert app.loop.stats().error is None


# -- the share tunnel ----------------------------------------------------------------------


class _NoTunnel:
    """Stands in for viser's ViserTunnel: fails the test instead of reaching the share service."""

    made: list[Any] = []

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        _NoTunnel.made.append(args)
        raise AssertionError("viser tried to open its public share tunnel")


@pytest.mark.browser
def test_a_share_url_request_is_refused_whoever_asks(make_app, open_viewer, monkeypatch) -> None:
    import viser._viser

    _NoTunnel.made = []
    monkeypatch.setattr(viser._viser, "ViserTunnel", _NoTunnel)
    app = make_app()
    for role in ("operator", "watch"):
        c, _ = _raw(app, role)
        c.send({"type": "ShareUrlRequest"})
        c.close()
    page = open_viewer(app)
    page.send({"type": "ShareUrlRequest"})
    time.sleep(1.0)
    assert app.server.request_share_url() is None  # the server's own call is refused too
    assert _NoTunnel.made == []
    assert app.guard.dropped("ShareUrlRequest") == 3 and app.guard.refused("share") == 1


_SHARE_SCRIPT = r"""
import sys, time
import viser._viser
from web import app as webapp
from web.wsclient import open_raw

made = []
class Counting(viser._viser.ViserTunnel):  # the real tunnel: only the namespace stops it
    def __init__(self, *args, **kwargs):
        made.append(args)
        super().__init__(*args, **kwargs)
viser._viser.ViserTunnel = Counting
session, mouse = webapp.make_session()
app = webapp.TeleopApp(session, mouse, webapp.WebConfig(port=0, nice=None, realtime_priority=0, server_priority=0))
c = open_raw(app.url.replace("http://", "ws://"))
c.send({"type": "ShareUrlRequest"})
time.sleep(2.0)
print("tunnels", len(made), flush=True)
app.server.stop()
"""


def _unshare_works() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    r = subprocess.run(["unshare", "-n", "true"], capture_output=True)
    return r.returncode == 0


@pytest.mark.skipif(not _unshare_works(), reason="needs unshare -n (root, or user namespaces)")
def test_a_share_url_request_is_refused_in_a_namespace_with_only_loopback() -> None:
    r = subprocess.run(
        ["unshare", "-n", "sh", "-c", f'ip link set lo up && exec "{sys.executable}" -c "$0"', _SHARE_SCRIPT],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )
    assert r.returncode == 0, r.stderr
    assert "tunnels 0" in r.stdout, r.stdout + r.stderr


# -- hostile messages ------------------------------------------------------------------------


def test_a_drag_with_two_numbers_for_a_point_is_dropped_and_every_page_stays_live(make_app, caplog) -> None:
    app = make_app()
    op, cid = _raw(app)
    wait_until(lambda: app._panels[cid].grip_handle is not None, timeout=10)
    for _ in range(50):
        op.send({"type": "SceneNodeDragMessage", "phase": "update", "name": "/teleop/handle", "instance_index": None,
                 "start_position": [0.0, 0.0, 0.0], "start_screen_pos": [0.5, 0.5], "end_position": [0.3, 0.3],
                 "end_screen_pos": [0.5, 0.5], "button": "left", "modifier": None, "owner": str(cid)})
    wait_until(lambda: app.guard.dropped("SceneNodeDragMessage: end_position") == 50, timeout=10)
    assert app.mouse.target is None and not app.mouse.dragging  # nothing reached the mouse inbox
    first = app.status_md.content
    wait_until(lambda: app.status_md.content != first, timeout=10)  # the status goes on changing
    assert app._frame_errors.counts == {}
    logged = [r.getMessage() for r in caplog.records if r.name == "web.security"]
    assert len(logged) == 2 and "10 times so far" in logged[1]  # the first in full, then only the count at 10
    op.close()


def test_a_watcher_cannot_set_attributes_of_its_widgets(make_app) -> None:
    app = make_app()
    op, oid = _raw(app)
    watcher, wid = _raw(app, "watch")
    own, _ = _raw(app)  # a page with the operator link that was taken over from
    wait_until(lambda: app.operator_id is not None, timeout=10)
    app.on_handover(app.operator_id, f"browser {oid}")
    assert app.operator_id == oid
    for client, cid in ((watcher, wid), (own, max(app._panels))):
        for name in ("k", "k_mode", "record"):
            for updates in ({"props": 1}, {"update_cb": 1}, {"sync_cb": "x"}, {"disabled": False},
                            {"value": 0.5, "label": "x"}):
                client.send({"type": "GuiUpdateMessage", "uuid": _uuid(app, cid, name), "updates": updates})
    time.sleep(0.5)
    for cid in app._panels:
        handle = app._panels[cid].handles["k"]
        assert callable(handle._impl.sync_cb) or handle._impl.sync_cb is None
        assert isinstance(handle._impl.update_cb, list) and handle.disabled  # (props=1 made this raise)
    # A page that connects later still gets its panel and role (the role code touches every panel).
    late, lid = _raw(app, "watch")
    wait_until(lambda: "Watching" in app._panels[lid].handles["role"].content, timeout=10)
    # The operator's actions still reach every panel.
    op.send({"type": "GuiUpdateMessage", "uuid": _uuid(app, oid, "k_mode"), "updates": {"value": "slider"}})
    wait_until(lambda: app.settings.k_mode == "slider", timeout=10)
    wait_until(lambda: all(p.handles["k_mode"].value == "slider" for p in app._panels.values()), timeout=10)
    op.send({"type": "GuiUpdateMessage", "uuid": _uuid(app, oid, "k"), "updates": {"value": 0.37}})
    wait_until(lambda: abs(app.session.k_slider - 0.37) < 1e-9, timeout=10)
    assert app.loop.stats().error is None
    for c in (op, watcher, own, late):
        c.close()


def test_messages_of_unexpected_types_and_shapes_are_dropped(make_app, caplog) -> None:
    app = make_app()
    op, cid = _raw(app)
    k_mode = _uuid(app, cid, "k_mode")
    bad: list[Any] = [
        {"type": "NoSuchMessage"},
        {"type": "FileTransferStartUpload", "source_component_uuid": "x", "transfer_uuid": "y", "filename": "f",
         "mime_type": "x", "part_count": 10**6, "size_bytes": 10**12},
        {"type": "GetRenderResponseMessage", "payload": b"x" * 1000},
        {"type": "ViewerCameraMessage", **{**CAMERA, "fov": float("nan")}},
        {"type": "ViewerCameraMessage", **{**CAMERA, "position": [0.0, 0.0]}},
        {"type": "ViewerCameraMessage", **{**CAMERA, "extra": 1}},
        {"type": "ViewerCameraMessage", "wxyz": [1, 0, 0, 0]},
        {"type": "GuiUpdateMessage", "uuid": k_mode, "updates": {"value": "both"}},
        {"type": "GuiUpdateMessage", "uuid": k_mode, "updates": {"value": 3}},
        {"type": "GuiUpdateMessage", "uuid": "no-such-uuid", "updates": {"value": 1}},
        {"type": "GuiUpdateMessage", "uuid": k_mode, "updates": "value"},
        {"type": "SceneNodeDragMessage", "phase": "start", "name": "/teleop/handle", "instance_index": None,
         "start_position": [0.0, 0.0, 0.0], "start_screen_pos": [0.5, 0.5], "end_position": [0.0, 0.0, 0.0],
         "end_screen_pos": "0.5,0.5", "button": "left", "modifier": None, "owner": str(cid)},
        {"type": "TransformControlsUpdateMessage", "name": "/teleop/handle", "owner": str(cid),
         "wxyz": [1, 0, 0, 0], "position": [0.3, 0.0, 0.3]},  # no gizmo here: not a message this UI takes
        {"type": "CommandTriggerMessage", "uuid": 7},
    ]
    for message in bad:
        for _ in range(20):
            op.send({k: v for k, v in message.items()})
    op.send_raw("text, not msgpack")
    op.send_raw(b"\xc1\xff\x00 not msgpack")
    op.send_raw(b"\x93\x01\x02\x03")  # a msgpack list, not a message
    wait_until(lambda: app.guard.dropped() >= 20 * len(bad) + 3, timeout=10)
    assert op.open and app.settings.k_mode == "auto"  # the connection and the settings are unharmed
    logged = [r for r in caplog.records if r.name == "web.security"]
    assert len(logged) <= 2 * len(app.guard.faults.counts)  # per kind: the first in full, then the count at 10
    assert app.loop.stats().error is None
    op.close()


def test_a_frame_that_fails_to_render_is_logged_once_per_kind(make_app, caplog) -> None:
    app = make_app()
    with caplog.at_level(logging.ERROR, logger="web.app"):
        real = app.session.predict_from
        app.session.predict_from = lambda *a: (_ for _ in ()).throw(RuntimeError("broken predictor"))
        wait_until(lambda: app._frame_errors.total() >= 10, timeout=20)
        app.session.predict_from = real
    tracebacks = [r for r in caplog.records if r.name == "web.app" and r.exc_info]
    assert len(tracebacks) == 1 and app._frame_errors.counts["render: RuntimeError"] >= 10


_MEMORY_SERVER = r"""
import gc, sys, tempfile
from web import app as webapp
from web.memory import resident_mb, trim
session, mouse = webapp.make_session(wait_for_start=False)
config = webapp.WebConfig(host="127.0.0.1", port=0, env_map=False, shadows=False, nice=None, max_clients=60)
tmp = tempfile.mkdtemp()
app = webapp.TeleopApp(session, mouse, config, record_dir=tmp, learner_dir=tmp)
app.start()
print(app.watch_url.replace("http://", "ws://"), flush=True)
for line in sys.stdin:
    if line.startswith("count"):
        print(len(app._panels), app.guard.live, flush=True)
    elif line.startswith("rss"):  # what is still held, not garbage a later collection would free
        gc.collect()
        trim()
        print(resident_mb(), flush=True)
app.stop()
"""


@pytest.mark.slow
def test_memory_returns_to_its_level_after_many_clients_leave() -> None:
    # The server runs in a process of its own: measured inside the test process, the
    # figure depended on what the tests before it had left in the heap.
    server = subprocess.Popen([sys.executable, "-c", _MEMORY_SERVER], cwd=ROOT, stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    script = textwrap.dedent("""
        import sys
        from web.wsclient import open_raw
        url, n = sys.argv[1], int(sys.argv[2])
        for line in sys.stdin:
            clients = [open_raw(url) for _ in range(n)]
            print("open", flush=True)
            sys.stdin.readline()
            for c in clients:
                c.close()
            print("closed", flush=True)
    """)
    n = 50
    assert server.stdin is not None and server.stdout is not None
    url = server.stdout.readline().strip()
    proc = subprocess.Popen([sys.executable, "-c", script, url, str(n)], cwd=ROOT,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert proc.stdin is not None and proc.stdout is not None

    def ask(what: str) -> str:
        server.stdin.write(what + "\n")
        server.stdin.flush()
        return server.stdout.readline().strip()

    def round_trip() -> None:
        proc.stdin.write("go\n")
        proc.stdin.flush()
        proc.stdout.readline()
        wait_until(lambda: ask("count") == f"{n} {n}", timeout=60)
        proc.stdin.write("go\n")
        proc.stdin.flush()
        proc.stdout.readline()
        wait_until(lambda: ask("count") == "0 0", timeout=60)
        time.sleep(3.0)  # the trim after the last disconnect

    try:
        # Warm-up: caches, the thread pool, lazily built schemas; the C heap's own
        # high-water mark levels off after the second round (docs/benchmarks.md).
        round_trip()
        round_trip()
        start = float(ask("rss"))
        for _ in range(4):
            round_trip()
        growth = float(ask("rss")) - start
    finally:
        proc.stdin.close()
        proc.wait(30)
        server.stdin.close()
        server.wait(30)
    print(f"RSS {start:.0f} MB after two warm-up rounds of {n} clients; {growth:+.1f} MB after 4 more rounds")
    assert growth < 10.0


# -- faults keep the work -----------------------------------------------------------------------


def _fd_of(path: Path) -> int:
    for name in os.listdir("/proc/self/fd"):
        try:
            if os.readlink(f"/proc/self/fd/{name}") == str(path):
                return int(name)
        except OSError:
            continue
    raise AssertionError(f"{path} is not open")


def _fill_disk(path: Path) -> None:
    """Every later write to the open ``path`` fails with ENOSPC, as on a full disk."""
    full = os.open("/dev/full", os.O_WRONLY)
    try:
        os.dup2(full, _fd_of(path))
    finally:
        os.close(full)


@pytest.mark.browser
def test_a_recording_that_fails_says_so_in_the_panel_and_the_session_goes_on(make_app, open_viewer,
                                                                             tmp_path: Path) -> None:
    from teleop.recording import read_recording

    app = make_app(record_dir=tmp_path)
    said: list[str] = []
    app.on_recording_failed = said.append
    v = open_viewer(app)
    wait_until(lambda: app.operator_id == v.client_id, timeout=10)
    app.on_record(v.client_id, True)
    path = wait_until(lambda: recording_path(app.session), timeout=10)
    wait_until(lambda: "Recording to" in v.page.inner_text("body"), timeout=10)
    time.sleep(1.0)
    _fill_disk(path)
    t0 = time.monotonic()
    wait_until(lambda: "Recording failed" in v.page.inner_text("body"), timeout=10)
    print(f"the panel said so {time.monotonic() - t0:.2f} s after the disk filled")
    assert said and "No space left on device" in said[0] and path.name in said[0]
    assert recording_path(app.session) is None and not v.page.get_by_role("checkbox", name="Record").is_checked()
    steps = app.loop.steps
    wait_until(lambda: app.loop.steps > steps + 10, timeout=10)  # the session goes on
    assert app.loop.stats().error is None
    assert len(read_recording(path).steps) > 0  # what was written before is there
    # The next recording is a new file, and the failure note goes.
    app.on_record(v.client_id, True)
    wait_until(lambda: recording_path(app.session) is not None and recording_path(app.session) != path, timeout=10)
    wait_until(lambda: "Recording failed" not in v.page.inner_text("body"), timeout=10)
    app.on_record(v.client_id, False)


def test_teleop_serve_says_on_the_console_when_its_recording_fails(tmp_path: Path) -> None:
    from web.serving import serve

    said: list[str] = []
    stop = threading.Event()
    t = threading.Thread(target=serve, kwargs=dict(port=0, record=tmp_path, until=stop.is_set, out=said.append),
                         daemon=True)
    t.start()
    try:
        opened = wait_until(lambda: next((s for s in said if "teleop: open http" in s), None), timeout=60)
        url = next(w for w in opened.split() if w.startswith("http://"))
        path = next(tmp_path.iterdir())
        time.sleep(1.0)
        _fill_disk(path)
        # Nobody has pressed Start, so no steps are taken; the operator arriving is an event to write.
        operator = open_raw(url.replace("http://", "ws://"))
        t0 = time.monotonic()
        line = wait_until(lambda: next((s for s in said if "recording failed" in s), None), timeout=10)
        print(f"said on the console {time.monotonic() - t0:.2f} s after the disk filled: {line}")
        assert path.name in line and "the session goes on" in line
        operator.close()
    finally:
        stop.set()
        t.join(30)
    assert not t.is_alive() and any("stopped after" in s for s in said)


# -- the command line --------------------------------------------------------------------------


def _serve_lines(*args: str, cwd: Path, env: dict[str, str] | None = None) -> tuple[subprocess.Popen, list[str]]:
    proc = subprocess.Popen([sys.executable, "-m", "teleop.cli", "serve", "--port", "0", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd,
                            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})})
    lines = []
    assert proc.stdout is not None
    for line in proc.stdout:
        lines.append(line)
        if "teleop: open http" in line:
            break
    return proc, lines


def _stop(proc: subprocess.Popen) -> str:
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    return out


def test_teleop_serve_prints_an_operator_link_and_a_watch_link(tmp_path: Path) -> None:
    import urllib.error
    import urllib.request

    token = "a-fixed-token-for-this-test"
    proc, lines = _serve_lines("--token", token, cwd=tmp_path)
    try:
        text = "".join(lines)
        op_url = lines[-1].split()[2]
        watch_url = next(line for line in lines if "watch-only link" in line).split()[-1]
        assert op_url.endswith("/" + token) and watch_url.endswith("/" + security.Tokens.from_operator(token).watch)
        assert token not in watch_url
        for url in (op_url, watch_url):
            with urllib.request.urlopen(url, timeout=10) as r:
                assert r.status == 200 and r.headers["Referrer-Policy"] == "no-referrer"
        with pytest.raises(urllib.error.HTTPError) as info:
            urllib.request.urlopen(op_url.rsplit("/", 1)[0] + "/", timeout=10)
        assert info.value.code == 401
        assert "keep this link secret" in text
    finally:
        _stop(proc)
    # The token may come from the environment (kept out of the process list).
    proc, lines = _serve_lines(cwd=tmp_path, env={"TELEOP_TOKEN": token})
    try:
        assert lines[-1].split()[2].endswith("/" + token)
    finally:
        _stop(proc)


def test_teleop_serve_refuses_a_bad_token_and_no_token_off_loopback(tmp_path: Path) -> None:
    for argv, words in (
        (["--token", "short"], "--token must be 16 to 128"),
        (["--token", "has/a/slash/in/it/xxxxxxxx"], "--token must be"),
        (["--no-token", "--host", "0.0.0.0"], "--no-token is allowed on loopback only"),
        (["--no-token", "--token", "x" * 20], "exclude each other"),
        (["--allow-host", "evil/example"], "--allow-host takes a host name"),
        (["--max-clients", "0"], "max-clients"),
    ):
        r = subprocess.run([sys.executable, "-m", "teleop.cli", "serve", "--port", "0", *argv],
                           capture_output=True, text=True, timeout=60, cwd=tmp_path)
        assert r.returncode == 2, r.stderr
        assert words in r.stderr and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_no_token_serves_the_bare_address_on_loopback_with_a_warning(tmp_path: Path) -> None:
    import urllib.request

    proc, lines = _serve_lines("--no-token", cwd=tmp_path)
    try:
        assert any("warning: --no-token" in line for line in lines)
        url = lines[-1].split()[2]
        assert url.endswith("/")
        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.status == 200
    finally:
        _stop(proc)


def test_the_host_warning_says_what_a_visitor_could_do_and_what_stops_them(tmp_path: Path) -> None:
    proc, lines = _serve_lines("--host", "0.0.0.0", cwd=tmp_path)
    try:
        warning = next(line for line in lines if line.startswith("warning: serving on"))
        for words in ("steer the arm", "save and load learners", "start and stop recordings", "token", "TLS"):
            assert words in warning, warning
    finally:
        _stop(proc)


# -- the hook ---------------------------------------------------------------------------------


def test_viser_internals_the_guard_relies_on_are_in_place(make_app) -> None:
    """Fails when a viser upgrade changes what web/security.py hooks: re-check it, then update the version."""
    import viser

    assert viser.__version__ == "1.1.1", "web/security.py was checked against viser 1.1.1: re-check its hook"
    app = make_app()
    assert security.check_viser_internals(app.server) == []
    # The hook is in place: the server refuses what viser alone would serve.
    assert _get(app, "/")[0] == 401
    with pytest.raises(Refused):
        open_raw(_ws(app).rsplit("/", 1)[0] + "/")
    # Without the hook (a plain viser server) the same request is served: the test can tell.
    plain = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        c = open_raw(f"ws://127.0.0.1:{plain.get_port()}/")
        c.close()
        assert security.check_viser_internals(plain) == []
    finally:
        plain.stop()


# -- through a TLS reverse proxy (docs/remote.md) -----------------------------------------------

_NGINX_CONF = """
daemon off;
master_process off;
worker_processes 1;
pid {d}/nginx.pid;
error_log {d}/error.log;
events {{}}
http {{
    access_log off;  # the request line holds the token
    client_body_temp_path {d}/body;
    proxy_temp_path {d}/proxy;
    fastcgi_temp_path {d}/fastcgi;
    uwsgi_temp_path {d}/uwsgi;
    scgi_temp_path {d}/scgi;
    map $http_upgrade $connection_upgrade {{
        default upgrade;
        ''      close;
    }}
    server {{
        listen 127.0.0.1:{port} ssl;
        ssl_certificate {d}/cert.pem;
        ssl_certificate_key {d}/key.pem;
        location / {{
            proxy_pass http://127.0.0.1:{upstream};
            proxy_http_version 1.1;
            proxy_set_header Upgrade $http_upgrade;
            proxy_set_header Connection $connection_upgrade;
            proxy_set_header Host $http_host;
            proxy_read_timeout 1h;
        }}
    }}
}}
"""


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.browser
@pytest.mark.skipif(shutil.which("nginx") is None and not Path("/usr/sbin/nginx").exists()
                    or shutil.which("openssl") is None, reason="needs Debian's nginx-light and openssl")
def test_the_operator_link_works_through_a_tls_proxy_and_nothing_else_does(make_app, browser, tmp_path: Path) -> None:
    import ssl

    app = make_app()
    d = tmp_path / "nginx"
    d.mkdir()
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj", "/CN=localhost",
                    "-keyout", str(d / "key.pem"), "-out", str(d / "cert.pem")], check=True, capture_output=True)
    port = _free_port()
    (d / "nginx.conf").write_text(_NGINX_CONF.format(d=d, port=port, upstream=app.port))
    nginx = shutil.which("nginx") or "/usr/sbin/nginx"
    proxy = subprocess.Popen([nginx, "-c", str(d / "nginx.conf"), "-p", str(d)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        def up() -> bool:
            try:
                http.client.HTTPSConnection("localhost", port, timeout=2,
                                            context=ssl._create_unverified_context()).connect()
                return True
            except OSError:
                return proxy.poll() is not None
        wait_until(up, timeout=20)
        assert proxy.poll() is None, proxy.stderr.read() if proxy.stderr else ""
        public = f"https://localhost:{port}"
        ctx = browser.new_context(ignore_https_errors=True, viewport={"width": 640, "height": 480})
        try:
            page = ctx.new_page()
            page.goto(public + "/")  # the bare address through the proxy: no scene
            assert "needs the link with its token" in page.inner_text("body")
            page.goto(public + app.tokens.path("operator"))
            page.wait_for_function("() => document.body && !document.body.innerText.includes('Connecting...')"
                                   " && document.body.innerText.includes('You are the operator')", timeout=60_000)
            assert app.operator_id is not None
        finally:
            ctx.close()
        # Through the proxy too: the upgrade is refused without the token, and from a foreign origin.
        tls = ssl._create_unverified_context()
        from websockets.sync.client import connect

        for path, origin in (("/", public), (app.tokens.path("operator"), "https://evil.example")):
            with pytest.raises(Exception) as info:
                connect(f"wss://localhost:{port}{path}", ssl=tls, origin=origin,  # type: ignore[arg-type]
                        subprotocols=[f"viser-v{security.viser.__version__}"], open_timeout=10).close()
            assert "403" in str(info.value)
        assert app.guard.refused("token") >= 1 and app.guard.refused("Origin") >= 1
    finally:
        proxy.send_signal(signal.SIGQUIT)
        try:
            proxy.wait(10)
        except subprocess.TimeoutExpired:
            proxy.kill()
