"""The scripted supervisor of the peg task: a deliberately sub-optimal waypoint controller.

It moves along one axis at a time, at half the controller's top speed, so the
learner has something to improve on, as the ship's steer-to-origin supervisor
of section 3.1 does. Its decision is a pure function of the observation
(:func:`waypoint_action`), so it can take over mid-trial from whatever state
the actor left.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from teleop.errors import ConfigError, check_number
from teleop.sim import SimConfig
from teleop.supervisors.base import Supervisor
from teleop.tasks.peg import Observation, PegGeometry, check_slot

__all__ = ["PHASES", "ScriptedConfig", "ScriptedSupervisor", "waypoint_action"]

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
    push_speed: float = 0.05
    """Least speed of the push into the slot [m/s]: the peg is pushed home and let go, not eased
    in, so that an actor's blurred copy of the push does not come to rest short of the letting go
    (0: the proportional approach alone)."""
    retract_aligns: bool = True
    """Backing off a peg too high or low for the opening also corrects its height, so that an
    actor which arrives misaligned is shown the height as well (False: back off along x only)."""
    hands_off_place: bool = True
    """Putting a slipped peg back on its stand is done alone (k = 0) and not learnt from: the
    actor's state does not show the grip that makes it needed, and the way back runs over its
    way to the board (False: blended and learnt from as any other action)."""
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
        check_number("push_speed", self.push_speed, lo=0)
        if not (self.tolerance > 0 and self.align_tolerance > 0):
            raise ConfigError(
                f"tolerances must be positive [m], got {self.tolerance!r}, {self.align_tolerance!r}"
            )


PAPER_SCRIPTED = ScriptedConfig(push_speed=0.0, retract_aligns=False, hands_off_place=False)
"""The scripted supervisor as it was before the changes of docs/scheduler.md part 3
(``teleop run --paper``): it eases the peg in, backs off along x only, and puts a slipped
peg back blended with the actor and learnt from."""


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

    def push(err: float) -> float:  # into the slot: proportional, but never slower than push_speed
        return min(max(gain * err, config.push_speed), speed)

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
            return "insert", (push(config.insert_depth - depth), p(dz), 1.0)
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
            return "insert", (push(config.insert_depth - depth), p(dz), 1.0)
        return "retract", (p(-config.standoff - depth), p(dz) if config.retract_aligns else 0.0, 1.0)
    near_stand = abs(gx - geometry.rest[0]) < geometry.peg_half_length + 0.02
    if near_stand and gz < lift_z - 3 * tol:  # 3 tol: no relapse when the load sags
        return "lift", (0.0, p(lift_z - gz), 1.0)
    if -config.standoff - depth > tol:
        return "transport", (p(-config.standoff - depth), 0.0, 1.0)
    if abs(dz) > config.align_tolerance:
        return "align", (0.0, p(dz), 1.0)
    return "insert", (push(config.insert_depth - depth), p(dz), 1.0)


class ScriptedSupervisor(Supervisor):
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
        self._paused = False  # learning is off because of a putting-back
        self._session: Any = None

    def reset(self, slot: str | None = None) -> None:
        """Starts a trial aimed at ``slot`` (None: follow the observation's slot)."""
        self.slot = check_slot(slot) if slot is not None else None
        self.phase = PHASES[0]

    def act(self, observation: Observation) -> np.ndarray:
        """The waypoint action (3,) = [vx, vz, grip] for this observation."""
        self.phase, action = waypoint_action(observation, self.geometry, self.sim_config, self.config, self.slot)
        if self.config.hands_off_place:
            self.k_limit = 0.0 if self.phase == "place" else None
        return action

    def bind(self, session: Any) -> None:
        """Remembers ``session``, whose observation :meth:`settings_change` reads."""
        self._session = session

    def settings_change(self) -> dict[str, Any] | None:
        """Learning off for a step in which it will put a slipped peg back, on again after
        (``ScriptedConfig.hands_off_place``); asked before the step, so the phase is the one
        :meth:`act` is about to find. As settings changes they are recorded and replayed."""
        if not self.config.hands_off_place or self._session is None:
            return None
        phase, _ = waypoint_action(self._session.task.observe(), self.geometry, self.sim_config, self.config,
                                   self.slot)
        placing = phase == "place"
        if placing and not self._paused and self._session.settings.learning:
            self._paused = True
            return {"learning": False}
        if self._paused and not placing:
            self._paused = False
            return {"learning": True}  # only where it turned learning off itself
        return None
