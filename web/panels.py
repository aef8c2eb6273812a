"""The browser app's per-browser panels and roles: who operates, who watches, the drag handle.

A mixin of :class:`web.app.TeleopApp`; the state it reads lives in ``TeleopApp.__init__``.
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import viser

from teleop.recording.session import recording_path
from teleop.tasks.peg import SLOTS
from web.files import LEARNER_NAME_HELP
from web.scene import HANDLE_FRONT, VIEW_CENTRE, Y_AXIS, reset_camera

__all__ = ["MOVE_KEYS", "Panel", "PanelsMixin"]

_log = logging.getLogger("web.app")

_K_MODES = {"learned (visitation)": "auto", "slider": "slider"}
_RELEASED = {"actor drives": "actor", "hold still": "hold"}
MOVE_KEYS: dict[str, tuple[float, float]] = {"I": (0.0, 1.0), "K": (0.0, -1.0), "J": (-1.0, 0.0), "L": (1.0, 0.0)}
"""Keyboard teleoperation: key -> direction (x, z) in the arm's plane (up, down, left, right)."""

def _finite_float(value: Any) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _key_for(table: dict[str, str], value: str) -> str:
    for k, v in table.items():
        if v == value:
            return k
    return next(iter(table))


@dataclass
class Panel:
    """One browser's controls (client-scoped GUI) and, for the operator, its drag handle."""

    client: viser.ClientHandle
    may_operate: bool = False
    """Opened with the operator link: only such pages can be the operator."""
    inputs: list[Any] = field(default_factory=list)
    handles: dict[str, Any] = field(default_factory=dict)
    grip_handle: Any = None
    """The disc on the gripper the operator drags (operator only)."""
    backdrop: Any = None
    """An invisible wall behind the scene that turns a press beside the handle into a drag."""
    dragging: bool = False
    grab_offset: np.ndarray | None = None
    """Gripper minus pointer on the arm's plane at the drag's start [m]: the target keeps it."""
    last_target: np.ndarray | None = None
    last_keepalive: float = 0.0
    last_motion: float = 0.0


class PanelsMixin:
    """Building each browser's panel, assigning roles, the operator's drag handle."""

    # -- per-browser panels ------------------------------------------------------
    def _on_connect(self, client: viser.ClientHandle) -> None:
        role = self.guard.role_of(client.client_id)
        if role is None:  # gone again before its first message was handled
            return
        with self._lock:
            panel = self._build_panel(client)
            panel.may_operate = role == "operator"
            self._panels[client.client_id] = panel
            if panel.may_operate:
                # The newest page with the operator link steers: a reload, or the
                # operator moving to another machine, needs no extra step.
                self._vacated = None
                self._set_operator_locked(client.client_id)
            else:
                self._apply_roles_locked()
        _log.info("browser %d connected with the %s link (operator: %s)", client.client_id, role, self._operator)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        cid = client.client_id
        # Release first: a browser closed mid-drag must not keep steering.
        self.mouse.end_drag(cid)
        with self._lock:
            panel = self._panels.pop(cid, None)
            if panel is not None:
                panel.dragging = False
            if self._operator == cid:
                self._operator = None
                # Who steered is part of the record: this one left (a reload may take the role back).
                self.session.record_event("operator_change", client_id=None, previous=cid)
                heirs = self._heirs_locked()
                if heirs and self.config.operator_grace > 0:
                    # Perhaps a reload: a new page with the operator link takes the role
                    # (_on_connect); else, after the grace, another such page does.
                    self._vacated = cid
                    timer = threading.Timer(self.config.operator_grace, self._end_vacancy, args=(cid,))
                    timer.daemon = True
                    timer.start()
                elif heirs:
                    self._set_operator_locked(max(heirs))
            self._apply_roles_locked()
        _log.info("browser %d disconnected (operator: %s)", cid, self._operator)

    def _end_vacancy(self, previous: int) -> None:
        """The grace period after the operator left is over: the newest page with the operator link takes over."""
        with self._lock:
            if self._operator is None and self._vacated == previous and not self._stop.is_set():
                self._vacated = None
                heirs = self._heirs_locked()
                if heirs:
                    self._set_operator_locked(max(heirs))
                else:
                    self._apply_roles_locked()

    def _heirs_locked(self, but: int | None = None) -> list[int]:
        """Browsers that may become the operator (opened with its link), except ``but``."""
        return [cid for cid, p in self._panels.items() if p.may_operate and cid != but]

    def _build_panel(self, client: viser.ClientHandle) -> Panel:
        gui = client.gui
        s = self.settings
        p = Panel(client=client)
        hd = p.handles
        hd["role"] = gui.add_markdown("", order=1)
        with gui.add_folder("Supervise", order=10):
            hd["start"] = gui.add_button("Start trial  [Space]", hint="Let the actor go from home (or just drag)")
            hd["close"] = gui.add_button("Close gripper  [G]", hint="The fingers close and stay closed while you drag")
            hd["open"] = gui.add_button("Open gripper  [H]", hint="The fingers open (let go of the peg)")
            hd["released"] = gui.add_dropdown(
                "When released",
                tuple(_RELEASED),
                initial_value=_key_for(_RELEASED, s.when_released),
                hint="Who drives while you are not dragging",
            )
            hd["min_weight"] = gui.add_slider(
                "Your weight", min=0.1, max=1.0, step=0.05, initial_value=max(s.min_weight, 0.1),
                hint="While you drag, your command keeps at least this share (1: you drive, k = 0); "
                     "below 1 the actor blends in with k up to 1 - your weight",
            )
        with gui.add_folder("Gain k", order=20):
            hd["k_mode"] = gui.add_dropdown(
                "k from", tuple(_K_MODES), initial_value=_key_for(_K_MODES, s.k_mode),
                hint="The learned visitation histogram (section 3.1), or the slider",
            )
            hd["k"] = gui.add_slider("k (slider)", min=0.0, max=1.0, step=0.01, initial_value=s.k,
                                     hint="0: you drive; 1: the actor drives (used when k from = slider)")
            hd["stochastic"] = gui.add_checkbox(
                "k as probability", initial_value=s.stochastic_k,
                hint="Footnote 2: each step the actor drives with probability k, else you do")
        with gui.add_folder("Task", order=30):
            hd["slot"] = gui.add_dropdown("Target slot", SLOTS, initial_value=s.slot,
                                          hint="Hidden from the actor")
            hd["reset"] = gui.add_button("Reset trial  [R]")
            hd["max_time"] = gui.add_number("Time limit [s]", initial_value=s.max_time, min=5.0, max=600.0,
                                            step=5.0, hint="From the next trial on")
            hd["learning"] = gui.add_checkbox("Learning", initial_value=s.learning)
            hd["exploration"] = gui.add_checkbox("Exploration", initial_value=s.exploration)
        with gui.add_folder("View", order=35, expand_by_default=False):
            hd["reset_view"] = gui.add_button("Reset view", hint="Back to the side view")
            hd["orbit"] = gui.add_checkbox("Orbit with left drag", initial_value=self._orbit,
                                           hint="Off: a press beside the gripper drags it too, and the view stays")
        with gui.add_folder("Learner", order=40, expand_by_default=False):
            hd["learner_name"] = gui.add_text("Name", initial_value="learner",
                                              hint=f"A learner in the server's learners folder: {LEARNER_NAME_HELP}")
            hd["save"] = gui.add_button("Save learner")
            hd["load"] = gui.add_button("Load learner")
            hd["new_learner"] = gui.add_button("New learner", color="red",
                                               hint="Start over: a fresh actor and critic, no autonomy earned")
            hd["learners"] = gui.add_markdown(self._learners_text())
        with gui.add_folder("Operator", order=50, expand_by_default=False):
            hd["handover_to"] = gui.add_dropdown("Hand over to", ("-",), initial_value="-",
                                                 hint="Each browser's panel tells its number")
            hd["handover"] = gui.add_button("Hand over", hint="The chosen browser becomes the operator; you watch")
            hd["handover_hint"] = gui.add_markdown("")
        with gui.add_folder("Recording", order=60):
            recording = recording_path(self.session)
            hd["record"] = gui.add_checkbox("Record", initial_value=recording is not None,
                                            hint="Record the session to a new session-YYYYmmdd-HHMMSS.mcap in the "
                                                 "server's recording folder (replay it with teleop replay)")
            hd["record_file"] = gui.add_markdown(self._recording_text(recording))
        hd["cmd_close"] = gui.add_command("Close gripper", hotkey="G")
        hd["cmd_open"] = gui.add_command("Open gripper", hotkey="H")
        hd["cmd_reset"] = gui.add_command("Reset trial", hotkey="R")
        hd["cmd_start"] = gui.add_command("Start trial", hotkey="space")
        for key, name in zip(MOVE_KEYS, ("up", "down", "left", "right")):
            hd[f"cmd_{key}"] = gui.add_command(f"Move {name}", hotkey=key)  # type: ignore[arg-type]
        p.inputs = [hd[n] for n in ("start", "close", "open", "released", "min_weight", "k_mode", "stochastic", "slot",
                                    "reset", "max_time", "learning", "exploration", "learner_name", "save", "load",
                                    "new_learner", "record", "cmd_close", "cmd_open", "cmd_reset",
                                    "cmd_start", *(f"cmd_{key}" for key in MOVE_KEYS))]
        cid = client.client_id

        def op(fn: Callable[[Any], None]) -> Callable[[Any], Any]:
            """Run ``fn`` only for the operator's own input events (not server-side syncs)."""

            async def cb(event: Any) -> None:
                if event.client_id is None:
                    return  # our own server-side sync of a panel
                if event.client_id != self.operator_id:
                    # A watcher's input got through (viser leaves some number boxes
                    # enabled): ignore it and put its panel back to the settings.
                    _log.info("ignored an input from watching browser %s", event.client_id)
                    self._sync_panels(None)
                    return
                fn(event)

            return cb

        hd["start"].on_click(op(lambda e: self.on_start(cid)))
        hd["cmd_start"].on_trigger(op(lambda e: self.on_start(cid)))
        hd["close"].on_click(op(lambda e: self.on_grip(cid, True)))
        hd["open"].on_click(op(lambda e: self.on_grip(cid, False)))
        hd["cmd_close"].on_trigger(op(lambda e: self.on_grip(cid, True)))
        hd["cmd_open"].on_trigger(op(lambda e: self.on_grip(cid, False)))
        for key, (dx, dz) in MOVE_KEYS.items():
            hd[f"cmd_{key}"].on_trigger(op(lambda e, dx=dx, dz=dz: self.on_key(cid, dx, dz)))
        hd["min_weight"].on_update(op(lambda e: self.on_min_weight(cid, e.target.value)))
        hd["stochastic"].on_update(op(lambda e: self.on_stochastic(cid, e.target.value)))
        hd["max_time"].on_update(op(lambda e: self.on_max_time(cid, e.target.value)))
        hd["reset_view"].on_click(lambda e: reset_camera(client, self.plane_y))  # anyone's own view
        hd["orbit"].on_update(op(lambda e: self.on_orbit(cid, e.target.value)))
        hd["new_learner"].on_click(op(lambda e: self.on_new_learner(cid)))
        hd["released"].on_update(op(lambda e: self.on_when_released(cid, e.target.value)))
        hd["k_mode"].on_update(op(lambda e: self.on_k_mode(cid, e.target.value)))
        hd["k"].on_update(op(lambda e: self.on_k(cid, e.target.value)))
        hd["slot"].on_update(op(lambda e: self.on_slot(cid, e.target.value)))
        hd["reset"].on_click(op(lambda e: self.on_reset(cid)))
        hd["cmd_reset"].on_trigger(op(lambda e: self.on_reset(cid)))
        hd["learning"].on_update(op(lambda e: self.on_learning(cid, e.target.value)))
        hd["exploration"].on_update(op(lambda e: self.on_exploration(cid, e.target.value)))

        def file_op(kind: str) -> Callable[[Any], None]:
            def cb(event: Any) -> None:  # plain def: file I/O runs in viser's thread pool
                if event.client_id is None or event.client_id != self.operator_id:
                    return
                self.on_learner_file(cid, kind, str(hd["learner_name"].value))

            return cb

        hd["save"].on_click(file_op("save"))
        hd["load"].on_click(file_op("load"))
        hd["handover"].on_click(op(lambda e: self.on_handover(cid, str(hd["handover_to"].value))))

        def record_cb(event: Any) -> None:  # plain def: opening/closing a file runs in viser's pool
            if event.client_id is None:
                return  # our own server-side sync
            if event.client_id != self.operator_id:
                _log.info("ignored a record toggle from watching browser %s", event.client_id)
                self._sync_recording()
                return
            self.on_record(cid, bool(event.target.value))

        hd["record"].on_update(record_cb)
        return p

    def _slider_disabled(self, cid: int) -> bool:
        """The k slider moves k only for the operator, and only when k comes from it
        (otherwise it would seem broken). Caller holds ``self._lock``."""
        return not (cid == self._operator and self.session.settings.k_mode == "slider")

    def _set_operator_locked(self, cid: int) -> None:
        """Give control to browser ``cid`` if it has the operator link (caller holds ``self._lock``)."""
        panel = self._panels.get(cid)
        if panel is None or not panel.may_operate:
            return
        old = self._operator
        if old is not None and old != cid:
            self.mouse.end_drag(old)
        self._operator = cid
        self._apply_roles_locked()
        if old != cid:
            # Who steered is part of the record (a no-op when not recording).
            self.session.record_event("operator_change", client_id=cid, previous=old)

    def _apply_roles_locked(self) -> None:
        """Enable the operator's inputs and drag handle; disable everybody else's."""
        for cid, panel in self._panels.items():
            is_op = cid == self._operator
            hd = panel.handles
            others = tuple(f"browser {i}" for i in sorted(self._heirs_locked(but=cid)))
            for h in panel.inputs:
                h.disabled = not is_op
            hd["k"].disabled = self._slider_disabled(cid)
            if hd["handover_to"].options != (others or ("-",)):
                hd["handover_to"].options = others or ("-",)
            # Nobody to hand over to: say so rather than offer a button that does nothing.
            hd["handover_to"].disabled = hd["handover"].disabled = not (is_op and others)
            hd["handover_hint"].content = (
                "" if others else "*No other page with the operator link is open.*"
            )
            if is_op:
                n = len(self._panels) - 1
                watching = (f" {n} other browser{'s' if n > 1 else ''} watching"
                            + (" (hand over in the Operator folder)." if others else ".") if n else "")
                hd["role"].content = (f"**You are the operator** (browser {cid}). Drag the gripper (the blue disc) "
                                      "to steer it, or move it with I J K L; G closes, H opens, Space starts "
                                      f"a trial with the actor driving.{watching}")
                if panel.grip_handle is None:
                    self._add_handles(panel)
            else:
                if self._operator is not None:
                    who = f"browser {self._operator}"
                elif self._vacated is not None:
                    who = f"nobody for a moment (browser {self._vacated} left; waiting in case it reloads)"
                else:
                    who = "nobody"
                how = (" This page has the operator link: reload it to take over." if panel.may_operate
                       else " This page has the watch-only link.")
                hd["role"].content = f"*Watching* (you are browser {cid}) — the operator is {who}.{how}"
                if panel.grip_handle is not None:
                    panel.dragging = False
                    panel.grip_handle.remove()
                    panel.grip_handle = None
                    self._set_backdrop(panel, False)

    def _add_handles(self, panel: Panel) -> None:
        """The operator's drag handle on the gripper and, unless orbiting, the backdrop."""
        xz = self._gripper_xz()
        r = self.config.handle_radius
        # A thin disc facing the camera, just in front of the fingers: big enough to hit.
        g = panel.client.scene.add_cylinder(
            "/teleop/handle", radius=r, height=0.004, color=(70, 140, 255), opacity=0.35,
            wxyz=Y_AXIS, position=(xz[0], self.plane_y - HANDLE_FRONT, xz[1]), cast_shadow=False,
            receive_shadow=False,
        )
        panel.grip_handle = g
        self._bind_drag(panel, g)
        self._set_backdrop(panel, not self._orbit)

    def _set_backdrop(self, panel: Panel, on: bool) -> None:
        """A see-through wall behind everything: a left press anywhere drags, so a missed
        press never orbits the view away (viser orbits only on empty space)."""
        if on and panel.backdrop is None:
            panel.backdrop = panel.client.scene.add_box(
                "/teleop/backdrop", dimensions=(20.0, 0.01, 20.0), color=(255, 255, 255), opacity=0.0,
                position=(VIEW_CENTRE[0], self.plane_y + 2.0, VIEW_CENTRE[1]), cast_shadow=False,
                receive_shadow=False,
            )
            self._bind_drag(panel, panel.backdrop)
        elif not on and panel.backdrop is not None:
            panel.backdrop.remove()
            panel.backdrop = None

    def _bind_drag(self, panel: Panel, node: Any) -> None:
        cid = panel.client.client_id

        @node.on_drag("left")
        async def _(event: Any) -> None:  # async: phases keep their order
            self.on_drag(cid, event.client_id, event.phase, event.end_screen_pos)
