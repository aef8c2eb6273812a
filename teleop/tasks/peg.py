"""Peg insertion (section 3.2, Figure 4): grasp the peg, carry it, push it into the target slot.

A trial starts at keyframe ``home`` with the peg on its stand. The learner sees
only s = (x, z, held): the gripper's position in the plane [m] and whether the
peg is held (it touches both finger pads). The target slot is hidden from it
("the target slot is hidden state for the actor"); the supervisor is told.

Reward is -1 per control step. A trial ends with one of :data:`OUTCOMES`:

- ``success``: the peg's tip is at least ``success_depth`` past the board's
  front face inside the target slot's opening, and (with ``require_release``,
  the default) the fingers have let go of it: it no longer touches both pads,
  or the pads are open at least ``release_gap`` wider than the peg.
- ``wrong_slot``: the tip is ``wrong_depth`` past the front face in another slot.
- ``dropped``: the peg's centre fell below ``drop_height``, or the peg has been
  neither held, nor on its stand, nor in a slot for ``lost_steps`` control steps.
- ``timeout``: ``max_time`` of simulated time passed.
- ``unstable``: the physics blew up (see :meth:`ArmSim.step`); the world is reset.

Randomness: the physics and the controller are deterministic. A seed changes
one thing, the peg's start position along x on its stand, uniform within
+-``peg_jitter`` (2 mm), drawn from the task's ``np.random.Generator``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import mujoco
import numpy as np

from teleop.errors import ConfigError, ModelError, check_count, check_number
from teleop.sim import ArmSim

__all__ = [
    "OUTCOMES",
    "SLOTS",
    "Observation",
    "Outcome",
    "PegConfig",
    "PegGeometry",
    "PegTask",
    "check_slot",
]

SLOTS: tuple[str, ...] = ("upper", "middle", "lower")
"""Names of the board's slots, top to bottom."""

Outcome = Literal["success", "wrong_slot", "dropped", "timeout", "unstable"]
OUTCOMES: tuple[str, ...] = ("success", "wrong_slot", "dropped", "timeout", "unstable")
"""Every way a trial can end."""


def check_slot(slot: str) -> str:
    """Returns ``slot`` if it names a slot, else raises ConfigError listing the valid ones."""
    if slot not in SLOTS:
        raise ConfigError(f"unknown slot {slot!r}; valid slots: {', '.join(SLOTS)}")
    return slot


@dataclass(frozen=True)
class PegConfig:
    """Parameters of the peg-insertion task."""

    max_time: float = 30.0
    """Trial length before ``timeout`` [s]."""
    success_depth: float = 0.025
    """Depth of the peg's tip past the board's front face that counts as inserted [m]."""
    wrong_depth: float = 0.01
    """Depth in a slot other than the target that ends the trial as ``wrong_slot`` [m]."""
    require_release: bool = True
    """Success needs the fingers to have let go of the inserted peg (else insertion suffices)."""
    release_gap: float = 0.005
    """Pads open this much wider than the peg count as let go, even if both still touch it [m]."""
    drop_height: float = 0.08
    """A peg centre below this height has fallen [m]."""
    lost_steps: int = 10
    """Control steps the peg may be off its stand, unheld and outside every slot before ``dropped``."""
    stand_box: tuple[float, float, float] = (0.035, 0.02, 0.01)
    """Half-extents (x, y, z) of the box around the rest position where the peg counts as on its stand [m]."""
    peg_jitter: float = 0.002
    """Half-range of the seeded uniform shift of the peg's start x [m]."""

    def __post_init__(self) -> None:
        for name in ("max_time", "success_depth", "wrong_depth"):
            check_number(name, getattr(self, name), positive=True)
        for name in ("release_gap", "drop_height"):
            check_number(name, getattr(self, name), lo=0)
        check_number("peg_jitter", self.peg_jitter, lo=0, hi=0.01)
        check_count("lost_steps", self.lost_steps, 1)
        if not (isinstance(self.stand_box, (tuple, list)) and len(self.stand_box) == 3):
            raise ConfigError(f"stand_box must be 3 positive half-sizes [m], got {self.stand_box!r}")
        for v in self.stand_box:
            check_number("stand_box", v, positive=True)


@dataclass(frozen=True)
class PegGeometry:
    """Where things are, read from the model's named sites and geoms (all in the world frame)."""

    slot_z: dict[str, float]
    """Height of each slot's centre line [m]."""
    slot_half_height: dict[str, float]
    """Half the height of each slot's opening [m]."""
    wall_x: float
    """x of the board's front face, where the slots open [m]."""
    wall_depth: float
    """Thickness of the board, the length of each slot [m]."""
    peg_half_length: float
    """Half the peg's length along its axis [m]."""
    peg_half_width: float
    """Half the peg's square cross-section [m]."""
    rest: tuple[float, float, float]
    """The peg centre's rest position on the stand, (x, y, z) [m]."""

    @classmethod
    def from_sim(cls, sim: ArmSim) -> PegGeometry:
        """Reads the geometry from the model's ``slot_*``/``peg_rest`` sites and board geoms.

        Raises:
            ModelError: A needed site, body or geom is missing.
        """
        m, d = sim.model, sim.data
        mujoco.mj_forward(m, d)

        def site(name: str) -> np.ndarray:
            i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)
            if i < 0:
                raise ModelError(f"model has no site {name!r} (needed by the peg task)")
            return d.site_xpos[i].copy()

        board = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "board")
        if board < 0:
            raise ModelError("model has no body 'board' (needed by the peg task)")
        # The solid pieces of the board that cross the centre plane y = 0 bound the slots.
        spans = []
        for g in range(m.ngeom):
            if m.geom_bodyid[g] != board or m.geom_contype[g] == 0 or m.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX:
                continue
            c, h = d.geom_xpos[g], m.geom_size[g]
            if abs(c[1]) <= h[1]:
                spans.append((c[2] - h[2], c[2] + h[2], 2 * h[0]))
        if not spans:
            raise ModelError("body 'board' has no collision boxes crossing y = 0")
        slot_z, half = {}, {}
        for name in SLOTS:
            z = float(site(f"slot_{name}")[2])
            below = max((top for bottom, top, _ in spans if top <= z), default=z)
            above = min((bottom for bottom, top, _ in spans if bottom >= z), default=z)
            slot_z[name] = z
            half[name] = float(above - below) / 2
        peg = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "peg")
        if peg < 0:
            raise ModelError("model has no geom 'peg'")
        rest = site("peg_rest")
        return cls(
            slot_z=slot_z,
            slot_half_height=half,
            wall_x=float(site("slot_middle")[0]),
            wall_depth=float(spans[0][2]),
            peg_half_length=float(m.geom_size[peg][0]),
            peg_half_width=float(m.geom_size[peg][1]),
            rest=(float(rest[0]), float(rest[1]), float(rest[2])),
        )

    def depth(self, tip_x: float) -> float:
        """How far a peg tip at ``tip_x`` is past the board's front face [m] (negative: in front)."""
        return tip_x - self.wall_x

    def slot_at(self, tip_z: float) -> str | None:
        """The slot whose opening contains height ``tip_z`` [m], or None."""
        for name in SLOTS:
            if abs(tip_z - self.slot_z[name]) < self.slot_half_height[name]:
                return name
        return None

    def heading_slot(self, path_xz: np.ndarray, tip_offset: np.ndarray, *, reach: float = 0.05,
                     near: float = 0.1) -> str | None:
        """The slot a predicted path with a held peg heads for, or None if it is not yet clear.

        The peg's tip keeps its offset from the gripper along the path. Where the
        tip path reaches the board's face, the slot nearest in height there; else,
        once the path ends within ``near`` of the face, the slot nearest the path's
        last tip height if within ``reach`` of it.

        Args:
            path_xz: Predicted gripper positions, (H, 2) [m].
            tip_offset: Peg tip minus gripper position in (x, z) now, (2,) [m].
            reach: Largest height difference that still counts as heading for a slot [m].
            near: How close to the face the path must end to count at all [m].
        """
        p = np.asarray(path_xz, dtype=float).reshape(-1, 2)
        if len(p) == 0 or not np.all(np.isfinite(p)):
            return None
        tip = p + np.asarray(tip_offset, dtype=float)
        at_face = tip[:, 0] >= self.wall_x - 0.003
        if at_face.any():
            z = float(tip[int(np.argmax(at_face)), 1])
        elif tip[-1, 0] >= self.wall_x - near:
            z = float(tip[-1, 1])
        else:
            return None
        nearest = min(SLOTS, key=lambda n: abs(self.slot_z[n] - z))
        return nearest if abs(self.slot_z[nearest] - z) < reach or at_face.any() else None


@dataclass(frozen=True, eq=False)
class Observation:
    """Everything observable after a control step; the learner uses only ``s``."""

    s: np.ndarray
    """Learner state (3,) = (x [m], z [m], held in {0., 1.})."""
    gripper_xz: np.ndarray
    """Gripper position in the plane (2,) [m]."""
    held: bool
    """The peg touches both finger pads."""
    peg_pos: np.ndarray
    """Peg centre (3,) [m]."""
    peg_quat: np.ndarray
    """Peg orientation (4,) quaternion (w, x, y, z)."""
    peg_tip: np.ndarray
    """The peg's leading end, the centre of its +x face (3,) [m]."""
    finger_gap: float
    """Distance between the finger pads [m]: 0.05 open, 0.02 on the peg."""
    slot: str
    """The target slot (hidden from the learner, known to the supervisor)."""
    time: float
    """Time since the trial started [s]."""
    step: int = field(default=0)
    """Control steps since the trial started."""
    grip: float = 0.0
    """The grip in force (1.0 closed, 0.0 open): what a supervisor that does not touch the
    grip keeps (:attr:`teleop.sim.ArmSim.grip`)."""


class PegTask:
    """One peg-insertion trial after another on an :class:`ArmSim`.

    Attributes:
        sim: The simulated world.
        config: Task parameters.
        geometry: Slot, board and stand positions read from the model.
        slot: The current target slot.
        unstable_reason: Why the last ``unstable`` trial ended, or None.
    """

    def __init__(
        self,
        sim: ArmSim,
        slot: str = "middle",
        config: PegConfig = PegConfig(),
        *,
        rng: np.random.Generator | None = None,
    ) -> None:
        """Sets up the task and resets the world.

        Args:
            sim: The world to act in.
            slot: Target slot, one of :data:`SLOTS`.
            config: Task parameters.
            rng: Draws the peg's start jitter at every reset; None starts the peg
                exactly at its rest position.

        Raises:
            ConfigError: ``slot`` is not one of :data:`SLOTS`.
        """
        self.sim = sim
        self.config = config
        self.slot = check_slot(slot)
        self.rng = rng
        self.geometry = PegGeometry.from_sim(sim)
        self.unstable_reason: str | None = None
        self._steps = 0
        self._lost = 0
        self.reset()

    def reset(self, *, slot: str | None = None) -> Observation:
        """Starts a trial: keyframe ``home``, peg on its stand (jittered by the rng).

        Args:
            slot: New target slot; None keeps the current one.

        Returns:
            The first observation.
        """
        if slot is not None:
            self.slot = check_slot(slot)
        dx = 0.0
        if self.rng is not None and self.config.peg_jitter > 0:
            dx = float(self.rng.uniform(-self.config.peg_jitter, self.config.peg_jitter))
        self.sim.reset(peg_offset=(dx, 0.0))
        self._steps = 0
        self._lost = 0
        return self.observe()

    def observe(self) -> Observation:
        """The current observation (no side effects)."""
        sim = self.sim
        xz = sim.gripper_xz()
        held = sim.held()
        pos, quat = sim.peg_pose()
        tip = pos + self.geometry.peg_half_length * sim.peg_axis()
        return Observation(
            s=np.array([*xz.tolist(), 1.0 if held else 0.0]),
            gripper_xz=xz,
            held=held,
            peg_pos=pos,
            peg_quat=quat,
            peg_tip=tip,
            finger_gap=sim.finger_gap(),
            slot=self.slot,
            time=sim.time,
            step=self._steps,
            grip=sim.grip,
        )

    def step(self, action: np.ndarray) -> tuple[Observation, float, str | None]:
        """Applies one action for one control period and judges the result.

        Args:
            action: (3,) = [vx [m/s], vz [m/s], grip in [0, 1]].

        Returns:
            (observation, reward, outcome): reward is -1; outcome is one of
            :data:`OUTCOMES` when the trial ended, else None. After ``unstable``
            the world has already been reset and the observation is the reset one.
        """
        info = self.sim.step(action)
        self._steps += 1
        if info.unstable:
            self.unstable_reason = info.reason
            self.reset()
            return self.observe(), -1.0, "unstable"
        obs = self.observe()
        return obs, -1.0, self._judge(obs)

    def awaiting_release(self, obs: Observation) -> bool:
        """The peg is deep enough in the target slot but still held: letting go ends the
        trial as a success (``require_release``), which a person may not know."""
        if not self.config.require_release:
            return False
        tip_x, _, tip_z = obs.peg_tip.tolist()
        geo = self.geometry
        return (geo.depth(tip_x) >= self.config.success_depth and geo.slot_at(tip_z) == self.slot
                and not self._released(obs))

    def _released(self, obs: Observation) -> bool:
        """The pads no longer both touch the peg, or are open wider than it by ``release_gap``."""
        return not obs.held or obs.finger_gap >= 2 * self.geometry.peg_half_width + self.config.release_gap

    def _judge(self, obs: Observation) -> str | None:
        """The outcome the observation shows, or None while the trial goes on."""
        cfg, geo = self.config, self.geometry
        tip_x, _, tip_z = obs.peg_tip.tolist()
        depth = geo.depth(tip_x)
        in_slot = geo.slot_at(tip_z) if depth > 0 else None
        if in_slot == self.slot and depth >= cfg.success_depth:
            if not cfg.require_release or self._released(obs):
                return "success"
        elif in_slot is not None and in_slot != self.slot and depth >= cfg.wrong_depth:
            return "wrong_slot"
        peg = obs.peg_pos.tolist()
        if peg[2] < cfg.drop_height:
            return "dropped"
        # Three numbers: plain floats (the same comparisons) are cheaper than numpy.
        on_stand = all(abs(p - r) <= b for p, r, b in zip(peg, geo.rest, cfg.stand_box))
        if obs.held or on_stand or in_slot is not None:
            self._lost = 0
        else:
            self._lost += 1
            if self._lost >= cfg.lost_steps:
                return "dropped"
        if obs.time >= cfg.max_time - 1e-9:
            return "timeout"
        return None
