"""Peg insertion (section 3.2, Figure 4): grasp the peg, carry it, push it into the target slot.

A trial starts at keyframe ``home`` with the peg on its stand. The learner sees
only s = (x, z, held): the gripper's position in the plane [m] and whether the
peg is held (it touches both finger pads). The target slot is hidden from it
("the target slot is hidden state for the actor"); the supervisor is told.

Reward is -1 per control step; a failure (``dropped``, ``wrong_slot``,
``unstable``) is charged the rest of the time limit as well, so every failed
trial returns -(the limit in steps) and failing early is never cheaper than
going on. A ``timeout`` is not terminal for the critic: time is not in the
learner's state, so it bootstraps from V(s'). A trial ends with one of :data:`OUTCOMES`:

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

import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Literal

import mujoco
import numpy as np

from teleop.errors import ConfigError, ModelError, check_count, check_number
from teleop.gain import HistogramConfig, StallConfig, StallCut, TrustConfig
from teleop.learner import LearnerConfig, SupervisedActorCritic
from teleop.session import Session, SessionConfig
from teleop.sim import ArmSim, SimConfig, predict
from teleop.tasks.base import Task, Transition
from teleop.tiles import TileCoder

__all__ = [
    "FAILURES",
    "OUTCOMES",
    "PEG_LEARNER",
    "PegSetup",
    "SLOTS",
    "Observation",
    "Outcome",
    "PegConfig",
    "PegGeometry",
    "PegTask",
    "check_slot",
    "make_learner",
    "peg_session",
]

SLOTS: tuple[str, ...] = ("upper", "middle", "lower")
"""Names of the board's slots, top to bottom."""

Outcome = Literal["success", "wrong_slot", "dropped", "timeout", "unstable"]
OUTCOMES: tuple[str, ...] = ("success", "wrong_slot", "dropped", "timeout", "unstable")
"""Every way a trial can end."""
FAILURES: tuple[str, ...] = ("dropped", "wrong_slot", "unstable")
"""Outcomes charged the rest of the time limit."""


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


class PegTask(Task):
    """One peg-insertion trial after another on an :class:`ArmSim`.

    Attributes:
        sim: The simulated world.
        config: Task parameters.
        geometry: Slot, board and stand positions read from the model.
        slot: The current target slot.
        peg_offset: The current trial's shift of the peg's start along x [m].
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
        self._next_limit: float | None = None
        speed = sim.config.max_speed
        self.action_low = np.array([-speed, -speed, 0.0])
        self.action_high = np.array([speed, speed, 1.0])
        self.targets = SLOTS
        self.reset()

    @property
    def target(self) -> str:
        return self.slot

    def set_target(self, target: str) -> None:
        self.slot = check_slot(target)

    @property
    def control_dt(self) -> float:
        return self.sim.config.control_dt

    def parameters(self) -> dict[str, Any]:
        return {"sim": asdict(self.sim.config), "task": asdict(self.config)}

    @property
    def time_limit(self) -> float:
        return self.config.max_time

    def set_time_limit(self, seconds: float) -> None:
        """The time limit from the next reset on [s] (``PegConfig.max_time``)."""
        check_number("max_time", seconds, positive=True)
        self._next_limit = float(seconds)

    def reset(self, rng: np.random.Generator | None = None, *, target: str | None = None,
              peg_offset: float | None = None) -> Observation:
        """Starts a trial: keyframe ``home``, peg on its stand (jittered by the rng).

        Args:
            rng: Draws the peg's start jitter from now on; None keeps the task's.
            target: New target slot; None keeps the current one.
            peg_offset: This trial's shift of the peg along x [m] instead of a draw
                (a recorded trial's start, :attr:`peg_offset`); within ``peg_jitter``.

        Returns:
            The first observation.
        """
        if rng is not None:
            self.rng = rng
        if target is not None:
            self.slot = check_slot(target)
        if self._next_limit is not None:
            self.config = replace(self.config, max_time=self._next_limit)
            self._next_limit = None
        dx = 0.0
        if peg_offset is not None:
            check_number("peg_offset", peg_offset, lo=-self.config.peg_jitter, hi=self.config.peg_jitter)
            dx = float(peg_offset)
        elif self.rng is not None and self.config.peg_jitter > 0:
            dx = float(self.rng.uniform(-self.config.peg_jitter, self.config.peg_jitter))
        self.peg_offset = dx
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

    def step(self, action: np.ndarray) -> Transition:
        """Applies one action for one control period and judges the result.

        Args:
            action: (3,) = [vx [m/s], vz [m/s], grip in [0, 1]].

        Returns:
            The observation, the reward (-1, and for a failure the rest of the time
            limit), the outcome (one of :data:`OUTCOMES` when the trial ended, else
            None) and whether it is terminal (all but ``timeout``). After
            ``unstable`` the world has already been reset and the observation is
            the reset one.
        """
        info = self.sim.step(action)
        self._steps += 1
        steps, limit = self._steps, round(self.config.max_time / self.sim.config.control_dt)
        if info.unstable:
            self.unstable_reason = info.reason
            self.reset()
            obs, outcome = self.observe(), "unstable"
        else:
            obs = self.observe()
            outcome = self._judge(obs)
        reward = -1.0
        if outcome in FAILURES:
            reward -= max(limit - steps, 0)
        return Transition(obs, reward, outcome, outcome is not None and outcome != "timeout")

    def express(self, a_super: np.ndarray, a_actor: np.ndarray) -> np.ndarray:
        return a_super

    def command_speed(self, action: np.ndarray) -> float:
        """The gripper speed an action asks for [m/s]."""
        return math.hypot(float(action[0]), float(action[1]))

    def predict(self, policy: Callable[[np.ndarray], np.ndarray], s: np.ndarray, horizon: int) -> np.ndarray:
        """The kinematic predictor (:func:`teleop.sim.predict`): gripper positions (horizon, 2) [m]."""
        return predict(policy, s, self.sim.config, horizon)

    def waiting_for_release(self, observation: Observation) -> bool:
        return self.awaiting_release(observation)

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


# -- the peg world assembled: task, learner, gain and session -------------------------------

PEG_LEARNER = LearnerConfig(sigma=(0.005, 0.005, 0.02), td_scale=0.05, critic_init=-150.0, actor_init=(0.0, 0.0, 0.0))
"""Figure 2's parameters for the peg (section 3's alpha, beta, lambda; the rest this task's):
exploration std of (vx [m/s], vz [m/s], grip) small, because the slots leave only 3 mm of
clearance and an actor at k = 1 must still insert the peg; footnote 3's scale for delta in
control steps; V(s) starts near minus the scripted supervisor's time in steps, as the
ship's critic starts at -1000 near its supervisor's -1111 (an optimistic 0 makes unvisited
states look better than the demonstrated path). The action bounds come from the controller."""


@dataclass(frozen=True)
class PegSetup:
    """How the peg world's learner and gain are built."""

    learner: LearnerConfig = PEG_LEARNER
    """Figure 2's parameters (action bounds, if not given, from the controller's speed limit)."""
    tile_width: float = 0.03
    """CMAC tile width along x and z for actor and critic [m]; ``held`` has its own tile."""
    n_tilings: int = 25
    """Tilings per CMAC (section 3)."""
    histogram: HistogramConfig = HistogramConfig(increment=0.002)
    """The visitation histogram: the ship's 0.0008 would need ~52 trials to hand over control."""
    stall: StallConfig = StallConfig()
    """Beyond the paper: the supervisor takes over where the actor stalls (off by default)."""
    trust: TrustConfig | None = None
    """Beyond the paper: k = max(histogram k, earned trust) (``teleop run --k trust``,
    :class:`teleop.gain.TrustGain`); None = the paper's histogram alone."""

    def __post_init__(self) -> None:
        check_number("tile_width_xz", self.tile_width, positive=True)
        check_count("n_tilings", self.n_tilings, 1)
        if len(self.learner.sigma) != 3:
            raise ConfigError(f"sigma must be three non-negative numbers, got {self.learner.sigma!r}")


def make_learner(setup: PegSetup, sim_config: SimConfig, rng: np.random.Generator) -> SupervisedActorCritic:
    """The peg's actor and critic: CMACs over (x, z, held).

    ``held`` is coded with a tile width of 1 on [0, 1], so held and not-held
    states never share a tile: carrying the peg is a different skill.
    """
    x0, x1, z0, z1 = sim_config.workspace
    w = setup.tile_width
    tiles = TileCoder(low=(x0, z0, 0.0), high=(x1, z1, 1.0), widths=(w, w, 1.0), n_tilings=setup.n_tilings)
    v = sim_config.max_speed
    config = setup.learner
    if config.action_low is None and config.action_high is None:
        config = replace(config, action_low=(-v, -v, 0.0), action_high=(v, v, 1.0))
    return SupervisedActorCritic(tiles, tiles, config, rng)


def peg_session(config: SessionConfig = SessionConfig(), setup: PegSetup = PegSetup(), *,
                supervisor: Any = None, learner: SupervisedActorCritic | None = None,
                model_path: str | Path | None = None, sim_config: SimConfig | None = None,
                task_config: PegConfig | None = None, visual: bool = True, observers: tuple[Any, ...] = ()) -> Session:
    """A session on the peg task.

    Args:
        config: The session's settings and seed.
        setup: How the learner and the gain are built.
        supervisor: Who supervises, or None for the actor alone.
        learner: An existing learner to continue with; a fresh one otherwise.
        model_path: An MJCF scene other than the built-in one.
        sim_config: Controller settings.
        task_config: Trial rules (time limit, success and failure tests).
        visual: False compiles the model without what only draws (``teleop.sim.load_model``):
            the same physics bit for bit, a little faster, for sessions nobody watches.
        observers: Hear of every trial and step.
    """
    seeds = np.random.SeedSequence(config.seed).spawn(3)  # target draws (the session's), task, learner
    sim = ArmSim(model_path, sim_config or SimConfig(), visual=visual)
    first = config.slot if config.slot in SLOTS else SLOTS[0]  # the session draws a random first slot
    task = PegTask(sim, first, task_config or PegConfig(), rng=np.random.default_rng(seeds[1]))
    if learner is None:
        learner = make_learner(setup, sim.config, np.random.default_rng(seeds[2]))
    gain: Any = setup.histogram.build(learner.critic_tiles)
    if setup.trust is not None:
        gain = setup.trust.build(gain)
    extra = [StallCut(gain, setup.stall, sim.config.control_dt)] if setup.stall.cut > 0 else []
    return Session(task, learner, gain, config, supervisor=supervisor, observers=(*extra, *observers),
                   parameters={"setup": asdict(setup)})


_OLD_LEARNER_FIELDS = ("alpha", "beta", "gamma", "lam", "sigma", "td_scale", "rule", "critic_init", "actor_delta_clip")
_OLD_SETUP_FIELDS = {"tile_width_xz": "tile_width", "n_tilings": "n_tilings"}
_OLD_HISTOGRAM_FIELDS = {"histogram_increment": "increment", "histogram_decay": "decay",
                         "histogram_failure_cut": "failure_cut"}
_OLD_STALL_FIELDS = {"stall_cut": "cut", "stall_window": "window", "stall_distance": "distance", "stall_k": "k_min"}


def recorded_configs(parameters: dict[str, Any]) -> tuple[dict[str, Any], PegSetup]:
    """A recorded session's ``SessionConfig`` fields and :class:`PegSetup`, from the ``parameters``
    of its results or recording (this version's, or the flat layout of earlier versions).

    Raises:
        ConfigError: A recorded value this version refuses.
    """
    from dataclasses import fields as dc_fields

    def tup(v: Any) -> Any:
        return tuple(v) if isinstance(v, list) else v

    session = dict(parameters.get("session") or {})
    known = {f.name for f in dc_fields(SessionConfig)}
    if "setup" in parameters:  # this version: nested
        st = dict(parameters["setup"])
        learner = LearnerConfig(**{k: tup(v) for k, v in (parameters.get("learner") or st["learner"]).items()})
        setup = PegSetup(learner=learner, tile_width=st.get("tile_width", 0.03), n_tilings=st.get("n_tilings", 25),
                         histogram=HistogramConfig(**st.get("histogram", {})), stall=StallConfig(**st.get("stall", {})),
                         trust=TrustConfig(**st["trust"]) if st.get("trust") is not None else None)
    else:  # earlier versions: every parameter in the session's flat dict
        lc = {k: tup(session[k]) for k in _OLD_LEARNER_FIELDS if k in session}
        setup = PegSetup(
            learner=replace(PEG_LEARNER, **lc),
            **{new: session[old] for old, new in _OLD_SETUP_FIELDS.items() if old in session},
            histogram=HistogramConfig(increment=session.get("histogram_increment", 0.002),
                                      **{new: session[old] for old, new in _OLD_HISTOGRAM_FIELDS.items()
                                         if old in session and old != "histogram_increment"}),
            stall=StallConfig(**{new: session[old] for old, new in _OLD_STALL_FIELDS.items() if old in session}),
        )
    return {k: tup(v) for k, v in session.items() if k in known}, setup
