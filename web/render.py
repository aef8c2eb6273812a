"""The browser app's render thread: the scene after every control step, bars, handle, status.

A mixin of :class:`web.app.TeleopApp`.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from teleop.recording.session import recording_path
from web.panels import _finite_float
from web.runner import request_realtime
from web.scene import FRONT, HANDLE_FRONT, SLOT_COLOURS, bar_segments, forecast_points

__all__ = ["RenderMixin"]

_log = logging.getLogger("web.app")


class RenderMixin:
    """The render thread's loop and what it draws each frame."""

    # -- render thread -------------------------------------------------------------
    def _gripper_xz(self) -> np.ndarray:
        with self.session.lock:
            return np.asarray(self.session.task.sim.gripper_xz(), dtype=float).copy()

    def _render_loop(self) -> None:
        """Draw the arm right after every control step; overlays at least ``render_hz``.

        The arm's state only changes inside a step, so drawing on the step's
        event sends each new pose at once instead of up to one render period
        later, and a wake-up without a new step redraws only what a person's
        input can change between steps (the target marker, the handle) and the
        panels when they are due: drawing the unchanged arm again costs CPU
        (and the GIL the control thread needs) for nothing.
        """
        if self.config.server_priority:
            request_realtime(self.config.server_priority)  # it shares the GIL with the control step
        period = 1.0 / self.config.render_hz
        bars_period = 1.0 / self.config.bars_hz
        status_period = 1.0 / self.config.status_hz
        last_bars = last_status = -np.inf
        last_step = -1
        stepped = self.loop.stepped
        while not self._stop.is_set():
            stepped.wait(period)
            stepped.clear()
            if self._stop.is_set():
                break
            now = time.perf_counter()
            step = self.loop.steps
            do_scene = step != last_step
            do_bars = now - last_bars >= bars_period * 0.9
            do_status = now - last_status >= status_period * 0.9
            try:
                self._render_frame(do_bars, do_status, do_scene=do_scene)
            except Exception as exc:  # keep drawing; a broken frame must not freeze the page
                # The next frame fails the same way: one traceback per kind, then a count.
                self._frame_errors.exception(f"render: {type(exc).__name__}", "render frame failed")
            last_step = step
            if do_bars:
                last_bars = now
            if do_status:
                last_status = now

    def _render_frame(self, do_bars: bool, do_status: bool, *, do_scene: bool = True) -> None:
        t0 = time.perf_counter()
        s = self.session
        with s.lock:  # copy only; drawing happens outside the lock
            if do_scene:
                data = s.task.sim.data
                xpos = data.xpos.copy()
                xmat = data.xmat.copy()
                mocap_pos = data.mocap_pos.copy()
                mocap_quat = data.mocap_quat.copy()
            gripper = np.asarray(s.task.sim.gripper_xz(), dtype=float).copy()
            step = self.loop.steps
            forecast = self._forecast_locked() if do_bars else None
        active = bool(self.mouse.active)
        target = self.mouse.target
        with self.server.atomic():
            if do_scene:
                self.scene.update_from_arrays(
                    xpos[None], xmat.reshape(1, -1, 3, 3), mocap_pos[None], mocap_quat[None]
                )
                self.clock_probe.position = (float(step), 0.0, 0.0)
            # The handle moves in the same batch as the arm: it never trails the gripper.
            self._update_handles(gripper)
            if forecast is not None:
                self._draw_bars(*forecast)
            dragged = active and target is not None and self.mouse.dragging
            if dragged:
                self.target_marker.position = (float(target[0]), self.plane_y - FRONT, float(target[1]))
            self.target_marker.visible = dragged
        if do_status:
            self._update_status(active)
            if recording_path(self.session) != self._shown_recording:  # e.g. stopped by a failed write
                self._sync_recording()
        if do_scene:
            self.render_times.append(time.perf_counter() - t0)
            if len(self.render_times) > 2000:
                del self.render_times[:1000]

    def _forecast_locked(self) -> tuple[np.ndarray, np.ndarray, str | None]:
        """(gripper, predicted path, slot it heads for) of the actor alone; caller holds session.lock."""
        s = self.session
        obs = s.task.observe()
        horizon = max(1, round(self.config.bars_horizon / s.task.sim.config.control_dt))
        path = np.asarray(s.predict_from(obs.s, horizon), dtype=float)
        heading = None
        if obs.held:
            tip = np.asarray(obs.peg_tip, dtype=float)[[0, 2]] - np.asarray(obs.gripper_xz, dtype=float)
            heading = s.task.geometry.heading_slot(path, tip)
        self._heading = heading
        return np.asarray(obs.gripper_xz, dtype=float), path, heading

    def _draw_bars(self, gripper: np.ndarray, path: np.ndarray, heading: str | None) -> None:
        """Bars at equal arc length along the forecast (Figure 4), and an X at its end
        coloured by the slot it heads for (grey: not clear yet)."""
        n = self.MAX_BARS
        y = self.plane_y - FRONT
        pts = forecast_points(np.vstack([gripper, path]), self.config.bar_spacing, n)
        segs = np.zeros((n + 2, 2, 3))
        end = path[-1] if len(path) and np.all(np.isfinite(path[-1])) else gripper
        if len(pts):
            segs[: len(pts)] = bar_segments(pts, self.config.bar_half_length, y)
        segs[len(pts):n] = [end[0], y, end[1]]  # parked: zero length at the end, out of sight under the X
        r = self.config.bar_half_length * 0.8
        for i, (dx, dz) in enumerate(((1.0, 1.0), (1.0, -1.0))):
            segs[n + i] = [[end[0] - r * dx, y, end[1] - r * dz], [end[0] + r * dx, y, end[1] + r * dz]]
        colours = self._bar_colours
        colours[n:] = SLOT_COLOURS.get(heading or "", (120, 120, 120))
        self.bars.points = segs
        self.bars.colors = colours

    def _update_handles(self, gripper: np.ndarray) -> None:
        now = time.monotonic()
        live = self.server.get_clients()
        with self._lock:
            for cid, panel in self._panels.items():
                g = panel.grip_handle
                if g is None or cid not in live:  # gone: its disconnect callback is on the way
                    continue
                want = np.array([gripper[0], self.plane_y - HANDLE_FRONT, gripper[1]])
                if np.all(np.isfinite(want)) and np.max(np.abs(np.asarray(g.position) - want)) > 5e-4:
                    g.position = want
                if panel.dragging:
                    # The person holds the button still: nothing arrives from the
                    # browser, yet the drag is live. Re-send the held target so the
                    # inbox's staleness only catches browsers that are gone.
                    if (
                        panel.last_target is not None
                        and now - panel.last_keepalive > 1.0 / self.config.keepalive_hz
                        and now - panel.last_motion < self.config.hold_limit
                    ):
                        panel.last_keepalive = now
                        self.mouse.set_target(panel.last_target, client_id=cid)

    def _update_status(self, active: bool) -> None:
        st = self.session.status()
        loop = self.loop.stats()
        trial = getattr(st, "trial", "?")
        t = _finite_float(getattr(st, "t", float("nan")))
        k = _finite_float(getattr(st, "k", float("nan")))
        k_learned = _finite_float(getattr(st, "k_learned", float("nan")))
        share = _finite_float(getattr(st, "supervisor_share", float("nan")))
        outcomes = getattr(st, "outcomes", None) or getattr(st, "last_outcomes", ()) or ()
        waiting = bool(getattr(st, "waiting", False))
        shown = self.settings
        slot, released = shown.slot, shown.when_released
        with self._lock:
            heading = self._heading
            operator = self._operator
        cap = _finite_float(getattr(st, "max_time", float("nan")))
        # One short line each, so the panel below does not jump as the numbers change.
        if waiting:
            head = f"**Trial {trial}** waits at home · target **{slot}**"
        elif t is not None:
            head = f"**Trial {trial}** · {t:.1f} s" + (f" of {cap:.0f}" if cap is not None else "") + f" · target **{slot}**"
        else:
            head = f"**Trial {trial}**"
        lines = [head, "Driving: " + self.driver_text(active, k, waiting, released, operator)]
        if k_learned is not None:
            lines.append(f"Learned k here: **{k_learned:.2f}** (the actor's earned share at this state)")
        if heading is None:
            lines.append("Actor heads for: — (no peg in hand, or not clear yet)")
        elif heading == slot:
            lines.append(f"Actor heads for: **{heading}** slot, the target")
        else:
            lines.append(f"Actor heads for: **{heading}** slot, **not the target**")
        lines += [
            (f"Supervised: {100 * share:.0f} % of this trial" if share is not None else "Supervised: —")
            + " · outcomes: " + (", ".join(str(o) for o in reversed(list(outcomes)[-3:])) or "—"),
            f"Real time: {100 * loop.overrun_fraction:.1f} % late or missed ({loop.missed_periods} of {loop.periods})",
        ]
        if getattr(st, "awaiting_release", False):
            lines.insert(1, "**Peg in the slot:** open the gripper [H] to finish the trial")
        if loop.error:
            lines.append(f"**Control loop stopped:** {loop.error}")
        self.status_md.content = "  \n".join(lines)
        curve = list(getattr(self.session, "learning_curve", []) or [])
        if len(curve) != self._curve_len:
            self._curve_len = len(curve)
            arr = np.asarray(curve, dtype=float).reshape(-1, 2)
            self.curve.data = (arr[:, 0], arr[:, 1])
            self.curve.visible = len(arr) > 0
            self._curve_hint.visible = len(arr) == 0

    def driver_text(self, active: bool, k: float | None, waiting: bool, released: str,
                    operator: int | None) -> str:
        """Who drives now and with what weight, for the status line."""
        if operator is None:
            return "**nobody**: no operator is connected, the arm stands still"
        if waiting:
            return "**waiting for you**: drag the gripper, press I J K L or G, or Start [Space] to let the actor go"
        if active:
            k = 0.0 if k is None else k
            if self.mouse.dragging or self.mouse.keys:
                if k <= 0.0:
                    return f"**you**, your weight **100 %** (k = {k:.2f})"
                return f"**you and the actor**: your weight **{100 * (1 - k):.0f} %** (k = {k:.2f})"
            return "**you**: grip command (k = 0)"
        if released == "actor":
            return "**the actor** alone (k = 1)"
        return "**nobody**: the arm holds still"
