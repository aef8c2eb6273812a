"""The browser teleoperation app (web/), tested headless and in a real chromium.

Browser tests share one chromium (tests/conftest.py) and draw without
environment map or shadows in a 640x480 viewport. Timing is never asserted as
an absolute number; latencies are measured by ``teleop bench web``.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from conftest import Viewer, wait_until
from web.app import WebConfig
from web.scene import bar_segments
from web.runner import RealTimeLoop
from teleop.recording.session import start_recording, stop_recording
from teleop.recording.session import recording_path

# -- headless pieces ---------------------------------------------------------------


def test_bar_segments_are_short_and_perpendicular_to_the_path() -> None:
    t = np.linspace(0, 1, 20)
    path = np.stack([0.2 + 0.3 * t, 0.4 - 0.1 * t**2], axis=1)
    seg = bar_segments(path, 0.015, plane_y=-0.02)
    assert seg.shape == (20, 2, 3)
    mid = seg.mean(axis=1)
    np.testing.assert_allclose(mid[:, [0, 2]], path, atol=1e-12)  # centred on the path
    np.testing.assert_allclose(seg[:, :, 1], -0.02)
    bar = seg[:, 0, [0, 2]] - seg[:, 1, [0, 2]]
    np.testing.assert_allclose(np.linalg.norm(bar, axis=1), 0.03, rtol=1e-9)
    tangent = np.gradient(path, axis=0)
    cos = np.abs(np.sum(bar * tangent, axis=1)) / (np.linalg.norm(bar, axis=1) * np.linalg.norm(tangent, axis=1))
    assert np.all(cos < 1e-9)


def test_bar_segments_tolerate_bad_predictions() -> None:
    path = np.array([[0.3, 0.3], [np.nan, 0.3], [0.3, np.inf], [0.3, 0.3]])
    seg = bar_segments(path, 0.01, plane_y=0.0)
    assert np.all(np.isfinite(seg))
    assert bar_segments(np.zeros((0, 2)), 0.01, 0.0).shape == (1, 2, 3)
    still = bar_segments(np.full((5, 2), 0.3), 0.01, 0.0)  # no motion: upright bars
    np.testing.assert_allclose(still[:, 0, 2] - still[:, 1, 2], 0.02)


def test_real_time_loop_counts_overruns_and_does_not_burst() -> None:
    calls: list[float] = []

    def slow_every_third() -> None:
        calls.append(time.perf_counter())
        if len(calls) % 3 == 0:
            time.sleep(0.03)  # longer than the 0.02 s period: an overrun

    loop = RealTimeLoop(slow_every_third, 0.02)
    loop.start()
    wait_until(lambda: loop.steps >= 12, timeout=20)
    loop.stop()
    st = loop.stats()
    assert st.error is None
    assert st.overruns >= st.steps // 3 - 1
    assert st.overruns <= st.steps // 3 + 1
    # After an overrun the schedule re-anchors: no two steps ever start closer
    # than the work of one step (a burst would start them back to back).
    gaps = np.diff(calls)
    assert np.all(gaps > 0.005)


def test_real_time_loop_counts_the_periods_a_long_step_took_from_the_others() -> None:
    calls = 0

    def blocks_every_fifth() -> None:
        nonlocal calls
        calls += 1
        if calls % 5 == 0:
            time.sleep(0.05)  # 2.5 periods of 0.02 s: late itself, and no step in the next 1.5

    loop = RealTimeLoop(blocks_every_fifth, 0.02, trace=True)
    loop.start()
    wait_until(lambda: loop.steps >= 25, timeout=20)
    loop.stop()
    st = loop.stats()
    assert st.overruns >= 4
    # Every period without an on-time step counts, not only the late steps.
    assert st.missed_periods > 1.8 * st.overruns
    assert st.overrun_fraction == pytest.approx(st.missed_periods / st.periods)
    assert 0.0 < st.overrun_fraction < 1.0
    frozen = loop.stats().periods
    time.sleep(0.05)
    assert loop.stats().periods == frozen  # a stopped loop's periods stop too
    timings = list(loop.timings or [])
    assert len(timings) == st.steps
    assert all(t.end >= t.start >= t.due - 1e-3 for t in timings)


def test_real_time_loop_reports_a_failing_step() -> None:
    def boom() -> None:
        raise RuntimeError("bad step")

    loop = RealTimeLoop(boom, 0.01)
    loop.start()
    wait_until(lambda: not loop.running, timeout=10)
    assert "bad step" in (loop.stats().error or "")


def test_web_config_rejects_bad_values() -> None:
    from teleop.errors import ConfigError

    with pytest.raises(ConfigError, match="port"):
        WebConfig(port=70000)
    with pytest.raises(ConfigError, match="render_hz"):
        WebConfig(render_hz=float("nan"))
    with pytest.raises(ConfigError, match="realtime_priority"):
        WebConfig(realtime_priority=120)
    for grace in (-1.0, float("nan"), 600.0):
        with pytest.raises(ConfigError, match="operator_grace"):
            WebConfig(operator_grace=grace)


# -- in the browser ----------------------------------------------------------------

def _operator(app, open_viewer) -> Viewer:
    v = open_viewer(app)
    wait_until(lambda: app.operator_id == v.client_id, timeout=10)
    wait_until(lambda: "/teleop/handle" in v.node_names(), timeout=15)
    return v


def _gripper(app) -> np.ndarray:
    with app.session.lock:
        return np.asarray(app.session.task.sim.gripper_xz(), dtype=float).copy()


def _grab_point(app) -> np.ndarray:
    """World point on the drag handle, a little off its centre (where a hand would press)."""
    panel = app._panels[app.operator_id]
    pos = np.asarray(panel.grip_handle.position, dtype=float)
    return pos + 0.3 * app.config.handle_radius * np.array([1.0, 0.0, 1.0])


def _browser_bars(v: Viewer) -> np.ndarray:
    arr = v.page.evaluate(
        """() => { const r = window.__viserMutable.nodeRefFromName['/teleop/bars'];
                   const o = r && (r.current || r); if (!o) return null; let out = null;
                   o.traverse(c => { if (!out && c.geometry && c.geometry.attributes.instanceStart)
                       out = Array.from(c.geometry.attributes.instanceStart.data.array); });
                   return out; }"""
    )
    return np.asarray(arr if arr is not None else [], dtype=float).reshape(-1, 2, 3)


@pytest.mark.browser
def test_page_loads_and_scene_nodes_exist(make_app, open_viewer) -> None:
    app = make_app()
    v = _operator(app, open_viewer)
    names = v.node_names()
    assert any(n.startswith("/bodies/") for n in names), names  # mjviser's batched bodies
    assert any(n.startswith("/fixed_bodies/") for n in names), names
    for n in ("/teleop/bars", "/teleop/handle", "/teleop/backdrop", "/teleop/slot_marker", "/teleop/probe"):
        assert n in names
    text = v.page.inner_text("body")
    assert "You are the operator" in text and "Driving: the actor alone" in text and "Learning curve" in text
    assert "Learned k here: 0.00" in text
    assert " of 60 · target upper" in text  # the trial's time limit, shown beside its time
    assert app.curve is not None and app.curve.scales == {"x": {"time": False}, "y": {"auto": True}}
    # The probe carries the last rendered control step: the scene is live.
    probe = lambda: v.page.evaluate(  # noqa: E731
        "() => { const r = window.__viserMutable.nodeRefFromName['/teleop/probe'];"
        " return (r.current || r).position.x; }"
    )
    first = probe()
    wait_until(lambda: probe() > first, timeout=10)


@pytest.mark.browser
def test_k_slider_changes_k_in_the_session(make_app, open_viewer) -> None:
    app = make_app()
    v = _operator(app, open_viewer)
    assert app.settings.k_mode == "auto"
    slider = _slider(v, "k (slider)")
    wait_until(lambda: slider.get_attribute("aria-disabled") == "true", timeout=10)  # k is learned: no slider
    v.page.get_by_text("k from").locator("xpath=ancestor::*[.//input][1]").locator("input").first.click()
    v.page.get_by_role("option", name="slider").click()
    wait_until(lambda: app.settings.k_mode == "slider", timeout=10)
    session = app.session
    k0 = session.k_slider
    want = round(k0 + 0.05, 2)
    # The slider is live only while k comes from it.
    wait_until(lambda: slider.get_attribute("aria-disabled") != "true", timeout=10)
    slider.focus()
    for _ in range(5):
        v.page.keyboard.press("ArrowRight")
    wait_until(lambda: math.isclose(app.settings.k, want, abs_tol=1e-9), timeout=10)
    wait_until(lambda: session.k_mode == "slider" and abs(session.k_slider - want) < 1e-9, timeout=10)
    # While the person drags their command takes over (k = 0) ...
    gx, gz = session.task.sim.gripper_xz()
    app.on_drag_world(v.client_id, v.client_id, "start", [gx, 0.0, gz])
    wait_until(lambda: session.status().supervisor_active and session.status().k == 0.0, timeout=10)
    wait_until(lambda: "Driving: you, your weight 100 % (k = 0.00)" in v.page.inner_text("body"), timeout=10)
    # ... unless the person lowers their weight: then the slider's k blends in.
    app.on_min_weight(v.client_id, 0.5)
    wait_until(lambda: abs(session.status().k - want) < 1e-9, timeout=10)
    wait_until(lambda: f"you and the actor: your weight {100 * (1 - want):.0f} % (k = {want:.2f})"
               in v.page.inner_text("body"), timeout=10)
    app.on_drag_world(v.client_id, v.client_id, "end", [0.0, 0.0, 0.0])


@pytest.mark.browser
def test_drag_steers_the_gripper_and_release_ends_supervision(make_app, open_viewer) -> None:
    app = make_app()
    v = _operator(app, open_viewer)
    op = v.client_id
    app.on_k_mode(op, "slider")  # the callbacks' code path: k = 0, the person drives alone
    app.on_k(op, 0.0)
    app.on_when_released(op, "hold still")
    start = _gripper(app)
    goal = start + np.array([0.10, -0.08])
    assert not app.mouse.active
    offsets = np.linspace(0, 1, 15)[1:, None] * np.array([goal[0] - start[0], 0.0, goal[1] - start[1]])
    for attempt in range(2):
        # Software WebGL can lag the server by a frame or two under load: let the page
        # draw the handle where the server put it, then press on it.
        time.sleep(1.0)
        grab = _grab_point(app)
        v.drag_start(grab)
        v.drag_path([grab + d for d in offsets])
        try:
            wait_until(lambda: app.mouse.active, timeout=8)
            break
        except AssertionError:
            v.drag_end()
            if attempt == 1:
                raise
    target = app.mouse.target
    assert target is not None
    np.testing.assert_allclose(target, goal, atol=0.01)  # the drag maps to the x-z plane
    d0 = np.linalg.norm(start - goal)
    # Held still, the drag stays live and the arm closes in on the target.
    wait_until(lambda: np.linalg.norm(_gripper(app) - goal) < 0.3 * d0, timeout=15)
    assert app.mouse.active
    assert app.session.status().supervisor_active
    v.drag_end()
    wait_until(lambda: not app.mouse.active, timeout=5)
    wait_until(lambda: not app.session.status().supervisor_active, timeout=5)
    # The handle stays on the gripper (it never trails it).
    wait_until(
        lambda: np.linalg.norm(np.asarray(app._panels[op].grip_handle.position)[[0, 2]] - _gripper(app)) < 0.01,
        timeout=5,
    )


@pytest.mark.browser
def test_bars_are_drawn_and_move_when_the_actor_changes(make_app, open_viewer) -> None:
    app = make_app()
    v = _operator(app, open_viewer)
    app.on_when_released(v.client_id, "hold still")  # the arm stands still; only the actor changes
    wait_until(lambda: _browser_bars(v).size > 0, timeout=10)
    bars = _browser_bars(v)
    assert bars.shape[0] >= 5 and np.all(np.isfinite(bars))
    before = _browser_bars(v).copy()
    with app.session.lock:  # a different actor: +0.1 m/s in x everywhere
        learner = app.session.learner
        learner.actor_weights[0] += 0.1 / learner.actor_tiles.n_tilings  # 25 active tiles sum
    wait_until(lambda: _browser_bars(v)[:, :, 0].mean() > before[:, :, 0].mean() + 0.02, timeout=10)


@pytest.mark.browser
def test_a_watching_browser_cannot_command(make_app, open_viewer) -> None:
    app = make_app()
    op = _operator(app, open_viewer)
    watcher = open_viewer(app, role="watch")
    assert app.operator_id == op.client_id
    wait_until(lambda: "Watching" in watcher.page.inner_text("body"), timeout=10)
    assert "/teleop/handle" not in watcher.node_names()
    k0 = app.session.status().k
    settings0 = (app.settings.k, app.settings.k_mode, app.settings.slot)
    # The controls are disabled in the page ...
    thumb = _slider(watcher, "k (slider)")
    wait_until(lambda: thumb.get_attribute("aria-disabled") == "true", timeout=10)
    assert watcher.page.locator("[role=combobox][disabled]").count() >= 3  # dropdowns
    # ... and a hand-made message is ignored: a slider update on the watcher's own
    # (disabled) slider and a drag on the operator's handle.
    k_uuid = app._panels[watcher.client_id].handles["k"]._impl.uuid
    watcher.send({"type": "GuiUpdateMessage", "uuid": k_uuid, "updates": {"value": 0.93}})
    for owner in (str(op.client_id), ""):
        for phase in ("start", "update"):
            watcher.send(_drag_message("/teleop/handle", owner, phase, (0.7, 0.3)))
    time.sleep(0.5)
    assert not app.mouse.active
    assert (app.settings.k, app.settings.k_mode, app.settings.slot) == settings0
    assert app.session.status().k == pytest.approx(k0, abs=0.2)  # only the learned schedule may move it
    assert app.mouse.grip is None


def _drag_message(name: str, owner: str, phase: str, screen_xy: Any) -> dict[str, Any]:
    """A hand-made viser scene-node drag message (what a page sends for a drag)."""
    return {"type": "SceneNodeDragMessage", "phase": phase, "name": name, "instance_index": None,
            "start_position": [0.0, 0.0, 0.0], "start_screen_pos": [0.5, 0.5], "end_position": [0.0, 0.0, 0.0],
            "end_screen_pos": list(screen_xy), "button": "left", "modifier": None, "owner": owner}


def _operator_and_watcher(make_app, open_viewer, *, watcher_role: str = "watch",
                          **web: Any) -> tuple[Any, Viewer, Viewer]:
    """A fresh app (``web``: WebConfig fields) with an operator page and a second page that watches.

    With ``watcher_role="operator"`` the watcher holds the operator link too: it is
    opened first, and the operator's page, the newest, took over from it.
    """
    app = make_app(web=web)
    first = open_viewer(app, role=watcher_role) if watcher_role == "operator" else None
    op = _operator(app, open_viewer)
    watcher = first if first is not None else open_viewer(app, role=watcher_role)
    wait_until(lambda: "Watching" in watcher.page.inner_text("body"), timeout=10)
    return app, op, watcher


def _slider(v: Viewer, label: str):
    """The slider thumb of the slider labelled ``label``."""
    return v.page.get_by_text(label, exact=True).locator("xpath=ancestor::*[.//*[@role='slider']][1]").locator(
        "[role=slider]").first


def _dropdown(v: Viewer, label: str):
    """The input of the dropdown labelled ``label`` (its label's nearest container with an input)."""
    return v.page.get_by_text(label, exact=True).locator("xpath=ancestor::*[.//input][1]").locator("input").first


@pytest.mark.browser
def test_the_operator_hands_over_control_in_the_page(make_app, open_viewer) -> None:
    app, op, watcher = _operator_and_watcher(make_app, open_viewer, watcher_role="operator")
    assert f"browser {watcher.client_id}" in watcher.page.inner_text("body")  # it can tell its number
    # As a person does it: open the Operator folder, pick the watcher, press the button.
    op.page.get_by_text("Operator", exact=True).click()
    _dropdown(op, "Hand over to").click()
    op.page.get_by_role("option", name=f"browser {watcher.client_id}").click()
    op.page.get_by_role("button", name="Hand over").click()
    wait_until(lambda: app.operator_id == watcher.client_id, timeout=10)
    # Each page shows its new role; the handle moved from one to the other.
    wait_until(lambda: "You are the operator" in watcher.page.inner_text("body"), timeout=10)
    wait_until(lambda: "Watching" in op.page.inner_text("body"), timeout=10)
    wait_until(lambda: "/teleop/handle" in watcher.node_names(), timeout=10)
    wait_until(lambda: "/teleop/handle" not in op.node_names(), timeout=10)
    # The former watcher commands from its page ...
    app.on_when_released(watcher.client_id, "hold still")  # nobody else changes the grip
    watcher.page.get_by_role("button", name="Close gripper").click()
    wait_until(lambda: app.session.task.sim.grip == 1.0, timeout=10)
    # ... and the former operator cannot: its controls are disabled, and messages
    # sent by hand (the k slider, a drag on the handle) are ignored.
    wait_until(lambda: _slider(op, "k (slider)").get_attribute("aria-disabled") == "true", timeout=10)
    k_uuid = app._panels[op.client_id].handles["k"]._impl.uuid
    settings0 = (app.settings.k, app.settings.k_mode)
    op.send({"type": "GuiUpdateMessage", "uuid": k_uuid, "updates": {"value": 0.93}})
    for phase in ("start", "update"):
        op.send(_drag_message("/teleop/handle", str(op.client_id), phase, (0.7, 0.3)))
    time.sleep(0.5)
    assert not app.mouse.dragging
    assert (app.settings.k, app.settings.k_mode) == settings0


@pytest.mark.browser
def test_closing_the_operator_page_mid_drag_releases_the_supervisor(make_app, open_viewer, tmp_path) -> None:
    # A long staleness window: only the disconnect itself can release the drag.
    app = make_app(web={"operator_grace": 5.0}, mouse_kwargs={"stale_after": 60.0})
    other = open_viewer(app)  # the operator link too, or it could never take over; the newest page steers
    v = _operator(app, open_viewer)
    app.on_when_released(v.client_id, "hold still")
    path = start_recording(app.session, tmp_path / "leave.mcap")
    grab = _grab_point(app)
    v.drag_start(grab)
    v.drag_path([grab + np.array([0.01 * i, 0.0, -0.01 * i]) for i in range(1, 6)])
    wait_until(lambda: app.mouse.active, timeout=5)
    t0 = time.monotonic()
    v.page.close()
    wait_until(lambda: not app.mouse.active, timeout=10)
    print(f"released {1000 * (time.monotonic() - t0):.0f} ms after the page closed")
    # The remaining browser becomes the operator, once the role has waited for a reload.
    assert app.operator_id is None
    wait_until(lambda: "waiting in case it reloads" in other.page.inner_text("body"), timeout=5)
    wait_until(lambda: app.operator_id == other.client_id, timeout=app.config.operator_grace + 5)
    # The record says who left, then who took over (it said neither before).
    stop_recording(app.session)
    from teleop.recording import read_recording

    changes = [m.data for m in read_recording(path).events if m.data["kind"] == "operator_change"]
    assert [(c["client_id"], c["previous"]) for c in changes] == [(None, v.client_id), (other.client_id, None)]


@pytest.mark.browser
def test_the_operator_reloading_its_page_keeps_the_role(make_app, open_viewer) -> None:
    # The longest grace: how long a page takes to load is not what this test is about
    # (with a grace of 0 it fails: the watcher gets the role at once).
    app, op, watcher = _operator_and_watcher(make_app, open_viewer, operator_grace=60.0)
    before = set(app.server.get_clients())
    op.page.reload()  # a new client to viser
    wait_until(lambda: set(app.server.get_clients()) - before, timeout=30)
    new = max(set(app.server.get_clients()) - before)
    wait_until(lambda: app.operator_id is not None, timeout=10)  # its panel is being built
    assert app.operator_id == new
    wait_until(lambda: "You are the operator" in op.page.inner_text("body"), timeout=20)
    assert "Watching" in watcher.page.inner_text("body")


@pytest.mark.browser
def test_bad_input_from_a_browser_is_clamped_or_ignored(make_app, open_viewer) -> None:
    app = make_app()
    v = _operator(app, open_viewer)
    owner = str(v.client_id)
    x0, x1, z0, z1 = app.workspace
    v.send(_drag_message("/teleop/handle", owner, "start", (0.4, 0.5)))
    for pos in ("[NaN, 0.5]", "[0.3, Infinity]", "[-Infinity, 0.3]"):  # numbers JSON cannot carry
        v.page.evaluate(
            "(m) => { m.end_screen_pos = " + pos + "; window.__viserMutable.sendMessage(m); }",
            _drag_message("/teleop/handle", owner, "update", (0.0, 0.0)),
        )
    # NaN and the infinities: dropped before viser stores them (web.security), counted.
    wait_until(lambda: app.guard.dropped("SceneNodeDragMessage") >= 3, timeout=5)
    # A pointer far outside the view is clamped to the workspace's corner.
    v.send(_drag_message("/teleop/handle", owner, "update", (5.0, 3.0)))

    def clamped() -> bool:
        target = app.mouse.target  # read once: a new trial clears it
        return target is not None and bool(np.allclose(target, [x1, z0])) and bool(np.all(np.isfinite(target)))

    wait_until(clamped, timeout=5)
    # k from the slider's wire message: NaN, out of range, not a number.
    k_uuid = app._panels[v.client_id].handles["k"]._impl.uuid
    app.on_k_mode(v.client_id, "slider")
    for value in ("NaN", "7.5", "-3", "'abc'", "Infinity"):
        v.page.evaluate(
            f"(u) => window.__viserMutable.sendMessage({{type: 'GuiUpdateMessage', uuid: u, updates: {{value: {value}}}}})",
            k_uuid,
        )
        time.sleep(0.1)
    time.sleep(0.3)
    k = app.session.status().k
    assert math.isfinite(k) and 0.0 <= k <= 1.0
    # The box shows the k in force again after a rejected value, not what was typed.
    handle = app._panels[v.client_id].handles["k"]
    wait_until(lambda: handle.value == app.settings.k == app.session.k_slider, timeout=5)
    # With k from the learned schedule the slider is disabled, and its number box moves nothing.
    app.on_k(v.client_id, 0.25)
    app.on_k_mode(v.client_id, "learned (visitation)")
    app.on_k(v.client_id, 0.75)
    assert app.session.k_slider == app.settings.k == 0.25 and handle.value == 0.25 and handle.disabled
    app.on_k_mode(v.client_id, "slider")
    # The same code paths, called directly, with values no widget could produce.
    for value in (float("nan"), float("inf"), None, "x", 1e9):
        app.on_k(v.client_id, value)
    app.on_drag_world(v.client_id, v.client_id, "update", [float("nan")] * 3)
    app.on_drag_world(v.client_id, v.client_id, "update", "garbage")
    app.on_slot(v.client_id, "sideways")
    app.on_k_mode(v.client_id, "both")
    app.on_min_weight(v.client_id, float("nan"))
    app.on_max_time(v.client_id, "forever")
    app.on_drag(v.client_id, v.client_id, "update", ("a", "b"))
    v.send(_drag_message("/teleop/handle", owner, "end", (0.5, 0.5)))
    wait_until(lambda: not app.mouse.active, timeout=5)
    steps = app.loop.steps
    wait_until(lambda: app.loop.steps > steps + 5, timeout=10)
    with app.session.lock:
        data = app.session.task.sim.data
        assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))
    assert app.loop.stats().error is None
    assert 0.0 <= app.settings.k <= 1.0


@contextlib.contextmanager
def _serve(cwd, *args: str):
    """``teleop serve --port 0 ARGS`` in a subprocess, read up to its "open http" line.

    Yields (process, the stdout lines read); the process is killed if still running after.
    """
    proc = subprocess.Popen(
        [sys.executable, "-m", "teleop.cli", "serve", "--port", "0", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert proc.stdout is not None
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if "teleop: open http" in line:
                break
        yield proc, lines
    finally:
        if proc.poll() is None:
            proc.kill()


def test_teleop_serve_prints_the_url_and_stops_cleanly_on_ctrl_c(tmp_path) -> None:
    import urllib.request

    with _serve(tmp_path, "--slot", "middle") as (proc, lines):
        url = lines[-1].split()[2] if lines and "teleop: open http://127.0.0.1:" in lines[-1] else None
        assert url is not None
        with urllib.request.urlopen(url, timeout=10) as r:  # the page is served, on loopback
            assert r.status == 200
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert "stopped after" in out
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # nothing saved on the way out


def test_teleop_serve_rejects_bad_flags_in_one_line() -> None:
    for argv, words in (
        (["--port", "70000"], "port"),
        (["--slot", "sideways"], "slot"),
        (["--load-learner", "/no/such/learner.npz"], "load-learner"),
    ):
        r = subprocess.run([sys.executable, "-m", "teleop.cli", "serve", *argv], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, r.stderr
        assert words in r.stderr and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.browser
def test_grip_buttons_and_hotkeys_are_commands(make_app, open_viewer) -> None:
    """Issue: the grip toggle inverted when pressed near a trial change; G and H are commands."""
    app = make_app()
    v = _operator(app, open_viewer)
    grip = lambda: app.session.task.sim.grip  # noqa: E731 - the grip in force on the arm
    assert grip() == 0.0
    v.page.get_by_role("button", name="Close gripper").click()
    wait_until(lambda: grip() == 1.0, timeout=10)
    time.sleep(1.0)  # the press is over; the actor drives again
    v.page.get_by_role("button", name="Close gripper").click()  # twice: closed, not toggled open
    time.sleep(0.3)
    assert grip() == 1.0 and app.session.status().supervisor_active
    v.focus_scene()
    v.page.keyboard.press("h")
    wait_until(lambda: grip() == 0.0, timeout=10)
    v.page.keyboard.press("g")
    wait_until(lambda: grip() == 1.0, timeout=10)


def test_learner_save_and_load_through_the_panel_code_path(make_app, tmp_path) -> None:
    app = make_app(learner_dir=tmp_path / "learners")  # no browser needed: the same handler the buttons call
    path = tmp_path / "learners" / "learner.npz"
    with app.session.lock:
        app.session.learner.actor_weights[0] += 0.01
        saved = app.session.learner.actor_weights.copy()
    app.on_learner_file(0, "save", "learner")  # a name, saved in the server's learners folder
    assert path.is_file()
    with app.session.lock:
        app.session.learner.actor_weights[0] -= 0.05
    app.on_learner_file(0, "load", "learner.npz")
    with app.session.lock:
        np.testing.assert_array_equal(app.session.learner.actor_weights, saved)
    app.on_learner_file(0, "load", "missing")  # a notification, not a crash
    app.on_learner_file(0, "save", "   ")
    # The page names files, never paths: no folders anywhere else, nothing written outside.
    app.on_learner_file(0, "save", str(tmp_path / "no" / "such" / "l.npz"))
    assert not (tmp_path / "no").exists()
    assert sorted(p.name for p in (tmp_path / "learners").iterdir()) == ["learner.npz"]
    assert app.loop.stats().error is None


# -- recording from the browser ------------------------------------------------------


def _record_box(v: Viewer):
    return v.page.get_by_role("checkbox", name="Record")


@pytest.mark.browser
def test_record_toggle_in_the_browser_writes_a_file_that_replays_exactly(make_app, open_viewer, tmp_path) -> None:
    from teleop import verify as resim
    from teleop.recording import read_recording

    target = tmp_path / "recs"  # the server's folder (--record DIR), not there yet
    app = make_app(record_dir=target)
    watcher = open_viewer(app)  # with the operator link too, so that it can be handed the role later
    wait_until(lambda: app.operator_id == watcher.client_id, timeout=10)
    op = open_viewer(app)  # the newest page with the operator link steers
    wait_until(lambda: app.operator_id == op.client_id, timeout=10)
    # A watcher sees the record controls, disabled; a hand-made toggle is ignored.
    wait_until(lambda: _record_box(watcher).is_disabled(), timeout=10)
    rec_uuid = app._panels[watcher.client_id].handles["record"]._impl.uuid
    watcher.send({"type": "GuiUpdateMessage", "uuid": rec_uuid, "updates": {"value": True}})
    time.sleep(0.3)
    assert recording_path(app.session) is None
    # The page offers no folder to choose: the server's is shown; the operator turns recording on.
    assert op.page.get_by_text("Directory", exact=True).count() == 0
    wait_until(lambda: "Files go to the server's folder recs" in op.page.inner_text("body"), timeout=10)
    assert not _record_box(op).is_disabled()
    _record_box(op).click()
    path = wait_until(lambda: recording_path(app.session), timeout=10)
    assert path.parent == target and path.name.startswith("session-")
    wait_until(lambda: path.name in op.page.inner_text("body"), timeout=10)  # the file is shown
    wait_until(lambda: _record_box(watcher).is_checked(), timeout=10)
    steps = app.loop.steps
    wait_until(lambda: app.loop.steps > steps + 5, timeout=10)
    # Hand-over while recording: an operator_change event, and the new operator stops it.
    app.on_handover(op.client_id, f"browser {watcher.client_id}")
    wait_until(lambda: not _record_box(watcher).is_disabled(), timeout=10)
    wait_until(lambda: _record_box(op).is_disabled(), timeout=10)  # each page hears of it on its own
    _record_box(watcher).click()
    wait_until(lambda: recording_path(app.session) is None, timeout=10)
    wait_until(lambda: "Recording saved" in watcher.page.inner_text("body"), timeout=10)  # the notification
    wait_until(lambda: not _record_box(op).is_checked(), timeout=10)  # each page hears of it on its own
    assert [p for p in target.iterdir()] == [path]
    rec = read_recording(path)
    assert not rec.truncated
    kinds = [m.data["kind"] for m in rec.events]
    assert "note" in kinds
    changes = [m.data for m in rec.events if m.data["kind"] == "operator_change"]
    assert [(c["client_id"], c["previous"]) for c in changes] == [(watcher.client_id, op.client_id)]
    result = resim.verify(path, jobs=1)
    assert result.compared == len(rec.steps) > 5 and result.max_deviation == 0.0
    assert app.loop.stats().error is None


def test_record_toggle_errors_become_notifications(make_app, tmp_path) -> None:
    blocker = tmp_path / "file"  # no browser: the handler the toggle calls
    blocker.write_text("")
    for bad in (blocker / "sub", blocker):
        app = make_app(record_dir=bad)
        app.on_record(0, True)
        assert recording_path(app.session) is None
        assert app.loop.stats().error is None
    assert blocker.read_text() == ""  # a file given as the folder is left alone
    app = make_app(record_dir=tmp_path)
    app.on_record(0, True)
    path = recording_path(app.session)
    assert path is not None and path.parent == tmp_path
    app.on_record(0, True)  # already on: nothing changes
    assert recording_path(app.session) == path
    app.on_record(0, False)
    assert recording_path(app.session) is None and path.is_file()
    assert app.loop.stats().error is None


def test_teleop_serve_record_writes_a_closed_file_and_rejects_a_bad_dir(tmp_path) -> None:
    from teleop.recording import read_recording

    blocker = tmp_path / "file"
    blocker.write_text("")
    for bad in (blocker, blocker / "sub"):
        r = subprocess.run([sys.executable, "-m", "teleop.cli", "serve", "--port", "0", "--record", str(bad)],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and "teleop: error: --record" in r.stderr
        assert "Traceback" not in r.stderr and "open http" not in r.stdout  # no server started
    target = tmp_path / "new" / "recs"
    with _serve(tmp_path, "--record", str(target)) as (proc, lines):
        time.sleep(1.0)  # no browser: no operator, so no control step either
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    files = list(target.iterdir())
    assert len(files) == 1 and files[0].name.startswith("session-") and files[0].suffix == ".mcap"
    assert any(f"recording to {files[0]}" in line for line in lines)
    assert f"recording saved to {files[0]}" in out
    rec = read_recording(files[0])
    assert not rec.truncated  # footer written on SIGTERM
    assert len(rec.steps) == 0  # nobody's absence runs trials


def test_the_benchmarks_renderer_gives_webgl(tmp_path) -> None:
    """``fastest_render_args`` picks llvmpipe only where it works, else SwiftShader: never a browser without WebGL."""
    script = (
        "from playwright.sync_api import sync_playwright\n"
        "from web.browser import fastest_render_args, launch, webgl_renderer\n"
        "with sync_playwright() as pw:\n"
        "    args, name = fastest_render_args(pw)\n"
        "    b = launch(pw, args)\n"
        "    print(name, '|', webgl_renderer(b.new_page()))\n"
        "    b.close()\n"
    )
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                       cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 0, r.stderr
    name, got = r.stdout.strip().split(" | ")
    assert got != "None" and ("llvmpipe" in got if "llvmpipe" in name else "SwiftShader" in got), r.stdout
