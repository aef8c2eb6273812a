"""``teleop bench web``: latency and real-time behaviour of the browser app, in a real chromium.

Two measurements, both on loopback with the scene drawn without environment
map and shadows (software WebGL):

1. **Latency** (server and browser in this process, one operator page):
   *mouse -> inbox*: from ``page.mouse.move`` during a gizmo drag to the new
   target in the mouse inbox (``MouseSupervisor.set_target``), and on to the
   end of the first control step that used it; *step -> scene*: from the end
   of a control step to the animation frame in which the page's scene graph
   first holds that step's state (an invisible probe node travels in the same
   atomic message batch as the arm's pose). The page clock is aligned to ours
   by a round trip.
2. **Real time with four browsers** (the server in a child process, so its CPU
   time is its own): a baseline with no browser, then one operator dragging in
   circles and three watchers for 60 s; overruns per control period and the
   server's CPU share of one core for both phases. The printed ratio is the
   mean control-step time with browsers over the one without.
"""

from __future__ import annotations

import importlib
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from web.browser import launch

__all__ = ["LatencyResult", "LoadResult", "bench_web", "measure_latency", "measure_load"]

_READY_JS = (
    "() => document.body && !document.body.innerText.includes('Connecting...')"
    " && window.__viserMutable && window.__viserMutable.nodeRefFromName"
)


@dataclass(frozen=True)
class LatencyResult:
    """Latencies [s], each an array of samples."""

    mouse_to_inbox: np.ndarray
    """Mouse move in the page -> target in the mouse inbox."""
    mouse_to_step: np.ndarray
    """Mouse move in the page -> end of the first control step that saw the target."""
    step_to_scene: np.ndarray
    """End of a control step -> first animation frame whose scene graph holds it."""
    message_to_inbox: np.ndarray
    """A gizmo message sent by page script -> target in the inbox (no pointer, no
    gizmo: the websocket and server part of mouse -> inbox)."""


@dataclass(frozen=True)
class LoadResult:
    """Server-side numbers of one phase of the real-time measurement."""

    seconds: float
    """Wall time of the phase [s]."""
    steps: int
    """Control steps in the phase."""
    overruns: int
    """Control steps that missed their deadline in the phase."""
    cpu: float
    """Server process CPU time / wall time (1.0 = one core busy)."""
    mean_step_time: float
    """Mean time inside one control step over the phase [s]."""


def _pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if len(x) else float("nan")


def _factory(spec: str) -> Callable[..., Any]:
    mod, _, fn = spec.partition(":")
    return getattr(importlib.import_module(mod), fn)




def _open(browser: Any, port: int, viewport: tuple[int, int] = (640, 480)) -> Any:
    ctx = browser.new_context(viewport={"width": viewport[0], "height": viewport[1]})
    page = ctx.new_page()
    page.goto(f"http://127.0.0.1:{port}/")
    page.wait_for_function(_READY_JS, timeout=60_000)
    return page


def _project(camera: Any, p: np.ndarray) -> np.ndarray:
    import viser.transforms as vtf

    rot = vtf.SO3(np.asarray(camera.wxyz)).as_matrix()
    pc = rot.T @ (np.asarray(p, dtype=float) - np.asarray(camera.position))
    h, w = float(camera.image_height), float(camera.image_width)
    f = (h / 2) / math.tan(float(camera.fov) / 2)
    return np.array([w / 2 + f * pc[0] / pc[2], h / 2 + f * pc[1] / pc[2]])


def _canvas_origin(page: Any) -> np.ndarray:
    boxes = page.evaluate(
        "() => [...document.querySelectorAll('canvas')].map(c => {"
        "const r = c.getBoundingClientRect(); return [r.x, r.y, r.width, r.height]; })"
    )
    x, y, _, _ = max(boxes, key=lambda b: b[2] * b[3])
    return np.array([x, y], dtype=float)


def _wait(pred: Callable[[], Any], timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            raise RuntimeError(f"bench web: timed out waiting for {what}")
        time.sleep(0.005)


def _grab_and_client(app: Any, page_client: Any) -> tuple[np.ndarray, Any]:
    panel = app._panels[page_client.client_id]
    pos = np.asarray(panel.gizmo.position, dtype=float)
    return pos + app.config.gizmo_scale * (1.7 / 7.0) * np.array([1.0, 0.0, 1.0]), page_client


def measure_latency(
    n_moves: int = 120, *, factory: str = "web.app:make_session", step_seconds: float = 12.0
) -> LatencyResult:
    """Latency samples from a real chromium against an in-process app (see the module doc).

    Args:
        n_moves: Mouse moves to time (>= 100 for the report).
        factory: ``module:function`` returning ``(session, mouse)``.
        step_seconds: How long to watch control steps arrive in the page [s].
    """
    from playwright.sync_api import sync_playwright

    from web.app import TeleopApp, WebConfig

    session, mouse = _factory(factory)()
    app = TeleopApp(session, mouse, WebConfig(port=0, env_map=False, shadows=False, nice=None))
    inbox: list[tuple[float, float, float]] = []
    original = mouse.set_target

    def spy(xz: Any, *, client_id: int | None = None) -> None:
        original(xz, client_id=client_id)
        p = np.asarray(xz, dtype=float).reshape(-1)
        inbox.append((time.time(), float(p[0]), float(p[1])))

    mouse.set_target = spy  # type: ignore[method-assign]
    app.start()
    try:
        with sync_playwright() as pw:
            browser = launch(pw)
            before = set(app.server.get_clients())
            page = _open(browser, app.port)
            cid = _wait(lambda: set(app.server.get_clients()) - before, 10, "the page's client")
            client = app.server.get_clients()[max(cid)]
            _wait(lambda: app.operator_id == client.client_id, 10, "operator role")
            _wait(lambda: client.camera.update_timestamp > 0, 10, "the page's camera")
            _wait(lambda: page.evaluate("() => !!window.__viserMutable.nodeRefFromName['/teleop/gizmo']"), 15, "gizmo")
            app.on_when_released(client.client_id, "hold still")
            app.on_k_mode(client.client_id, "slider")
            app.on_k(client.client_id, 0.0)
            time.sleep(0.5)
            offset = _clock_offset(page)

            # -- step -> scene: watch the probe in the page while the arm is held.
            page.evaluate(
                """() => { window.__probeLog = []; let last = -1;
                   const tick = () => { const r = window.__viserMutable.nodeRefFromName['/teleop/probe'];
                     const o = r && (r.current || r);
                     if (o) { const x = o.position.x; if (x !== last) { last = x;
                       window.__probeLog.push([x, performance.timeOrigin + performance.now()]); } }
                     if (window.__probeLog.length < 100000) requestAnimationFrame(tick); };
                   requestAnimationFrame(tick); }"""
            )
            time.sleep(step_seconds)
            probe_log = page.evaluate("() => window.__probeLog")
            step_times = dict(app.loop.step_times)
            step_lat = []
            for x, t_ms in probe_log[1:]:
                n = int(round(x))
                if n in step_times:
                    step_lat.append(t_ms / 1000.0 - offset - step_times[n])

            # -- mouse -> inbox -> step: a held drag, one small move every 120 ms.
            grab, _ = _grab_and_client(app, client)
            origin = _canvas_origin(page)
            u, v = _project(client.camera, grab) + origin
            page.mouse.move(u, v)
            page.mouse.down()
            _wait(lambda: app._panels[client.client_id].dragging, 5, "drag start")
            mouse_lat, mouse_step = [], []
            for i in range(n_moves):
                angle = 2 * math.pi * i / 24
                q = grab + 0.04 * np.array([math.cos(angle) - 1, 0.0, math.sin(angle)])
                uu, vv = _project(client.camera, q) + origin
                n0 = len(inbox)
                t0 = time.time()
                page.mouse.move(uu, vv)
                got = _wait(lambda: len(inbox) > n0 and inbox[n0:], 2.0, "the new target in the inbox")
                t_in = got[0][0]
                mouse_lat.append(t_in - t0)
                _wait(lambda: app.loop.step_times[-1][1] > t_in, 2.0, "the next control step")
                t_step = next(t for _, t in app.loop.step_times if t > t_in)
                mouse_step.append(t_step - t0)
                time.sleep(0.12 - (time.time() - t0) % 0.12)
            page.mouse.up()
            _wait(lambda: not app._panels[client.client_id].dragging, 5, "drag end")

            # -- page message -> inbox: the same path without pointer and gizmo.
            x0, _, z0 = (float(v) for v in np.asarray(app._panels[client.client_id].gizmo.position))
            x0 = min(max(x0, app.workspace[0]), app.workspace[1] - 0.02)
            n_in = len(inbox)
            sent = page.evaluate(
                """async ([name, owner, x0, z0, n]) => { const m = window.__viserMutable; const out = [];
                   m.sendMessage({type: 'TransformControlsDragStartMessage', name, owner});
                   for (let i = 0; i < n; i++) { await new Promise(r => setTimeout(r, 100));
                     out.push(performance.timeOrigin + performance.now());
                     m.sendMessage({type: 'TransformControlsUpdateMessage', name, owner,
                                    wxyz: [1, 0, 0, 0], position: [x0 + i * 1e-4, 0, z0]}); }
                   m.sendMessage({type: 'TransformControlsDragEndMessage', name, owner});
                   return out; }""",
                ["/teleop/gizmo", str(client.client_id), x0, z0, n_moves],
            )
            time.sleep(0.5)
            msg_lat = []
            got_in = inbox[n_in:]
            for i, t_ms in enumerate(sent):
                x = x0 + i * 1e-4
                hits = [t for t, xi, _ in got_in if abs(xi - x) < 3e-5]
                if hits:
                    msg_lat.append(min(hits) - (t_ms / 1000.0 - offset))
            browser.close()
    finally:
        app.stop()
    return LatencyResult(np.array(mouse_lat), np.array(mouse_step), np.array(step_lat), np.array(msg_lat))


def _clock_offset(page: Any) -> float:
    """Page clock minus ours [s], from the tightest of 20 round trips."""
    best = (float("inf"), 0.0)
    for _ in range(20):
        t0 = time.time()
        tj = page.evaluate("() => performance.timeOrigin + performance.now()") / 1000.0
        t1 = time.time()
        if t1 - t0 < best[0]:
            best = (t1 - t0, tj - (t0 + t1) / 2)
    return best[1]


def _child(factory: str, nice: int | None = -10) -> None:
    """Server side of :func:`measure_load`: prints the port, then one JSON line per ``mark``."""
    from web.app import TeleopApp, WebConfig

    session, mouse = _factory(factory)()
    app = TeleopApp(session, mouse, WebConfig(port=0, env_map=False, shadows=False, nice=nice))
    app.start()
    print(json.dumps({"port": app.port}), flush=True)
    for line in sys.stdin:
        if line.strip() == "mark":
            st = app.stats()
            t = os.times()
            print(
                json.dumps(
                    {
                        "wall": time.monotonic(),
                        "cpu": t.user + t.system,
                        "steps": st.steps,
                        "overruns": st.overruns,
                        "busy": st.mean_step_time * st.steps,
                        "error": st.error,
                        "max_lateness": st.max_lateness,
                    }
                ),
                flush=True,
            )
        elif line.strip() == "stop":
            break
    app.stop()


def measure_load(
    seconds: float = 60.0,
    *,
    watchers: int = 3,
    baseline_seconds: float = 10.0,
    factory: str = "web.app:make_session",
    server_nice: int | None = -10,
) -> tuple[LoadResult, LoadResult, float]:
    """Real-time behaviour with no browser, then one dragging operator plus ``watchers``.

    Args:
        seconds: Length of the loaded phase [s].
        watchers: Browsers that watch besides the operator.
        baseline_seconds: Length of the phase without browsers [s].
        factory: ``module:function`` returning ``(session, mouse)``.
        server_nice: The server's ``WebConfig.nice`` (None: leave the priority alone).

    Returns:
        ``(baseline, loaded, max_lateness)``: the two phases and the worst
        lateness of a control step seen over the whole run [s].
    """
    from playwright.sync_api import sync_playwright

    proc = subprocess.Popen(
        [sys.executable, "-c", f"from web.bench_web import _child; _child({factory!r}, {server_nice!r})"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        bufsize=1,
    )
    assert proc.stdin is not None and proc.stdout is not None

    def read_json() -> dict[str, Any]:
        while True:
            line = proc.stdout.readline()  # type: ignore[union-attr]
            if not line:
                raise RuntimeError("bench web: the server process ended early")
            line = line.strip()
            if line.startswith("{"):
                return json.loads(line)

    def mark() -> dict[str, Any]:
        proc.stdin.write("mark\n")  # type: ignore[union-attr]
        proc.stdin.flush()  # type: ignore[union-attr]
        return read_json()

    try:
        port = int(read_json()["port"])
        a = mark()
        time.sleep(baseline_seconds)
        b = mark()
        with sync_playwright() as pw:
            browser = launch(pw)
            op = _open(browser, port)
            time.sleep(1.0)
            others = [_open(browser, port) for _ in range(watchers)]
            time.sleep(1.0)
            uv = _press_gizmo(op)
            c0 = mark()
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:  # the operator keeps dragging the whole phase
                _circle_step(op, uv)
            c = mark()
            op.mouse.up()
            for p in [op, *others]:
                p.context.close()
            browser.close()
    finally:
        try:
            proc.stdin.write("stop\n")
            proc.stdin.flush()
            proc.wait(10)
        except Exception:
            proc.kill()

    def phase(x: dict[str, Any], y: dict[str, Any]) -> LoadResult:
        steps = y["steps"] - x["steps"]
        return LoadResult(
            seconds=y["wall"] - x["wall"],
            steps=steps,
            overruns=y["overruns"] - x["overruns"],
            cpu=(y["cpu"] - x["cpu"]) / (y["wall"] - x["wall"]),
            mean_step_time=(y["busy"] - x["busy"]) / steps if steps else float("nan"),
        )

    return phase(a, b), phase(c0, c), float(c["max_lateness"])


def _press_gizmo(page: Any, gizmo_scale: float = 0.12) -> list[float]:
    """Press the mouse on the operator page's gizmo plane handle; returns its page pixel.

    The gizmo is found in the page's own scene graph and projected with the
    page's three.js camera, so no server state from the child process is needed.
    """
    uv = page.evaluate(
        """(s) => { const m = window.__viserMutable; const r = m.nodeRefFromName['/teleop/gizmo'];
             const o = r && (r.current || r); if (!o) return null;
             // Offset in viser's (z-up) frame, then to three.js world coordinates.
             const p = o.position.clone(); p.x += s; p.z += s;
             o.parent.updateMatrixWorld(); o.parent.localToWorld(p); p.project(m.camera);
             const c = m.canvas.getBoundingClientRect();
             return [c.x + (p.x + 1) / 2 * c.width, c.y + (1 - p.y) / 2 * c.height]; }""",
        gizmo_scale * 1.7 / 7,
    )
    if uv is None:
        raise RuntimeError("bench web: the operator page has no gizmo")
    page.mouse.move(uv[0], uv[1])
    page.mouse.down()
    return uv


def _circle_step(page: Any, uv: list[float]) -> None:
    """One move of a slow 30 px circle that starts at ``uv``, then 50 ms of page time."""
    t = time.monotonic()
    r = 30.0  # [px]
    page.mouse.move(uv[0] + r * (math.cos(t) - 1), uv[1] + r * math.sin(t))
    page.wait_for_timeout(50)


def bench_web(n_moves: int = 120, seconds: float = 60.0, factory: str = "web.app:make_session") -> int:
    """Run both measurements and print them; returns the exit status (0)."""
    print("teleop bench web: latency (real chromium, loopback, one operator) ...", flush=True)
    lat = measure_latency(n_moves, factory=factory)
    ms = lambda x, q: 1000 * _pct(x, q)  # noqa: E731
    print(f"  mouse move -> inbox target     n={len(lat.mouse_to_inbox):4d}  p50 {ms(lat.mouse_to_inbox, 50):6.1f} ms  p95 {ms(lat.mouse_to_inbox, 95):6.1f} ms")
    print(f"  mouse move -> control step     n={len(lat.mouse_to_step):4d}  p50 {ms(lat.mouse_to_step, 50):6.1f} ms  p95 {ms(lat.mouse_to_step, 95):6.1f} ms")
    print(f"  page message -> inbox target   n={len(lat.message_to_inbox):4d}  p50 {ms(lat.message_to_inbox, 50):6.1f} ms  p95 {ms(lat.message_to_inbox, 95):6.1f} ms")
    print(f"  control step -> page scene     n={len(lat.step_to_scene):4d}  p50 {ms(lat.step_to_scene, 50):6.1f} ms  p95 {ms(lat.step_to_scene, 95):6.1f} ms")
    e2e = _pct(lat.mouse_to_step, 95) + _pct(lat.step_to_scene, 95)
    print(f"  end to end (p95 + p95, move -> step -> pose on the page): {1000 * e2e:.1f} ms")
    print("teleop bench web: the machine's floor: an empty step in the same real-time loop, 10 s ...", flush=True)
    empty = _empty_loop(10.0)
    print(f"teleop bench web: real time, {seconds:.0f} s with one dragging operator and 3 watchers ...", flush=True)
    base, load, worst = measure_load(seconds, factory=factory)
    for name, r in (("empty step ", empty), ("no browser ", base), ("4 browsers ", load)):
        print(
            f"  {name} {r.steps:5d} steps in {r.seconds:5.1f} s, overruns {r.overruns} "
            f"({100 * r.overruns / max(r.steps, 1):.2f} %), server CPU {100 * r.cpu:5.1f} % of a core, "
            f"mean step {1000 * r.mean_step_time:.2f} ms"
        )
    print(f"  worst lateness of a control step: {1000 * worst:.1f} ms")
    ratio = load.mean_step_time / base.mean_step_time if base.mean_step_time > 0 else float("nan")
    print(f"  ratio: mean control-step time with 4 browsers / without = {ratio:.2f}")
    f_load = load.overruns / max(load.steps, 1)
    f_empty = empty.overruns / max(empty.steps, 1)
    print(f"  ratio: overrun fraction with 4 browsers / empty-step floor = "
          f"{f_load / f_empty if f_empty > 0 else float('inf'):.2f} ({100 * f_load:.2f} % vs {100 * f_empty:.2f} %)")
    return 0


def _empty_loop(seconds: float) -> LoadResult:
    """The same real-time loop stepping nothing: what the machine alone costs in overruns."""
    from web.runner import RealTimeLoop

    loop = RealTimeLoop(lambda: None, 0.05)
    loop.realtime_priority = 10  # as the app's control thread (WebConfig.realtime_priority)
    t0, c0 = time.monotonic(), sum(os.times()[:2])
    loop.start()
    time.sleep(seconds)
    loop.stop()
    st = loop.stats()
    wall = time.monotonic() - t0
    return LoadResult(wall, st.steps, st.overruns, (sum(os.times()[:2]) - c0) / wall, st.mean_step_time)
