"""``teleop bench web``: latency and real-time behaviour of the browser app, in a real chromium.

What it measures, and with what: Debian's chromium, headless, WebGL and
compositing in software in the GPU process, by Mesa's llvmpipe where Mesa is
installed (``web.browser.LLVMPIPE_ARGS``, the faster of the two), else by
SwiftShader (``web.browser.CHROMIUM_ARGS``); a 640x480 viewport, the scene
without environment map and shadows, everything on loopback. The output says
which. The flags chosen, and those tried and left out, are in docs/benchmarks.md.

1. **Latency** (server and browser in this process, one operator page):
   *mouse -> inbox*: from ``page.mouse.move`` during a drag of the handle to the new
   target in the mouse inbox (``MouseSupervisor.set_target``; the app's
   re-sends of a held target do not count), and on to the end of the first
   control step that started after it; *step -> scene*: from the end of a
   control step to the animation frame in which the page's scene graph first
   holds that step's state (an invisible probe node travels in the same atomic
   message batch as the arm's pose); *end to end*, per move: from the mouse
   move to the first frame that holds the step which read the new target. The
   page clock is aligned to ours by a round trip. Once Chromium runs, the thread
   driving it takes the real-time class of the server's threads: it shares their
   GIL, and a person's browser would not.
2. **Real time with four browsers** (the server in a child process, so its CPU
   time is its own): a baseline with no browser, then one operator dragging in
   circles and three watchers for 60 s. Counted per control period: a period
   is *late or missed* when no step finished by its deadline (``web.runner``).
   The browsers run at nice +10 and may not raise it (in real use they run on
   other machines; here they share two cores with the server). During the same
   seconds an empty step in the same kind of real-time loop runs in a process of
   its own: what the machine alone costs (late timers, other programs), the
   floor the printed ratio compares against. The server's control thread
   records where each late step lost its time (waiting for a CPU, blocked on
   the GIL or a late timer, or in the step itself).
"""

from __future__ import annotations

import importlib
import json
import math
import os
import subprocess
import sys
import time
from contextlib import ExitStack, nullcontext
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from web.browser import OFFLINE_ARGS, launch
from web.runner import realtime_threads

__all__ = ["BROWSER_NICE", "LATENCY_VIEWPORT", "LOAD_VIEWPORT", "LatencyResult", "LoadResult", "LoadRun",
           "bench_web", "measure_latency", "measure_load"]

BROWSER_NICE = 10
"""Nice value of the browsers in the real-time measurement: in real use they run on
other machines, here they share the server's two cores."""
LATENCY_VIEWPORT = (640, 480)
"""Browser viewport of the latency measurement [px]."""
LOAD_VIEWPORT = (640, 480)
"""Browser viewport of the real-time measurement [px]."""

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
    """A drag message sent by page script -> target in the inbox (no pointer, no
    raycast: the websocket and server part of mouse -> inbox)."""
    end_to_end: np.ndarray
    """Mouse move in the page -> first animation frame whose scene holds the first
    control step that read the new target (per move, not a sum of percentiles)."""


def _pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if len(x) else float("nan")


def _factory(spec: str) -> Callable[..., Any]:
    mod, _, fn = spec.partition(":")
    return getattr(importlib.import_module(mod), fn)




def _open(browser: Any, url: str, viewport: tuple[int, int] = (640, 480)) -> Any:
    """A fresh page on ``url`` (an app's operator or watch link), once viser's client is up."""
    ctx = browser.new_context(viewport={"width": viewport[0], "height": viewport[1]})
    page = ctx.new_page()
    page.goto(url)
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
    return np.asarray(panel.grip_handle.position, dtype=float), page_client


def measure_latency(
    n_moves: int = 120,
    *,
    factory: str = "web.app:make_session",
    step_seconds: float = 12.0,
    viewport: tuple[int, int] = LATENCY_VIEWPORT,
    browser_args: tuple[str, ...] | None = None,
) -> LatencyResult:
    """Latency samples from a real chromium against an in-process app (see the module doc).

    Args:
        n_moves: Mouse moves to time (>= 100 for the report).
        factory: ``module:function`` returning ``(session, mouse)``.
        step_seconds: How long to watch control steps arrive in the page [s].
        viewport: Browser viewport (width, height) [px].
        browser_args: Chromium flags (``web.browser.CHROMIUM_ARGS`` when None).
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
    server_priority = app.config.server_priority if app.server_realtime else 0
    try:
        with sync_playwright() as pw, ExitStack() as stack:
            browser = launch(pw, browser_args)
            # This thread drives playwright and shares the GIL with the server: run it
            # like the server's own threads, or it stalls them whenever the OS preempts
            # it holding the GIL. Chromium is already started, so it does not inherit.
            stack.enter_context(realtime_threads(server_priority) if server_priority else nullcontext())
            before = set(app.server.get_clients())
            page = _open(browser, app.url, viewport)
            cid = _wait(lambda: set(app.server.get_clients()) - before, 10, "the page's client")
            client = app.server.get_clients()[max(cid)]
            _wait(lambda: app.operator_id == client.client_id, 10, "operator role")
            _wait(lambda: client.camera.update_timestamp > 0, 10, "the page's camera")
            _wait(lambda: page.evaluate("() => !!window.__viserMutable.nodeRefFromName['/teleop/handle']"), 15,
                  "drag handle")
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
            step_end = {n: t1 for n, _, t1 in app.loop.step_times}
            step_lat = []
            for x, t_ms in probe_log[1:]:
                n = int(round(x))
                if n in step_end:
                    step_lat.append(t_ms / 1000.0 - offset - step_end[n])

            # -- mouse -> inbox -> step -> page: a held drag, one small move every 120 ms.
            grab, _ = _grab_and_client(app, client)
            origin = _canvas_origin(page)
            u, v = _project(client.camera, grab) + origin
            page.mouse.move(u, v)
            page.mouse.down()
            _wait(lambda: app._panels[client.client_id].dragging, 5, "drag start")
            time.sleep(0.3)
            mouse_lat, mouse_step, moves = [], [], []
            for i in range(1, n_moves + 1):
                angle = 2 * math.pi * i / 24
                q = grab + 0.04 * np.array([math.cos(angle) - 1, 0.0, math.sin(angle)])
                uu, vv = _project(client.camera, q) + origin
                held = inbox[-1][1:] if inbox else None
                n0 = len(inbox)
                t0 = time.time()
                page.mouse.move(uu, vv)

                def arrived() -> Any:
                    # The first new target: the app re-sends a held target to keep the
                    # drag alive, and those repeats must not count as this move's arrival.
                    for t, x, z in inbox[n0:]:
                        if held is None or abs(x - held[0]) + abs(z - held[1]) > 1e-9:
                            return t
                    return None

                t_in = _wait(arrived, 2.0, "the new target in the inbox")
                mouse_lat.append(t_in - t0)
                # The first step that read the inbox after the target arrived.
                _wait(lambda: any(t_s > t_in for _, t_s, _ in list(app.loop.step_times)[-5:]), 2.0, "the next control step")
                n, t_step = next((n, t1) for n, t_s, t1 in list(app.loop.step_times)[-10:] if t_s > t_in)
                mouse_step.append(t_step - t0)
                moves.append((t0, n))
                time.sleep(0.12 - (time.time() - t0) % 0.12)
            page.mouse.up()
            _wait(lambda: not app._panels[client.client_id].dragging, 5, "drag end")
            time.sleep(0.5)
            # End to end, per move: the first animation frame that holds that step (or a later one).
            probe = np.array(page.evaluate("() => window.__probeLog"), dtype=float).reshape(-1, 2)
            e2e = []
            for t0, n in moves:
                seen = probe[probe[:, 0] >= n - 0.5]
                if len(seen):
                    e2e.append(seen[0, 1] / 1000.0 - offset - t0)

            # -- page message -> inbox: the same path without pointer and raycast; each
            # message moves the pointer a little, so each gives a new target.
            n_in = len(inbox)
            sent = page.evaluate(
                """async ([name, owner, n]) => { const m = window.__viserMutable; const out = [];
                   const msg = (phase, u) => ({type: 'SceneNodeDragMessage', phase, name, instance_index: null,
                     start_position: [0, 0, 0], start_screen_pos: [0.4, 0.5], end_position: [0, 0, 0],
                     end_screen_pos: [u, 0.5], button: 'left', modifier: null, owner});
                   m.sendMessage(msg('start', 0.4));
                   for (let i = 0; i < n; i++) { await new Promise(r => setTimeout(r, 100));
                     out.push(performance.timeOrigin + performance.now());
                     m.sendMessage(msg('update', 0.4 + (i + 1) * 1e-3)); }
                   m.sendMessage(msg('end', 0.4));
                   return out; }""",
                ["/teleop/handle", str(client.client_id), n_moves],
            )
            time.sleep(0.5)
            arrivals: list[float] = []  # the first arrival of each new target, in order
            last: tuple[float, float] | None = None
            for t, x, z in inbox[n_in:]:
                if last is None or abs(x - last[0]) + abs(z - last[1]) > 1e-9:
                    arrivals.append(t)
                last = (x, z)
            msg_lat = [t_in - (t_ms / 1000.0 - offset) for t_in, t_ms in zip(arrivals[1:], sent)]
            browser.close()
    finally:
        app.stop()
    return LatencyResult(np.array(mouse_lat), np.array(mouse_step), np.array(step_lat), np.array(msg_lat),
                         np.array(e2e))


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


def _child(spec: str) -> None:
    """Server side of :func:`measure_load`: prints the port, then one JSON line per ``mark``.

    ``spec`` is JSON: ``factory`` (``module:function``), ``config`` (``WebConfig``
    fields) and ``empty``: true runs only
    an empty step in the same kind of real-time loop, no app (the machine's floor).
    """
    from collections import deque

    from web.app import TeleopApp, WebConfig
    from web.runner import RealTimeLoop

    opts = json.loads(spec)
    cfg = WebConfig(**{"port": 0, "env_map": False, "shadows": False, **opts.get("config", {})})
    app = None
    if opts.get("empty"):
        loop = RealTimeLoop(lambda: None, 0.05)
        loop.realtime_priority = cfg.realtime_priority
    else:
        session, mouse = _factory(opts["factory"])()
        app = TeleopApp(session, mouse, cfg)
        loop = app.loop
    loop.timings = deque(maxlen=100_000)  # set before start: the loop thread keeps them
    if app is not None:
        app.start()
        links = {"url": app.url, "watch_url": app.watch_url or app.url}
    else:
        loop.start()
        links = {"url": "", "watch_url": ""}
    print(json.dumps(links), flush=True)
    for line in sys.stdin:
        if line.strip() == "mark":
            st = loop.stats()
            t = os.times()
            timings = list(loop.timings)
            loop.timings.clear()
            print(json.dumps({"wall": time.monotonic(), "cpu": t.user + t.system, "steps": st.steps,
                              "overruns": st.overruns, "periods": st.periods,
                              "busy": st.mean_step_time * st.steps, "error": st.error,
                              "timings": _breakdown(timings, loop.period)}), flush=True)
        elif line.strip() == "stop":
            break
    if app is not None:
        app.stop()
    else:
        loop.stop()


def _breakdown(timings: list[Any], period: float) -> dict[str, float]:
    """Where lateness came from, over some :class:`web.runner.StepTiming` records [s]."""
    if not timings:
        return {}
    a = np.array([[t.due, t.start, t.end, t.cpu, t.queued, t.queued_in_step] for t in timings])
    wake = a[:, 1] - a[:, 0]
    late = a[:, 2] > a[:, 0] + period
    queued = np.nan_to_num(a[:, 4])
    out = {"wake_p50": float(np.percentile(wake, 50)), "wake_p99": float(np.percentile(wake, 99)),
           "wake_max": float(wake.max()), "late": int(late.sum())}
    if late.any():
        step = a[:, 2] - a[:, 1]
        queued_in = np.nan_to_num(a[:, 5])
        out.update(late_queued=float(queued[late].mean()), late_blocked=float((wake - queued)[late].mean()),
                   late_step=float(step[late].mean()), late_step_cpu=float(a[late, 3].mean()),
                   late_step_queued=float(queued_in[late].mean()))
    return out


@dataclass(frozen=True)
class LoadResult:
    """Server-side numbers of one phase of the real-time measurement."""

    seconds: float
    """Wall time of the phase [s]."""
    steps: int
    """Control steps in the phase."""
    overruns: int
    """Control steps that finished after their deadline in the phase."""
    periods: int
    """Control periods of wall time begun in the phase."""
    cpu: float
    """Server process CPU time / wall time (1.0 = one core busy)."""
    mean_step_time: float
    """Mean time inside one control step over the phase [s]."""
    timings: dict[str, float]
    """Lateness breakdown [s]: wake-up lateness ``wake_p50/p99/max``; over late
    steps, the mean time the OS kept the thread waiting for a CPU (``late_queued``),
    blocked before the step, on the GIL or a late timer (``late_blocked``), and
    inside the step (``late_step``)."""

    @property
    def missed(self) -> int:
        """Control periods without an on-time step (late steps and periods with none)."""
        return max(0, self.periods - (self.steps - self.overruns))

    @property
    def overrun_fraction(self) -> float:
        """Share of control periods without an on-time step."""
        return self.missed / self.periods if self.periods > 0 else 0.0


@dataclass(frozen=True)
class LoadRun:
    """The phases of one :func:`measure_load` run."""

    baseline: LoadResult
    """The app with no browser."""
    loaded: LoadResult
    """The app with a dragging operator and the watchers."""
    floor: LoadResult
    """An empty step in the same kind of real-time loop, in its own process, during the loaded phase."""


class _Child:
    """One server process of :func:`measure_load`, driven over stdin/stdout."""

    def __init__(self, spec: dict[str, Any]) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", f"from web.bench_web import _child; _child({json.dumps(spec)!r})"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
        )
        links = self._read()
        self.url, self.watch_url = str(links["url"]), str(links["watch_url"])

    def _read(self) -> dict[str, Any]:
        assert self.proc.stdout is not None
        while True:
            line = self.proc.stdout.readline()
            if not line:
                raise RuntimeError("bench web: a server process ended early")
            if line.strip().startswith("{"):
                return json.loads(line)

    def mark(self) -> dict[str, Any]:
        assert self.proc.stdin is not None
        self.proc.stdin.write("mark\n")
        self.proc.stdin.flush()
        return self._read()

    def close(self) -> None:
        try:
            assert self.proc.stdin is not None
            self.proc.stdin.write("stop\n")
            self.proc.stdin.flush()
            self.proc.wait(10)
        except Exception:
            self.proc.kill()


def _phase(x: dict[str, Any], y: dict[str, Any]) -> LoadResult:
    steps = y["steps"] - x["steps"]
    return LoadResult(
        seconds=y["wall"] - x["wall"],
        steps=steps,
        overruns=y["overruns"] - x["overruns"],
        periods=y["periods"] - x["periods"],
        cpu=(y["cpu"] - x["cpu"]) / (y["wall"] - x["wall"]),
        mean_step_time=(y["busy"] - x["busy"]) / steps if steps else float("nan"),
        timings=y["timings"],
    )


def measure_load(
    seconds: float = 60.0,
    *,
    watchers: int = 3,
    baseline_seconds: float = 10.0,
    factory: str = "web.app:make_session",
    config: dict[str, Any] | None = None,
    browser_nice: int | None = BROWSER_NICE,
    viewport: tuple[int, int] = LOAD_VIEWPORT,
    browser_args: tuple[str, ...] | None = None,
) -> LoadRun:
    """Real-time behaviour with no browser, then one dragging operator plus ``watchers``.

    The server runs in a child process (its CPU time is its own); so does an
    empty step in the same kind of real-time loop, which measures what the
    machine alone costs (late timers, other programs) during the same seconds.

    Args:
        seconds: Length of the loaded phase [s].
        watchers: Browsers that watch besides the operator.
        baseline_seconds: Length of the phase without browsers [s].
        factory: ``module:function`` returning ``(session, mouse)``.
        config: ``WebConfig`` fields for the server (port, environment map and
            shadows are set here).
        browser_nice: Nice value of every browser process, which may not raise its
            own priority (None: Chromium's choice, -8 for its browser and GPU
            processes when run as root). In real use the browsers run on other
            machines; here they share the server's CPUs.
        viewport: Browser viewport (width, height) [px].
        browser_args: Chromium flags (``web.browser.CHROMIUM_ARGS`` when None).
    """
    from playwright.sync_api import sync_playwright

    server = _Child({"factory": factory, "config": config or {}})
    floor = _Child({"empty": True, "config": config or {}})
    try:
        a = server.mark()
        time.sleep(baseline_seconds)
        b = server.mark()
        with sync_playwright() as pw:
            browser = launch(pw, browser_args, nice=browser_nice)
            op = _open(browser, server.url, viewport)
            time.sleep(1.0)
            others = [_open(browser, server.watch_url, viewport) for _ in range(watchers)]
            time.sleep(1.0)
            uv = _press_handle(op)
            c0, f0 = server.mark(), floor.mark()
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:  # the operator keeps dragging the whole phase
                _circle_step(op, uv)
            c, f = server.mark(), floor.mark()
            op.mouse.up()
            for p in [op, *others]:
                p.context.close()
            browser.close()
    finally:
        server.close()
        floor.close()
    return LoadRun(baseline=_phase(a, b), loaded=_phase(c0, c), floor=_phase(f0, f))


def _press_handle(page: Any, offset: float = 0.01) -> list[float]:
    """Press the mouse on the operator page's drag handle; returns its page pixel.

    The handle is found in the page's own scene graph and projected with the
    page's three.js camera, so no server state from the child process is needed.
    """
    uv = page.evaluate(
        """(s) => { const m = window.__viserMutable; const r = m.nodeRefFromName['/teleop/handle'];
             const o = r && (r.current || r); if (!o) return null;
             // Offset in viser's (z-up) frame, then to three.js world coordinates.
             const p = o.position.clone(); p.x += s; p.z += s;
             o.parent.updateMatrixWorld(); o.parent.localToWorld(p); p.project(m.camera);
             const c = m.canvas.getBoundingClientRect();
             return [c.x + (p.x + 1) / 2 * c.width, c.y + (1 - p.y) / 2 * c.height]; }""",
        offset,
    )
    if uv is None:
        raise RuntimeError("bench web: the operator page has no drag handle")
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
    from web.app import WebConfig

    from playwright.sync_api import sync_playwright

    from web.browser import fastest_render_args

    with sync_playwright() as pw:
        args, renderer = fastest_render_args(pw)
    print("teleop bench web: latency (real chromium, loopback, one operator) ...", flush=True)
    print(f"  configuration: {_describe_browser(LATENCY_VIEWPORT, args, renderer, nice=None)}", flush=True)
    lat = measure_latency(n_moves, factory=factory, browser_args=args)
    ms = lambda x, q: 1000 * _pct(x, q)  # noqa: E731
    for label, x in (("mouse move -> inbox target", lat.mouse_to_inbox),
                     ("mouse move -> control step", lat.mouse_to_step),
                     ("page message -> inbox target", lat.message_to_inbox),
                     ("control step -> page scene", lat.step_to_scene)):
        print(f"  {label:30s} n={len(x):4d}  p50 {ms(x, 50):6.1f} ms  p95 {ms(x, 95):6.1f} ms")
    x = lat.end_to_end
    print(f"  {'end to end, per move':30s} n={len(x):4d}  p50 {ms(x, 50):6.1f} ms  p95 {ms(x, 95):6.1f} ms"
          "  (move -> inbox -> step -> pose on the page)")
    e2e = _pct(lat.mouse_to_step, 95) + _pct(lat.step_to_scene, 95)
    print(f"  sum of the legs' p95 (move -> step, step -> page): {1000 * e2e:.1f} ms")
    cfg = WebConfig()
    print(f"teleop bench web: real time, {seconds:.0f} s with one dragging operator and 3 watchers ...", flush=True)
    print(f"  configuration: server control thread SCHED_RR {cfg.realtime_priority}, its other threads "
          f"SCHED_RR {cfg.server_priority}, nice {cfg.nice} (when privileged); "
          f"browsers: {_describe_browser(LOAD_VIEWPORT, args, renderer, nice=BROWSER_NICE)}", flush=True)
    run = measure_load(seconds, factory=factory, browser_args=args)
    for name, r in (("no browser ", run.baseline), ("4 browsers ", run.loaded), ("empty step ", run.floor)):
        print(
            f"  {name} {r.steps:5d} steps in {r.seconds:5.1f} s: {r.overruns} late, "
            f"{r.missed:.0f} of {r.periods:.0f} periods late or missed ({100 * r.overrun_fraction:.2f} %), "
            f"CPU {100 * r.cpu:5.1f} % of a core, mean step {1000 * r.mean_step_time:.2f} ms"
        )
    t = run.loaded.timings
    if t:
        print(f"  control thread's wake-up after the due time (4 browsers): p50 {1000 * t['wake_p50']:.2f} ms, "
              f"p99 {1000 * t['wake_p99']:.1f} ms, max {1000 * t['wake_max']:.1f} ms")
    if t.get("late"):
        print(f"  the {t['late']} late steps, mean: before the step {1000 * t['late_queued']:.1f} ms ready but "
              f"waiting for a CPU and {1000 * t['late_blocked']:.1f} ms blocked (GIL, or the OS timer fired late); "
              f"in the step {1000 * t['late_step']:.1f} ms, of it {1000 * t['late_step_cpu']:.1f} ms on a CPU "
              f"and {1000 * t['late_step_queued']:.1f} ms waiting for one")
    ratio = run.loaded.mean_step_time / run.baseline.mean_step_time if run.baseline.mean_step_time > 0 else float("nan")
    print(f"  ratio: mean control-step time with 4 browsers / without = {ratio:.2f}")
    f_load, f_floor = run.loaded.overrun_fraction, run.floor.overrun_fraction
    if f_floor > 0:
        vs = f"{f_load / f_floor:.2f}"
    else:  # no floor to divide by: say what there is
        vs = "none late at the floor" if f_load == 0 else "the floor had none late"
    print(f"  ratio: periods late or missed with 4 browsers / empty-step floor at the same time = "
          f"{vs} ({100 * f_load:.2f} % vs {100 * f_floor:.2f} %)   aim: < 1 % with 4 browsers")
    return 0


def _describe_browser(viewport: tuple[int, int], args: tuple[str, ...], renderer: str, *, nice: int | None) -> str:
    flags = " ".join(a for a in args if a not in OFFLINE_ARGS)
    return (f"headless Debian chromium, software WebGL by {renderer}, {viewport[0]}x{viewport[1]} viewport, "
            f"environment map and shadows off, flags: {flags or '-'}"
            + (f", nice {nice:+d} (in real use the browsers run on other machines)" if nice is not None else ""))
