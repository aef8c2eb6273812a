"""The browser app's input handlers: they write only the mouse inbox and the session's settings.

A mixin of :class:`web.app.TeleopApp`; every handler checks who sent it and what it holds.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from teleop.errors import RecordingError, TeleopError
from teleop.recording.session import recording_of, recording_path, start_recording, stop_recording
from teleop.tasks.peg import SLOTS
from web.panels import _K_MODES, _RELEASED, Panel, _finite_float, _key_for
from web.scene import pointer_on_plane

__all__ = ["InputsMixin"]

_log = logging.getLogger("web.app")


class InputsMixin:
    """What a panel's inputs, drags and keys do."""

    # -- input handlers: they write only the mouse inbox and session settings ---
    def on_drag(self, panel_id: int, client_id: int | None, phase: str, screen_xy: Any) -> None:
        """A drag on the operator's handle or backdrop from browser ``client_id``.

        The target is the pointer projected onto the arm's plane plus the offset
        from the pointer to the gripper at the drag's start, so the gripper does
        not jump to where the press landed.

        Args:
            panel_id: The browser whose handle was dragged.
            client_id: The browser that sent the event.
            phase: ``"start"``, ``"update"`` or ``"end"``.
            screen_xy: The pointer in viser's screen coordinates, [0, 1] x [0, 1].
        """
        with self._lock:
            panel = self._panels.get(panel_id)
            if panel is None or client_id != panel_id or panel_id != self._operator:
                return
            if phase == "end":
                panel.dragging = False
                self.mouse.end_drag(client_id)
                return
            xz = pointer_on_plane(panel.client.camera, screen_xy, self.plane_y)
            if xz is None:
                self.rejected_inputs += 1
                return
            if phase == "start":
                panel.dragging = True
                panel.grab_offset = self._gripper_xz() - xz
                self.mouse.begin_drag(client_id)
            elif not panel.dragging or panel.grab_offset is None:
                return
            # After a trial ended mid-drag the inbox ignores these until the next press.
            self._drag_to(panel, client_id, xz + panel.grab_offset)

    def on_drag_world(self, panel_id: int, client_id: int | None, phase: str, position: Any) -> None:
        """A drag given as world positions (page scripts, the benchmark): as :meth:`on_drag`
        with the target at ``position``'s (x, z)."""
        with self._lock:
            panel = self._panels.get(panel_id)
            if panel is None or client_id != panel_id or panel_id != self._operator:
                return
            if phase == "end":
                panel.dragging = False
                self.mouse.end_drag(client_id)
                return
            xz = self._checked_xz(position)
            if phase == "start":
                panel.dragging = True
                self.mouse.begin_drag(client_id)
            if xz is not None and panel.dragging:
                self._drag_to(panel, client_id, xz)

    def _drag_to(self, panel: Panel, client_id: int, xz: np.ndarray) -> None:
        x0, x1, z0, z1 = self.workspace
        xz = np.array([min(max(xz[0], x0), x1), min(max(xz[1], z0), z1)])
        panel.last_target = xz
        panel.last_keepalive = panel.last_motion = time.monotonic()
        self.mouse.set_target(xz, client_id=client_id)

    def _checked_xz(self, position: Any) -> np.ndarray | None:
        """(x, z) of a world position if finite, clamped to the workspace; else None (logged)."""
        try:
            p = np.asarray(position, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            p = np.array([np.nan])
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            self.rejected_inputs += 1
            _log.warning("ignored a drag position that is not three finite numbers: %r", position)
            return None
        x0, x1, z0, z1 = self.workspace
        xz = np.array([min(max(p[0], x0), x1), min(max(p[2], z0), z1)])
        if xz[0] != p[0] or xz[1] != p[2]:
            _log.info("drag target (%.3f, %.3f) clamped to the workspace: (%.3f, %.3f)", p[0], p[2], *xz)
        return xz

    def on_k(self, client_id: int, value: Any) -> None:
        """The k slider moved (value in [0, 1]; anything else is clamped or ignored)."""
        v = _finite_float(value)
        if v is None:
            self.rejected_inputs += 1
            _log.warning("ignored a k that is not a finite number: %r", value)
            self._sync_panels(None)  # the box shows the k in force again, not what was typed
            return
        learned = self.session.settings.k_mode != "slider"
        if learned:  # the slider is disabled then; its number box must not move it either
            _log.info("ignored a k slider value %r while k comes from the learned schedule", v)
            self._sync_panels(None)
            return
        if not 0.0 <= v <= 1.0:
            _log.info("k %r clamped to [0, 1]", v)
            v = min(max(v, 0.0), 1.0)
        self.session.set_k(v)
        self._sync_panels(client_id)

    def on_k_mode(self, client_id: int, label: Any) -> None:
        """Choose the slider or the learned schedule."""
        mode = _K_MODES.get(str(label))
        if mode is None:
            self._reject("k mode", label)
            return
        self.session.set_k_mode(mode)  # type: ignore[arg-type]
        self._sync_panels(client_id)

    def on_slot(self, client_id: int, slot: Any) -> None:
        """The person chose a target slot (hidden from the actor)."""
        if slot not in SLOTS:
            self._reject("slot", slot)
            return
        self.session.set_slot(str(slot))
        self.slot_marker.place(str(slot))
        self._sync_panels(client_id)

    def on_when_released(self, client_id: int, label: Any) -> None:
        """Actor drives or hold still when the mouse is released."""
        mode = _RELEASED.get(str(label))
        if mode is None:
            self._reject("when-released mode", label)
            return
        self.session.set_when_released(mode)  # type: ignore[arg-type]
        self._sync_panels(client_id)

    def on_learning(self, client_id: int, on: Any) -> None:
        """Learning on or off."""
        self.session.set_learning(bool(on))
        self._sync_panels(client_id)

    def on_exploration(self, client_id: int, on: Any) -> None:
        """Exploration on or off."""
        self.session.set_exploration(bool(on))
        self._sync_panels(client_id)

    def on_grip(self, client_id: int, closed: bool) -> None:
        """Close (G) or open (H) the gripper: a command, so pressing twice never inverts it."""
        self.mouse.set_grip(bool(closed))

    def on_key(self, client_id: int, dx: float, dz: float) -> None:
        """A movement key (or its auto-repeat): move the gripper in direction (dx, dz)."""
        self.mouse.key_move(dx, dz)

    def on_start(self, client_id: int) -> None:
        """Start the waiting trial with the actor driving (until the person acts)."""
        self.session.start_trial()

    def on_min_weight(self, client_id: int, value: Any) -> None:
        """The person's least weight while dragging (1: a drag takes over)."""
        v = _finite_float(value)
        if v is None:
            self._reject("weight", value)
            self._sync_panels(None)
            return
        v = min(max(v, 0.1), 1.0)  # never weighted to nothing
        self.session.set_min_weight(v)
        self._sync_panels(client_id)

    def on_stochastic(self, client_id: int, on: Any) -> None:
        """Footnote 2's draw on or off."""
        self.session.set_stochastic_k(bool(on))
        self._sync_panels(client_id)

    def on_max_time(self, client_id: int, value: Any) -> None:
        """The time limit of the next trials [s]."""
        v = _finite_float(value)
        if v is None:
            self._reject("time limit", value)
            self._sync_panels(None)
            return
        v = min(max(v, 5.0), 600.0)
        self.session.set_max_time(v)
        self._sync_panels(client_id)

    def on_orbit(self, client_id: int, on: Any) -> None:
        """Orbit with left drags on empty space (on), or drag the gripper from anywhere (off)."""
        with self._lock:
            self._orbit = bool(on)
            panel = self._panels.get(client_id)
            if panel is not None and panel.grip_handle is not None:
                self._set_backdrop(panel, not bool(on))
        self._sync_panels(client_id)

    def on_new_learner(self, client_id: int) -> None:
        """Start over with a fresh learner (asks first: this throws the taught actor away)."""
        panel = self._panels.get(client_id)
        if panel is None:
            return
        client = panel.client
        with client.gui.add_modal("Start over with a new learner?") as modal:
            client.gui.add_markdown("The actor and critic start fresh and the autonomy earned is lost "
                                    "(save the learner first to keep it).")
            yes = client.gui.add_button("New learner", color="red")
            no = client.gui.add_button("Cancel")

        @yes.on_click
        def _(event: Any) -> None:
            modal.close()
            if event.client_id == self.operator_id:
                self.session.new_learner()
                client.add_notification("New learner", "The actor starts from scratch.", auto_close_seconds=4.0)

        @no.on_click
        def _(event: Any) -> None:
            modal.close()

    def on_reset(self, client_id: int) -> None:
        """Start a new trial."""
        with self.session.lock:
            self.session.reset_trial()

    def on_learner_file(self, client_id: int, kind: str, name: str) -> None:
        """Save or load the learner named ``name`` in the server's learners folder.

        The page names a learner, never a path (``web.files``); a user error
        becomes a notification, not a traceback.
        """
        client = self._panels.get(client_id)
        try:
            if kind == "save":
                file = self.learners.save(self.session, name)
            else:
                file = self.learners.load(self.session, name)
            title, body, colour = f"Learner {'saved' if kind == 'save' else 'loaded'}", file, "green"
        except (TeleopError, OSError, ValueError) as exc:
            _log.warning("learner %s failed: %s", kind, exc)
            title, body, colour = f"Could not {kind} the learner", str(exc), "red"
        if kind == "save":
            text = self._learners_text()
            with self._lock:
                for panel in self._panels.values():
                    panel.handles["learners"].content = text
        if client is not None:
            client.client.add_notification(title, body, auto_close_seconds=5.0, color=colour)

    def _learners_text(self) -> str:
        names = self.learners.names()
        return ("In the learners folder: " + ", ".join(f"`{n[:-4]}`" for n in names)) if names else \
            "*No saved learner yet.*"

    def on_record(self, client_id: int, on: bool) -> None:
        """The record toggle: start recording into the server's folder, or stop.

        Only the two Session methods run here (the recorder's writer thread does
        the writing); the folder (:attr:`record_dir`) is created if missing and
        the server names the file. A failure becomes a notification; every panel
        then shows the real state.

        Args:
            client_id: The operator's browser.
            on: The toggle's new state.
        """
        panel = self._panels.get(client_id)
        note: tuple[str, str, str] | None = None
        with self._rec_lock:
            try:
                if on and recording_path(self.session) is None:
                    d = self.record_dir
                    try:
                        d.mkdir(parents=True, exist_ok=True)
                    except OSError as exc:
                        raise RecordingError(f"cannot create the recording folder: {exc.strerror or exc}") from exc
                    if not d.is_dir():
                        raise RecordingError("the recording folder is not a folder")
                    path = start_recording(self.session, d)
                    self.recording_failure = None
                    note = ("Recording", path.name, "blue")
                elif not on and recording_path(self.session) is not None:
                    path = stop_recording(self.session)
                    note = ("Recording saved", path.name if path is not None else "", "green")
            except (TeleopError, OSError) as exc:
                _log.warning("record toggle (%s) failed: %s", "on" if on else "off", exc)
                note = ("Could not start recording" if on else "Recording failed", str(exc), "red")
        self._sync_recording()
        if note is not None and panel is not None:
            panel.client.add_notification(note[0], note[1], auto_close_seconds=6.0, color=note[2])

    def _watch_recording(self) -> None:
        """Notice within a fraction of a second when the recorder stopped writing (disk full, disk gone)."""
        while not self._stop.wait(0.2):
            try:
                self._check_recording()
            except Exception:  # noqa: BLE001 - the watch must outlive a bug in one check
                self._frame_errors.exception("recording watch", "checking the recording failed")

    def _check_recording(self) -> None:
        """Stop a recording whose writer failed, and say so in every panel and to ``on_recording_failed``."""
        recorder = recording_of(self.session)
        error = None if recorder is None else recorder.recorder.error
        if not error:
            return
        with self._rec_lock:
            if recording_of(self.session) is not recorder:
                return  # stopped meanwhile (the toggle, or the server's end)
            name = recorder.path.name
            try:
                stop_recording(self.session)
            except TeleopError:
                pass  # it says what `error` says: the file holds what was written before
            self.recording_failure = f"{name}: {error}"
        _log.error("the recording %s failed: %s; the session goes on without it", name, error)
        if self.on_recording_failed is not None:
            self.on_recording_failed(self.recording_failure)
        self._sync_recording()
        with self._lock:
            clients = [p.client for p in self._panels.values()]
        for client in clients:
            client.add_notification("Recording failed", f"{self.recording_failure}. The session goes on; the file "
                                    "holds what was written before.", auto_close_seconds=10.0, color="red")

    def _recording_text(self, path: Path | None) -> str:
        if path is not None:
            return f"Recording to `{path.name}`"
        if self.recording_failure is not None:
            return f"**Recording failed:** {self.recording_failure}. Not recording."
        return f"*Not recording.* Files go to the server's folder `{self.record_dir.name or self.record_dir}`."

    def _sync_recording(self) -> None:
        """Show the session's recording state (toggle, file) in every panel."""
        recording = recording_path(self.session)
        with self._lock:
            self._shown_recording = recording
            text = self._recording_text(recording)
            for panel in self._panels.values():
                hd = panel.handles
                hd["record"].value = recording is not None
                hd["record_file"].content = text

    def on_handover(self, client_id: int, label: str) -> None:
        """The operator hands control to ``"browser <id>"``."""
        try:
            target = int(label.rsplit(" ", 1)[-1])
        except ValueError:
            return
        with self._lock:
            if client_id != self._operator or target not in self._heirs_locked(but=client_id):
                return
            panel = self._panels.get(client_id)
            if panel is not None:
                panel.dragging = False
            self._set_operator_locked(target)

    def _reject(self, what: str, value: Any) -> None:
        self.rejected_inputs += 1
        _log.warning("ignored an unknown %s from a browser: %r", what, value)

    def _sync_panels(self, source: int | None) -> None:
        """Show the current settings in every panel.

        The panel an input came from already holds the value (viser stores it
        before the callback runs), so assigning it again sends nothing.
        """
        s = self.settings
        with self._lock:
            for panel in self._panels.values():
                hd = panel.handles
                hd["min_weight"].value = s.min_weight
                hd["stochastic"].value = s.stochastic_k
                hd["max_time"].value = s.max_time
                hd["orbit"].value = self._orbit
                hd["k"].value = s.k
                hd["k"].disabled = self._slider_disabled(panel.client.client_id)
                hd["k_mode"].value = _key_for(_K_MODES, s.k_mode)
                hd["slot"].value = s.slot
                hd["released"].value = _key_for(_RELEASED, s.when_released)
                hd["learning"].value = s.learning
                hd["exploration"].value = s.exploration
