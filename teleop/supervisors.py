"""Supervisors: whoever supplies aS, the supervisor's action (Figure 1).

Every supervisor answers :meth:`Supervisor.act` with an action in the one
format of :mod:`teleop.sim`, ``[vx [m/s], vz [m/s], grip in [0, 1]]``, or with
None when it is not supervising right now (a person who let go of the mouse).

:class:`ScriptedSupervisor` is the headless one: a waypoint feedback controller
for the peg task that is deliberately sub-optimal (it moves along one axis at
a time, at half the controller's top speed), so the learner has something to
improve on, as the ship's steer-to-origin supervisor of section 3.1 does.
Its decision is a pure function of the observation (:func:`waypoint_action`),
so it can take over mid-trial from whatever state the actor left.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from teleop.errors import ConfigError, RecordingError, check_count, check_number
from teleop.sim import SimConfig
from teleop.tasks.peg import Observation, PegGeometry, check_slot

_log = logging.getLogger(__name__)

__all__ = [
    "IntermittentSupervisor",
    "MouseSupervisor",
    "PHASES",
    "ReplayedSupervisor",
    "ScriptedConfig",
    "ScriptedSupervisor",
    "Supervisor",
    "waypoint_action",
]


@runtime_checkable
class Supervisor(Protocol):
    """Anything that can supply the supervisor's action aS.

    ``act`` is all a supervisor needs. The session also uses, when present:
    ``reset(slot)`` at the start of every trial; ``bind(session)`` once, when the
    supervisor is given to the session (the intermittent supervisor takes the
    predictor from it); a ``k_limit`` attribute, read on every step the
    supervisor acts: a number caps that step's k (0 = a takeover), None leaves
    k to the settings; and ``wants_to_start()``, asked by a session that waits
    for its supervisor before a trial (the browser's person).
    """

    def reset(self, slot: str) -> None:
        """Called at the start of every trial with its target slot (optional)."""
        ...

    def act(self, observation: Observation) -> np.ndarray | None:
        """The supervisor's action (3,) = [vx, vz, grip] for this step, or None if not supervising."""
        ...


# -- scripted ----------------------------------------------------------------------------

PHASES: tuple[str, ...] = (
    "approach",  # rise to the approach height, then move above the peg
    "descend",  # fingers open, straight down onto the peg
    "close",  # squeeze until the peg is held
    "lift",  # straight up off the stand
    "transport",  # along x to the stand-off in front of the board
    "align",  # along z to the target slot's centre line
    "insert",  # along x into the slot
    "retract",  # back out of a wrong alignment
    "place",  # put a peg that slipped or turned in the hand back on its stand
    "open",  # let go: the peg stays in the slot
)
"""The phases of the scripted supervisor, in their usual order."""


@dataclass(frozen=True)
class ScriptedConfig:
    """Parameters of the scripted waypoint supervisor."""

    speed_fraction: float = 0.5
    """Fraction of the controller's ``max_speed`` it moves at (sub-optimal on purpose)."""
    gain: float = 8.0
    """Proportional gain from waypoint error to velocity [1/s]."""
    above: float = 0.06
    """Approach height of the gripper above the peg's centre [m]."""
    lift: float = 0.06
    """Lift of the peg above its rest height before transport [m]."""
    standoff: float = 0.03
    """Distance of the peg's tip in front of the board while aligning [m]."""
    insert_depth: float = 0.037
    """Depth of the peg's tip past the board's front face before letting go [m]."""
    max_slip: float = 0.005
    """A peg held further than this from its centre along x is put back and grasped again [m]."""
    max_tilt: float = 0.1
    """A peg turned further than this in the hand is put back and grasped again [rad]."""
    tolerance: float = 0.002
    """Waypoint reached within this distance per axis [m]."""
    align_tolerance: float = 0.0015
    """Largest height error of the peg's tip for entering the slot [m]."""
    close_above: float = 0.012
    """Start closing the fingers this far above the grasp height on the way down [m].

    A person closes the hand while arriving; doing so also means that the states
    next to the grasp point (not yet held) mostly carry the command "close",
    which is what the actor has to learn there."""

    def __post_init__(self) -> None:
        if not 0 < self.speed_fraction <= 1:
            raise ConfigError(f"speed_fraction must be in (0, 1], got {self.speed_fraction!r}")
        if not self.gain > 0:
            raise ConfigError(f"gain must be positive [1/s], got {self.gain!r}")
        if not (self.tolerance > 0 and self.align_tolerance > 0):
            raise ConfigError(
                f"tolerances must be positive [m], got {self.tolerance!r}, {self.align_tolerance!r}"
            )


def waypoint_action(
    obs: Observation,
    geometry: PegGeometry,
    sim_config: SimConfig = SimConfig(),
    config: ScriptedConfig = ScriptedConfig(),
    slot: str | None = None,
) -> tuple[str, np.ndarray]:
    """The scripted supervisor's phase and action for one observation.

    Stateless: the phase is read off the observation (where the gripper and the
    peg are, whether the peg is held, how far the fingers are open), so the
    controller can take over from any state.

    Args:
        obs: The current observation.
        geometry: Slot, board and stand positions.
        sim_config: The controller's limits (its ``max_speed`` sets the speed).
        config: Supervisor parameters.
        slot: Target slot; None takes ``obs.slot``.

    Returns:
        (phase, action): a name from :data:`PHASES` and the action (3,) =
        [vx [m/s], vz [m/s], grip].
    """
    phase, (vx, vz, grip) = _waypoint(obs, geometry, sim_config, config, slot)
    # Small corrections on the other axis (descend, insert) must not add speed.
    speed = config.speed_fraction * sim_config.max_speed
    norm = float(np.hypot(vx, vz))
    if norm > speed:
        scale = speed / norm
        vx, vz = vx * scale, vz * scale
    return phase, np.array([vx, vz, grip])


def _waypoint(
    obs: Observation,
    geometry: PegGeometry,
    sim_config: SimConfig,
    config: ScriptedConfig,
    slot: str | None,
) -> tuple[str, tuple[float, float, float]]:
    """The phase and raw action (vx, vz, grip) of :func:`waypoint_action` (each axis capped,
    not the norm), as plain floats: numpy costs more than it saves on three numbers."""
    speed = config.speed_fraction * sim_config.max_speed
    gain, tol = config.gain, config.tolerance
    target = slot if slot is not None else obs.slot

    def p(err: float) -> float:
        return min(max(gain * err, -speed), speed)

    gx, gz = obs.gripper_xz.tolist()
    px, _, pz = obs.peg_pos.tolist()
    tip_x, _, tip_z = obs.peg_tip.tolist()
    depth = geometry.depth(tip_x)
    peg_width = 2 * geometry.peg_half_width

    if not obs.held:
        if depth >= config.insert_depth - 3 * tol and geometry.slot_at(tip_z) == target:
            return "open", (0.0, 0.0, 0.0)  # released in the slot: stay clear
        # Anywhere else (on the stand, on the floor, part-way into a slot) grasp it
        # at its centre again.
        if abs(gx - px) > 4 * tol:
            hover = pz + config.above
            if gz < hover - tol:
                return "approach", (0.0, p(hover - gz), 0.0)
            return "approach", (p(px - gx), 0.0, 0.0)
        if abs(gz - pz) > tol:
            closing = gz - pz < config.close_above
            if not closing and obs.finger_gap < peg_width + 0.02 and gz < pz + config.above:
                # Still closed from an earlier try: open on the way up, so the pads
                # neither hit the peg nor stay jammed against the stand.
                return "approach", (0.0, p(pz + config.above - gz), 0.0)
            # Straight down; the small x term removes what is left of the approach error.
            return "descend", (p(px - gx), p(pz - gz), 1.0 if closing else 0.0)
        if obs.finger_gap < peg_width - 0.004:
            return "descend", (0.0, 0.0, 0.0)  # closed on nothing: open, retry
        return "close", (p(px - gx), p(pz - gz), 1.0)

    if obs.finger_gap > peg_width + 0.002:
        return "close", (0.0, 0.0, 1.0)  # touching, not yet squeezing

    slot_z = geometry.slot_z[target]
    dz = slot_z - tip_z
    in_target = geometry.slot_at(tip_z) == target
    lift_z = geometry.rest[2] + config.lift
    slip = gx - px
    # Angle between the peg's axis and +x, whether it pitched or yawed in the hand.
    tilt = float(np.arccos(min(max((tip_x - px) / geometry.peg_half_length, -1.0), 1.0)))
    # A bad grip cannot be inserted (the arm's reach ends, or the peg is crooked).
    bad_grip = abs(slip) > config.max_slip or tilt > config.max_tilt
    if depth >= config.insert_depth - tol and in_target:
        return "open", (0.0, 0.0, 0.0)
    if depth > 0:
        # The tip is in the board: push on inside the target slot, else pull out.
        if in_target and not bad_grip:
            return "insert", (p(config.insert_depth - depth), p(dz), 1.0)
        return "retract", (-speed, 0.0, 1.0)
    if bad_grip:
        # Put the peg back on its stand and let go; the branch above then grasps
        # it afresh at its centre.
        rest_x, rest_z = geometry.rest[0], geometry.rest[2]
        lowest = min(tip_z, 2 * pz - tip_z) - geometry.peg_half_width  # either end, crooked or not
        if abs(px - rest_x) < 8 * tol and lowest < rest_z - geometry.peg_half_width + 0.003:
            return "place", (0.0, 0.0, 0.0)  # over the stand and touching it
        if abs(px - rest_x) > 4 * tol:  # carry the peg's centre over the stand, high
            if gz < lift_z - 3 * tol:
                return "place", (0.0, p(lift_z - gz), 1.0)
            return "place", (p(rest_x - px), 0.0, 1.0)
        return "place", (p(rest_x - px), p(rest_z - pz), 1.0)  # down onto it
    clearance = geometry.slot_half_height[target] - geometry.peg_half_width
    if depth > -config.standoff + tol:
        # Between the stand-off and the board: go on while the tip stays well inside
        # the opening (hysteresis over the tighter alignment tolerance), else back off.
        if abs(dz) < clearance - 0.0005:
            return "insert", (p(config.insert_depth - depth), p(dz), 1.0)
        return "retract", (p(-config.standoff - depth), 0.0, 1.0)
    near_stand = abs(gx - geometry.rest[0]) < geometry.peg_half_length + 0.02
    if near_stand and gz < lift_z - 3 * tol:  # 3 tol: no relapse when the load sags
        return "lift", (0.0, p(lift_z - gz), 1.0)
    if -config.standoff - depth > tol:
        return "transport", (p(-config.standoff - depth), 0.0, 1.0)
    if abs(dz) > config.align_tolerance:
        return "align", (0.0, p(dz), 1.0)
    return "insert", (p(config.insert_depth - depth), p(dz), 1.0)


class ScriptedSupervisor:
    """The scripted waypoint supervisor for the peg task (always supervising).

    Attributes:
        geometry: Slot, board and stand positions.
        sim_config: The controller's limits.
        config: Supervisor parameters.
        slot: Target slot given at :meth:`reset`; None follows ``observation.slot``.
        phase: The phase of the last :meth:`act`, for display.
    """

    def __init__(
        self,
        geometry: PegGeometry,
        sim_config: SimConfig = SimConfig(),
        config: ScriptedConfig = ScriptedConfig(),
    ) -> None:
        """Args:
        geometry: Slot, board and stand positions (``PegTask.geometry``).
        sim_config: The controller's limits.
        config: Supervisor parameters.
        """
        self.geometry = geometry
        self.sim_config = sim_config
        self.config = config
        self.slot: str | None = None
        self.phase = PHASES[0]

    def reset(self, slot: str | None = None) -> None:
        """Starts a trial aimed at ``slot`` (None: follow the observation's slot)."""
        self.slot = check_slot(slot) if slot is not None else None
        self.phase = PHASES[0]

    def act(self, observation: Observation) -> np.ndarray:
        """The waypoint action (3,) = [vx, vz, grip] for this observation."""
        self.phase, action = waypoint_action(observation, self.geometry, self.sim_config, self.config, self.slot)
        return action


# -- intermittent ---------------------------------------------------------------------

class IntermittentSupervisor:
    """Supervises only when needed: the headless stand-in for the person of Figure 4.

    Wraps a scripted supervisor that knows the target slot. Each step it looks
    at the kinematic prediction of the actor alone (the bars, 1 s ahead) and
    takes over when

    * the prediction heads for a wrong slot while the peg is held (the paper's
      Figure 4(b): "a momentary correction ... places the robot on track"), or
    * the actor stalls: its predicted displacement is below ``stall_distance``
      while the scripted supervisor wants to move, or the gripper has really moved
      less than ``stall_distance`` over the last ``stall_steps`` (pushing against
      the board, which the kinematic prediction cannot see), or the two disagree
      on the grip.

    Run it with k = 0, so that an intervention takes over (the supervisor
    "sets k = 0 whenever it loses confidence", section 2), and k = 1 otherwise.

    Once it takes over it keeps control for ``hold_steps`` steps, so the
    correction is momentary but not a flicker.

    Args:
        scripted: The supervisor whose actions are used when supervising.
        stall_distance: Predicted (or actual, over ``stall_steps``) displacement
            below which the actor counts as stalled [m].
        stall_steps: Window for the actual-displacement check [control steps].
        hold_steps: Minimum length of an intervention [control steps].
        slot_reach: A prediction "heads for" a slot when its end point is within
            this distance of the slot's mouth, in z [m].
    """

    def __init__(
        self,
        scripted: ScriptedSupervisor,
        *,
        stall_distance: float = 0.01,
        stall_steps: int = 20,
        hold_steps: int = 10,
        slot_reach: float = 0.05,
    ) -> None:
        w = "intermittent supervisor: "
        check_number("stall_distance", stall_distance, lo=0, where=w)
        check_number("slot_reach", slot_reach, lo=0, where=w)
        check_count("stall_steps", stall_steps, 1, where=w)
        check_count("hold_steps", hold_steps, 1, where=w)
        self.scripted = scripted
        self.stall_distance = float(stall_distance)
        self.stall_steps = int(stall_steps)
        self._recent: deque[np.ndarray] = deque(maxlen=self.stall_steps)
        self.hold_steps = int(hold_steps)
        self.slot_reach = float(slot_reach)
        self._predict: Callable[[np.ndarray], np.ndarray] | None = None
        self._actor: Callable[[np.ndarray], np.ndarray] | None = None
        self._slot = ""
        self._slot_z: dict[str, float] = {}
        self._slot_x = 0.0
        self._wall_x = 0.0
        self._clearance = 0.0
        self._countdown = 0
        self.interventions = 0

    def bind(self, session) -> None:
        """Give the supervisor the session's predictor and the slots' positions."""
        self._predict = session.predict_from
        self._actor = lambda s: session.learner.act(s)
        geometry = session.task.geometry
        self._slot_z = dict(geometry.slot_z)
        self._wall_x = float(geometry.wall_x)
        # Largest tip height error that still enters the opening (with 0.5 mm to spare).
        self._clearance = min(geometry.slot_half_height.values()) - geometry.peg_half_width - 0.0005
        # The tip leads the gripper by half the peg; "near the board" in gripper x.
        self._slot_x = geometry.wall_x - geometry.peg_half_length

    def reset(self, slot: str) -> None:
        self.scripted.reset(slot)
        self._slot = slot
        self._countdown = 0
        self._recent.clear()

    def needs_help(self, observation, a_scripted: np.ndarray) -> bool:
        """Would the actor, left alone, go wrong from here?"""
        if self._predict is None or self._actor is None:
            return True
        path = self._predict(observation.s)
        end = path[-1]
        moved = float(np.hypot(*(end - observation.gripper_xz)))
        if (self._actor(observation.s)[2] >= 0.5) != (a_scripted[2] >= 0.5):
            return True
        wants_to_move = float(np.hypot(a_scripted[0], a_scripted[1])) > 1e-3
        if moved < self.stall_distance and wants_to_move:
            return True
        if len(self._recent) == self.stall_steps and wants_to_move:
            if float(np.hypot(*(observation.gripper_xz - self._recent[0]))) < self.stall_distance:
                return True
        if observation.held and end[0] > self._slot_x - 0.1:
            # Where the peg's tip would be: the gripper's path plus the tip's offset
            # in the hand (the peg sags a little).
            sag = float(observation.peg_tip[2] - observation.gripper_xz[1])
            tip_z = path[:, 1] + sag
            nearest = min(self._slot_z, key=lambda n: abs(self._slot_z[n] - tip_z[-1]))
            if nearest != self._slot and abs(self._slot_z[nearest] - tip_z[-1]) < self.slot_reach:
                return True
            # About to reach the board's face off the target slot's opening: it
            # would hit the wall (and the peg slip in the hand).
            reach = path[:, 0] + float(observation.peg_tip[0] - observation.gripper_xz[0])
            at_face = reach >= self._wall_x - 0.003
            if at_face.any():
                i = int(np.argmax(at_face))
                if abs(tip_z[i] - self._slot_z[self._slot]) > self._clearance:
                    return True
        return False

    def act(self, observation: Observation) -> np.ndarray | None:
        """The scripted action while intervening, else None (the actor drives)."""
        a = self.scripted.act(observation)
        self._recent.append(np.array(observation.gripper_xz, dtype=float))
        if self._countdown > 0:
            self._countdown -= 1
            return a
        if self.needs_help(observation, a):
            self.interventions += 1
            self._countdown = self.hold_steps - 1
            return a
        return None


# -- mouse -------------------------------------------------------------------------------

class MouseSupervisor:
    """A person's mouse and keyboard as a supervisor: a thread-safe latest-value inbox.

    The web app writes it from its callbacks; the session's control step reads
    it through :meth:`act`. The person supervises while

    * a drag is in progress and fresh: the gripper is steered toward the drag
      target with a proportional law and the controller's speed limit;
    * a movement key was pressed within ``key_hold``: the gripper moves in that
      direction at ``key_speed``;
    * a grip command (close or open) was given within ``grip_window`` outside a
      drag: the gripper holds still and the fingers change (a takeover: k = 0,
      see :attr:`k_limit`).

    Otherwise :meth:`act` returns None (not supervising) and the session lets
    the actor drive or holds still, by setting.

    The grip is the person's only when the person commands it: a drag or a key
    moves the gripper and keeps the fingers as they are (the observation's
    ``grip``); a close or open command holds until that supervision ends.

    Trials have clean edges: :meth:`reset` (a new trial) ends the drag in
    progress, and updates of that drag are ignored until the next drag starts
    (:meth:`begin_drag`), so a mouse still held when a trial ends does not pull
    the fresh arm. :meth:`wants_to_start` tells a session that waits for the
    person whether the person has acted since.

    Args:
        max_speed: Speed limit of the commanded gripper velocity [m/s].
        workspace: (x_min, x_max, z_min, z_max) the target is clamped to [m].
        gain: Proportional gain from target error to velocity [1/s].
        stale_after: A drag with no update for this long counts as released [s]
            (a browser that vanished mid-drag).
        grip_window: How long a grip command outside a drag supervises [s].
        key_speed: Gripper speed while a movement key is held [m/s].
        key_hold: A movement key supervises for this long after each press or
            auto-repeat [s].
        clock: Monotonic clock [s]; injectable for tests.
    """

    def __init__(
        self,
        *,
        max_speed: float,
        workspace: tuple[float, float, float, float],
        gain: float = 4.0,
        stale_after: float = 0.5,
        grip_window: float = 0.5,
        key_speed: float = 0.1,
        key_hold: float = 0.6,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (np.isfinite(max_speed) and max_speed > 0):
            raise ConfigError(f"max_speed must be a positive number [m/s], got {max_speed!r}")
        ws = tuple(workspace)
        if len(ws) != 4 or not all(np.isfinite(v) for v in ws) or not (ws[0] < ws[1] and ws[2] < ws[3]):
            raise ConfigError(f"mouse supervisor: workspace must be (x_min, x_max, z_min, z_max), got {workspace!r}")
        for name, v in (("gain", gain), ("stale_after", stale_after), ("grip_window", grip_window),
                        ("key_speed", key_speed), ("key_hold", key_hold)):
            check_number(name, v, positive=True, where="mouse supervisor: ")
        self._max_speed = float(max_speed)
        self._workspace = tuple(float(v) for v in workspace)
        self._gain = float(gain)
        self._stale_after = float(stale_after)
        self.grip_window = float(grip_window)
        self.key_speed = min(float(key_speed), self._max_speed)
        self.key_hold = float(key_hold)
        self._clock = clock
        self._lock = threading.Lock()
        self._target: np.ndarray | None = None
        self._dragging = False
        self._last_update = -np.inf
        self._client: int | None = None
        self._grip: float | None = None  # the person's grip command in force, or None: keep the fingers
        self._grip_until = -np.inf
        self._key_v = np.zeros(2)
        self._key_until = -np.inf
        self._acted = False
        self._press = False
        self.rejected = 0  # count of ignored bad inputs, for the status panel

    # -- writers (any thread) ------------------------------------------------
    def begin_drag(self, client_id: int | None = None) -> None:
        """A drag started (phase ``"start"``): the person supervises from the next target on."""
        with self._lock:
            now = self._clock()
            self._dragging = True
            self._client = client_id
            self._target = None
            self._last_update = now
            self._acted = True
            if now >= self._grip_until:
                self._grip = None  # a new drag keeps the fingers as they are

    def set_target(self, xz: ArrayLike, *, client_id: int | None = None) -> None:
        """A new drag target [m] of the drag in progress; NaN/inf are ignored and logged,
        far targets clamped, and a target outside a drag (one begun before a new trial
        released it) ignored."""
        try:
            p = np.asarray(xz, dtype=float).reshape(-1)[:2]
        except (TypeError, ValueError):
            p = np.array([np.nan, np.nan])
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            with self._lock:
                self.rejected += 1
            _log.warning("mouse target ignored: not two finite numbers: %r", xz)
            return
        x0, x1, z0, z1 = self._workspace
        clamped = np.array([min(max(p[0], x0), x1), min(max(p[1], z0), z1)])
        with self._lock:
            if not self._dragging or (client_id is not None and self._client not in (None, client_id)):
                return
            self._target = clamped
            self._last_update = self._clock()

    def end_drag(self, client_id: int | None = None) -> None:
        """The drag ended (phase ``"end"``, blur or a disconnect)."""
        with self._lock:
            if client_id is None or self._client in (None, client_id):
                self._dragging = False

    def set_grip(self, closed: bool) -> None:
        """A grip command: True closes the fingers, False opens them.

        It holds for the rest of the drag or key movement in progress; outside
        them it is a momentary supervision of its own: for ``grip_window`` seconds
        the gripper holds where it is with the new grip (a takeover, k = 0), so the
        actor learns where to close and open.
        """
        with self._lock:
            self._grip = 1.0 if closed else 0.0
            self._grip_until = self._clock() + self.grip_window
            self._acted = True

    def close_grip(self) -> None:
        """Close the fingers (the G key)."""
        self.set_grip(True)

    def open_grip(self) -> None:
        """Open the fingers (the H key)."""
        self.set_grip(False)

    def key_move(self, dx: float, dz: float) -> None:
        """A movement key: move in direction (dx, dz) at ``key_speed`` for ``key_hold``.

        A held key's auto-repeat calls this again and again, so holding moves on.
        """
        n = float(np.hypot(dx, dz))
        if not np.isfinite(n) or n == 0.0:
            with self._lock:
                self.rejected += 1
            return
        with self._lock:
            now = self._clock()
            if now >= self._key_until and not self._dragging and now >= self._grip_until:
                self._grip = None  # a new key movement keeps the fingers as they are
            self._key_v = np.array([dx, dz]) * (self.key_speed / n)
            self._key_until = now + self.key_hold
            self._acted = True

    # -- readers -------------------------------------------------------------
    @property
    def active(self) -> bool:
        """The person supervises now: a fresh drag, a movement key or a grip command."""
        with self._lock:
            now = self._clock()
            return self._dragging_locked(now) or now < self._key_until or now < self._grip_until

    def _dragging_locked(self, now: float) -> bool:
        return self._dragging and (now - self._last_update) <= self._stale_after

    @property
    def dragging(self) -> bool:
        """A drag is in progress (and fresh)."""
        with self._lock:
            return self._dragging_locked(self._clock())

    @property
    def keys(self) -> bool:
        """A movement key supervises now."""
        with self._lock:
            return self._clock() < self._key_until

    @property
    def target(self) -> np.ndarray | None:
        """The drag's last accepted target (2,) [m], workspace-clamped, or None."""
        with self._lock:
            return None if self._target is None else self._target.copy()

    @property
    def grip(self) -> bool | None:
        """The person's grip command in force (True = closed), or None: the fingers stay as they are."""
        with self._lock:
            return None if self._grip is None else self._grip >= 0.5

    def wants_to_start(self) -> bool:
        """The person has acted (drag, key or grip) since the trial began."""
        with self._lock:
            return self._acted

    def reset(self, slot: str | None = None) -> None:
        """A new trial: the drag in progress is released (its later updates are ignored
        until the next drag starts), movement keys and grip commands end, and the
        person has not acted in it yet."""
        with self._lock:
            self._dragging = False
            self._target = None
            self._grip = None
            self._grip_until = -np.inf
            self._key_until = -np.inf
            self._acted = False

    @property
    def k_limit(self) -> float | None:
        """0.0 while the last :meth:`act` was a grip command outside a drag or key movement, else None.

        A grip command is a takeover: the person asks for the fingers to close (or
        open) here and now, which a blend at k > 0 would not do (at k = 0.8 the grip
        command reaches 0.2 of the way and the fingers stay open). The session caps
        that step's k at this value, as the intermittent supervisor's interventions
        use k = 0 (section 2: the supervisor "can set k = 0 whenever it loses
        confidence").
        """
        with self._lock:
            return 0.0 if self._press else None

    def act(self, observation: Observation) -> np.ndarray | None:
        """aS toward the drag target or along the key (speed-limited), or None when not supervising."""
        with self._lock:
            self._press = False
            now = self._clock()
            dragging = self._dragging_locked(now) and self._target is not None
            keys = now < self._key_until
            if not (dragging or keys or now < self._grip_until):
                self._grip = None  # supervision ended: the next one keeps the fingers as they are
                return None
            grip = self._grip
            if grip is None:  # keep the fingers as they are
                grip = 1.0 if getattr(observation, "grip", 0.0) >= 0.5 else 0.0
            if not (dragging or keys):
                self._press = True
                return np.array([0.0, 0.0, grip])  # a grip command: hold here
            if dragging:
                target = self._target.copy()
            else:
                v = self._key_v.copy()
        if dragging:
            v = self._gain * (target - np.asarray(observation.gripper_xz, dtype=float))
        speed = float(np.hypot(v[0], v[1]))
        if speed > self._max_speed:
            v *= self._max_speed / speed
        return np.array([v[0], v[1], grip])


# -- replayed ------------------------------------------------------------------------------

class ReplayedSupervisor:
    """A recorded session's supervisor, fed to a fresh session step by step.

    Trial i of the new session gets the aS of the i-th recorded trial that was
    recorded from its start (a trial the recording joined mid-way is skipped),
    step by step within the trial: the recorded action, or None where the
    supervisor was inactive. Past the end of a recorded trial (the new actor
    is slower) and after the last recorded trial it returns None, so the actor
    drives alone.

    Bound to a session (:meth:`Session.set_supervisor` calls :meth:`bind`), it
    also replays what the person did besides steering: the runtime settings in
    force (k slider or schedule, learning, exploration, autonomy when released)
    and their changes at the recorded steps, the target slot of each next
    trial, and a trial ended by hand ("reset"). With the recording's seed and a
    recording that started with a fresh learner, the new session repeats the
    recorded one bit for bit: a person's browser session becomes a headless
    regression test.

    Args:
        trials: Per trial, the recorded aS of every step, (3,) arrays or None.
        slots: The recorded target slot of each trial.
        changes: Per trial, per step, the settings changed just before it
            (``(name, value)`` pairs, see :attr:`teleop.replay.RecordedStep.changes`).
        initial_settings: Settings in force when the first replayed trial started.
        resets: Per trial, whether it was ended by hand ("reset").
        metadata: The recording's metadata, to warn about a session that differs.
        source: Where the actions came from, for messages.
    """

    def __init__(
        self,
        trials: list[list[np.ndarray | None]],
        slots: list[str | None] | None = None,
        *,
        changes: list[list[tuple]] | None = None,
        initial_settings: dict | None = None,
        resets: list[bool] | None = None,
        metadata: dict | None = None,
        source: str = "recording",
        ks: list[list[float]] | None = None,
    ) -> None:
        self.trials = trials
        self.ks = ks
        """Per trial, per step, the recorded k (None: not known); see :attr:`k_override`."""
        self.k_limit: float | None = None
        """0.0 at a step whose recorded k was 0 while supervising (a takeover, such as a
        grip press, whatever the settings said), else None: the session then computes
        k from its settings as the recording did."""
        self.slots = slots if slots is not None else [None] * len(trials)
        self.changes = changes if changes is not None else [[()] * len(t) for t in trials]
        self.initial_settings = dict(initial_settings or {})
        self.resets = resets if resets is not None else [False] * len(trials)
        self.metadata = metadata or {}
        self.source = source
        self._session = None
        self._trial = -1
        self._step = 0

    @classmethod
    def from_file(cls, path: str | Path) -> ReplayedSupervisor:
        """Reads the supervisor actions and settings of a recording.

        Raises:
            RecordingError: The file is not a usable recording (one line).
        """
        from teleop.replay import load

        rs = load(path, check=False)  # supervisor actions fit any model; the session checks its own
        settings = dict(rs.metadata.get("settings") or {})
        if "k_slider" in settings:
            settings["k"] = settings.pop("k_slider")
        by_trial: dict[int, list[np.ndarray | None]] = {}
        changes: dict[int, list[tuple]] = {}
        slots: dict[int, str | None] = {}
        ks: dict[int, list[float]] = {}
        for st in rs.steps:
            if st.trial not in rs.trial_starts:
                settings.update(st.changes)  # joined mid-trial: skipped, its settings carry on
                continue
            by_trial.setdefault(st.trial, []).append(st.a_super)
            ks.setdefault(st.trial, []).append(st.k)
            changes.setdefault(st.trial, []).append(st.changes)
            slots.setdefault(st.trial, st.slot)
        order = sorted(by_trial)
        if not order:
            raise RecordingError(f"{str(path)!r} holds no recorded trial to replay as a supervisor"
                                 + (" (cut off before its first flush)" if rs.recording.truncated else ""))
        if rs.recording.truncated:
            _log.warning("replayed supervisor from %s: the file was cut off (crash or partial copy); "
                         "its last trial ends where the recording does", path)
        resets = [rs.trial_ends.get(t, {}).get("outcome") == "reset" for t in order]
        return cls([by_trial[t] for t in order], [slots[t] for t in order],
                   changes=[changes[t] for t in order], initial_settings=settings, resets=resets,
                   metadata=rs.metadata, source=str(path), ks=[ks[t] for t in order])

    @property
    def trial_index(self) -> int:
        """Index of the recorded trial being replayed (-1 before the first reset)."""
        return self._trial

    def bind(self, session) -> None:
        """Apply the recorded settings to ``session``; warn where it differs from the recorded one."""
        self._session = session
        self._apply(self.initial_settings.items())
        recorded = (self.metadata.get("parameters") or {}).get("session") or {}
        if "seed" in recorded and recorded["seed"] != session.config.seed:
            _log.warning("replayed supervisor from %s: recorded seed %r, this session has %r "
                         "(other peg positions and exploration)", self.source, recorded["seed"],
                         session.config.seed)
        if self.slots and self.slots[0] not in (None, session.task.slot):
            _log.warning("replayed supervisor from %s: first trial recorded for slot %r, this session "
                         "starts with %r (pass --slot %s)", self.source, self.slots[0], session.task.slot,
                         self.slots[0])

    def _apply(self, changes) -> None:
        s = self._session
        if s is None:
            return
        for name, value in changes:
            if name == "k_mode":
                s.set_k_mode(value)
            elif name == "k":
                s.set_k(value)
            elif name == "learning":
                s.set_learning(value)
            elif name == "exploration":
                s.set_exploration(value)
            elif name == "when_released":
                s.set_when_released(value)
            elif name == "min_weight":
                s.set_min_weight(value)
            elif name == "stochastic_k":
                s.set_stochastic_k(value)
            elif name == "max_time":
                s.set_max_time(value)

    def reset(self, slot: str | None = None) -> None:
        """The next trial: move on to the next recorded one (and queue the slot of the one after)."""
        self._trial += 1
        self._step = 0
        if self._trial < len(self.slots) and slot is not None and self.slots[self._trial] not in (None, slot):
            _log.warning("replayed supervisor: trial %d was recorded for slot %r, now %r",
                         self._trial + 1, self.slots[self._trial], slot)
        nxt = self._trial + 1
        if self._session is not None and nxt < len(self.slots) and self.slots[nxt] is not None:
            self._session.set_slot(self.slots[nxt])

    def act(self, observation: Observation) -> np.ndarray | None:
        """The recorded aS of this step in this trial (a copy), or None.

        Called inside the control step before k, exploration and learning are
        read, so settings changed at this recorded step take effect in it.
        """
        self.k_limit = None
        if not 0 <= self._trial < len(self.trials):
            return None
        actions = self.trials[self._trial]
        i = self._step
        self._step += 1
        if i >= len(actions):
            return None
        self._apply(self.changes[self._trial][i])
        if i == len(actions) - 1 and self.resets[self._trial] and self._session is not None:
            self._session.reset_trial()  # ended by hand after this step, as recorded
        a = actions[i]
        if a is not None and self.ks is not None and self.ks[self._trial][i] == 0.0:
            self.k_limit = 0.0  # equal to the settings' k where that was 0 too: exact either way
        return None if a is None else a.copy()
