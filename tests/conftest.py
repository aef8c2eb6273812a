"""Real-browser fixtures: Debian's chromium driven by playwright, a teleop app on a free port.

One chromium process serves the whole test run (launching it is the slow
part); every test gets fresh browser contexts, each with its own pages. The
scene is drawn without environment map and shadows, in a small viewport, so
software WebGL keeps up.
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Sequence

import numpy as np
import pytest

from web.browser import launch

__all__ = ["Viewer", "page_url", "wait_until"]

# A suite started in the background of a shell without job control (`nohup ... &`)
# inherits SIGINT ignored, and so would every command it starts: the Ctrl-C tests
# would then test nothing. Python's own handler here is reset to the default in
# each child at exec, so the children get Ctrl-C as a terminal would give it.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# The longest files first (minutes on two cores, slowest first): scripts/test hands whole files
# to its workers in collection order, so a long file collected last would run alone at the end.
LONGEST_FIRST = ("test_sweep.py", "test_web.py", "test_teach_in_browser.py", "test_session.py",
                 "test_security.py", "test_cli_run.py", "test_replay.py", "test_hostile_files.py",
                 "test_bench.py", "test_figure4.py", "test_ship.py")


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list) -> None:
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: a file's own order kept


VIEWPORT = {"width": 640, "height": 480}
READY_TIMEOUT_MS = 30_000


def wait_until(predicate: Callable[[], Any], timeout: float = 10.0, interval: float = 0.02) -> Any:
    """Poll ``predicate`` until it returns something truthy; fail the test after ``timeout`` [s]."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"condition not met within {timeout} s: {predicate}")
        time.sleep(interval)


def project(camera: Any, points: np.ndarray) -> np.ndarray:
    """World points to pixel coordinates of the client's canvas (OpenCV camera convention).

    Args:
        camera: A viser ``CameraHandle`` (``wxyz`` camera-to-world, ``position``,
            vertical ``fov`` [rad], ``image_width``/``image_height`` [px]).
        points: World points, shape ``(n, 3)`` or ``(3,)`` [m].

    Returns:
        Pixel coordinates, shape ``(n, 2)`` or ``(2,)`` [px] from the canvas' top left.
    """
    import viser.transforms as vtf

    p = np.atleast_2d(np.asarray(points, dtype=float))
    rot = vtf.SO3(np.asarray(camera.wxyz)).as_matrix()
    pc = (p - np.asarray(camera.position)) @ rot  # = R^T (p - c), row-wise
    w, h = float(camera.image_width), float(camera.image_height)
    f = (h / 2.0) / np.tan(float(camera.fov) / 2.0)
    uv = np.stack([w / 2 + f * pc[:, 0] / pc[:, 2], h / 2 + f * pc[:, 1] / pc[:, 2]], axis=1)
    return uv[0] if np.ndim(points) == 1 else uv


@dataclass
class Viewer:
    """One browser page connected to the app, with its server-side client handle."""

    page: Any
    client: Any
    server: Any

    @property
    def client_id(self) -> int:
        return int(self.client.client_id)

    def canvas_origin(self) -> tuple[float, float]:
        """Top-left of the largest canvas on the page [px] (a 0x0 canvas may come first)."""
        boxes = self.page.evaluate(
            "() => [...document.querySelectorAll('canvas')].map(c => {"
            "const r = c.getBoundingClientRect(); return [r.x, r.y, r.width, r.height]; })"
        )
        x, y, _, _ = max(boxes, key=lambda b: b[2] * b[3])
        return float(x), float(y)

    def to_page(self, world: np.ndarray) -> np.ndarray:
        """World points [m] to page pixels, shape ``(n, 2)`` or ``(2,)``."""
        ox, oy = self.canvas_origin()
        return project(self.client.camera, world) + np.array([ox, oy])

    def node_names(self) -> list[str]:
        """Scene nodes the page holds (``window.__viserMutable.nodeRefFromName``; a removed node's entry is null)."""
        return self.page.evaluate(
            "() => Object.entries(window.__viserMutable.nodeRefFromName || {}).filter(([k, v]) => v).map(([k]) => k)"
        )

    def drag_start(self, grab: np.ndarray) -> None:
        """Press the mouse at world point ``grab`` [m]."""
        u, v = self.to_page(grab)
        self.page.mouse.move(u, v)
        self.page.mouse.down()

    def drag_path(self, world_points: Sequence[np.ndarray], pause: float = 0.03) -> None:
        """Move the pressed mouse through world points [m], pausing ``pause`` [s] at each."""
        for q in world_points:
            u, v = self.to_page(np.asarray(q))
            self.page.mouse.move(u, v)
            time.sleep(pause)

    def drag_end(self) -> None:
        self.page.mouse.up()

    def focus_scene(self) -> None:
        """Keyboard focus on the page, not in a text box (where hotkeys are off)."""
        x, y = self.canvas_origin()
        self.page.mouse.click(x + 5, y + 5, button="right")

    def send(self, message: dict[str, Any]) -> None:
        """Send a raw viser message from the page (what a hand-crafted client could do)."""
        self.page.evaluate("(m) => window.__viserMutable.sendMessage(m)", message)


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    """One headless chromium for the whole run (fresh temporary profile)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = launch(pw)
        try:
            yield b
        finally:
            b.close()


def page_url(target: Any, role: str = "operator") -> str:
    """The link a person would open: an app's operator (or watch) link, else the server's root."""
    if role == "watch":
        return target.watch_url
    url = getattr(target, "url", None)
    if isinstance(url, str):
        return url
    return f"http://127.0.0.1:{target.get_port()}/"


@pytest.fixture
def open_viewer(browser: Any) -> Iterator[Callable[..., Viewer]]:
    """Factory: ``open_viewer(app)`` opens the app's operator link in a fresh page and waits until it is live.

    ``role="watch"`` opens the watch-only link; ``url=...`` any address (then the
    page must still connect). A plain viser server is opened at its root.
    """
    contexts: list[Any] = []

    def _open(target: Any, *, role: str = "operator", url: str | None = None,
              viewport: dict[str, int] | None = None) -> Viewer:
        server = getattr(target, "server", target)
        before = set(server.get_clients())
        ctx = browser.new_context(viewport=viewport or VIEWPORT)
        contexts.append(ctx)
        page = ctx.new_page()
        page.set_default_timeout(READY_TIMEOUT_MS)
        page.goto(url or page_url(target, role))
        page.wait_for_function(
            "() => document.body && !document.body.innerText.includes('Connecting...')"
            " && window.__viserMutable && window.__viserMutable.nodeRefFromName",
            timeout=READY_TIMEOUT_MS,
        )
        new = wait_until(lambda: set(server.get_clients()) - before, timeout=10)
        client = server.get_clients()[max(new)]
        # The camera state arrives from the page a moment after connecting.
        wait_until(lambda: client.camera.image_height > 0 and client.camera.update_timestamp > 0, timeout=10)
        return Viewer(page=page, client=client, server=server)

    yield _open
    for ctx in contexts:
        try:
            ctx.close()
        except Exception:
            pass


@pytest.fixture
def make_app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Callable[..., Any]]:
    """Factory: a started :class:`web.app.TeleopApp` on a free loopback port, fast to draw.

    Its recording and learners folders are fresh temporary ones unless
    ``record_dir``/``learner_dir`` name others; ``tokens`` sets its links' secrets.
    """
    apps: list[Any] = []

    def _make(web: dict[str, Any] | None = None, *, record_dir: Any = None, learner_dir: Any = None,
              tokens: Any = None, **session_kwargs: Any) -> Any:
        """``session_kwargs`` go to ``web.app.make_session``; trials start at once unless
        ``wait_for_start=True`` (as ``teleop serve`` has it) is given."""
        from web import app as webapp

        session_kwargs.setdefault("wait_for_start", False)
        session, mouse = webapp.make_session(**session_kwargs)
        config = webapp.WebConfig(host="127.0.0.1", port=0, env_map=False, shadows=False, nice=None, **(web or {}))
        a = webapp.TeleopApp(
            session, mouse, config,
            record_dir=record_dir if record_dir is not None else tmp_path_factory.mktemp("recordings"),
            learner_dir=learner_dir if learner_dir is not None else tmp_path_factory.mktemp("learners"),
            tokens=tokens,
        )
        apps.append(a)
        a.start()
        return a

    yield _make
    for a in apps:
        a.stop()
