"""The MuJoCo arm: model loading, the Cartesian controller and the kinematic predictor.

Every controller (actor, scripted supervisor, mouse) speaks one action format,
``a = [vx, vz, grip]``: the gripper's velocity in the arm's x-z plane [m/s] and
a grip command in [0, 1] (>= 0.5 closes the fingers). :class:`ArmSim` turns it
into joint targets with damped least squares on ``mj_jacSite`` (wrist held
level), integrates them over one control period and steps the physics.

:func:`predict` runs the same command through the controller's *ideal*
kinematics (the gripper moves exactly at the limited velocity, no physics):
this is the "projected forward in time by prediction through a kinematic
model" of section 3.2, what the browser draws as bars (Figure 4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import mujoco
import numpy as np

from teleop.errors import ConfigError, ModelError, check_number
from teleop.paths import scene_path

__all__ = ["ArmSim", "SimConfig", "StepInfo", "limit_velocity", "load_model", "predict"]

_ARM_JOINTS = ("shoulder", "elbow", "wrist")
_FINGER_JOINTS = ("left_finger", "right_finger")


@dataclass(frozen=True)
class SimConfig:
    """Controller and timing parameters of :class:`ArmSim` and :func:`predict`."""

    control_dt: float = 0.05
    """Control period [s]; must be a whole multiple of the physics timestep."""
    physics_dt: float | None = None
    """Physics timestep [s]; None keeps the model's ``<option timestep>`` (2 ms)."""
    max_speed: float = 0.25
    """Largest gripper speed in the plane [m/s]; longer commands are scaled down."""
    workspace: tuple[float, float, float, float] = (0.12, 0.58, 0.10, 0.60)
    """Box the gripper is kept in, (x_min, x_max, z_min, z_max) [m]."""
    ik_damping: float = 0.02
    """Damping lambda of the least-squares inverse kinematics [m]."""
    wrist_gain: float = 10.0
    """Feedback gain that keeps the gripper level [1/s]."""
    max_lag: float = 0.15
    """Largest gap between a joint target and the joint, against wind-up [rad]."""
    finger_open: float = 0.0
    """Finger joint target when open [m] (pads 5 cm apart)."""
    finger_closed: float = 0.022
    """Finger joint target when closed [m]; past the peg, so the pads squeeze it."""
    finger_speed: float = 0.05
    """Largest speed of each finger's target [m/s]: a full close takes about 0.45 s, as a
    real parallel gripper does, instead of one control period."""
    max_qvel: float = 1e3
    """A joint speed above this counts as unstable physics [m/s or rad/s]."""

    def __post_init__(self) -> None:
        if not (self.control_dt > 0 and math.isfinite(self.control_dt)):
            raise ConfigError(f"control_dt must be a positive number of seconds, got {self.control_dt!r}")
        if self.physics_dt is not None and not (self.physics_dt > 0 and math.isfinite(self.physics_dt)):
            raise ConfigError(f"physics_dt must be positive or None, got {self.physics_dt!r}")
        if not (self.max_speed > 0 and math.isfinite(self.max_speed)):
            raise ConfigError(f"max_speed must be a positive speed in m/s, got {self.max_speed!r}")
        if len(self.workspace) != 4:
            raise ConfigError(f"workspace must be (x_min, x_max, z_min, z_max), got {self.workspace!r}")
        x0, x1, z0, z1 = self.workspace
        if not (x0 < x1 and z0 < z1):
            raise ConfigError(f"workspace needs x_min < x_max and z_min < z_max, got {self.workspace!r}")
        # A NaN gain reached MuJoCo as a NaN control (every trial "unstable"); zero
        # finger speed never closed the grip.
        for name in ("ik_damping", "max_lag", "finger_speed", "max_qvel"):
            check_number(name, getattr(self, name), positive=True)
        for name in ("wrist_gain", "finger_open", "finger_closed"):
            check_number(name, getattr(self, name), lo=0)


@dataclass(frozen=True, slots=True)
class StepInfo:
    """What happened during one control step."""

    unstable: bool
    """True if the physics blew up (non-finite state, MuJoCo warning, absurd speed)."""
    reason: str | None = None
    """Why it is unstable, one line; None when stable."""


_STABLE = StepInfo(False, None)


def load_model(path: str | Path, *, visual: bool = True) -> mujoco.MjModel:
    """Loads an MJCF file.

    Args:
        path: The MJCF file.
        visual: False compiles it with MuJoCo's ``discardvisual``: without the
            geoms that never collide and nothing refers to (and the materials),
            which take no part in the dynamics. The physics is the same bit for
            bit and ~5 % cheaper (25 of the built-in scene's 45 geoms go), but
            there is less to draw.

    Returns:
        The compiled model.

    Raises:
        ModelError: The file does not exist or does not compile (one line).
    """
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"model file not found: {str(path)!r}")
    if path.suffix.lower() != ".xml":  # MuJoCo picks its reader by the extension
        raise ModelError(f"cannot load model {str(path)!r}: an MJCF scene is read from a file named *.xml, "
                         f"not {'*' + path.suffix if path.suffix else 'one without an extension'}")
    try:
        if visual:
            return mujoco.MjModel.from_xml_path(str(path))
        spec = mujoco.MjSpec.from_file(str(path))
        spec.compiler.discardvisual = True
        return spec.compile()
    except ValueError as exc:
        first = " ".join(str(exc).split())  # MuJoCo's message spans lines
        raise ModelError(f"cannot load model {str(path)!r}: {first}") from None


def limit_velocity(x: float, z: float, vx: float, vz: float, config: SimConfig) -> tuple[float, float]:
    """The velocity the controller actually commands for a requested one.

    Non-finite requests become 0; the speed is capped at ``max_speed`` (keeping
    the direction) and each component is cut so that one control period does
    not leave the workspace (a gripper outside is pulled back in).

    Args:
        x: Gripper x [m].
        z: Gripper z [m].
        vx: Requested x velocity [m/s].
        vz: Requested z velocity [m/s].
        config: Speed, workspace and control period.

    Returns:
        The limited (vx, vz) [m/s].
    """
    vmax = config.max_speed
    if not (math.isfinite(vx) and math.isfinite(vz)):
        return 0.0, 0.0
    speed = math.hypot(vx, vz)
    if speed > vmax:
        vx, vz = vx * vmax / speed, vz * vmax / speed
    dt = config.control_dt
    x0, x1, z0, z1 = config.workspace
    vx = min(max(vx, (x0 - x) / dt), (x1 - x) / dt)
    vz = min(max(vz, (z0 - z) / dt), (z1 - z) / dt)
    vx = min(max(vx, -vmax), vmax)
    vz = min(max(vz, -vmax), vmax)
    return vx, vz


def predict(
    policy: Callable[[np.ndarray], np.ndarray],
    state: np.ndarray,
    config: SimConfig = SimConfig(),
    horizon: int = 20,
) -> np.ndarray:
    """Rolls a policy forward through the controller's ideal kinematics.

    The gripper moves exactly at the limited velocity (:func:`limit_velocity`)
    for ``control_dt`` per step; ``held`` stays as it is; no physics. This is
    the forecast drawn as bars in front of the gripper (section 3.2, Figure 4).

    Args:
        policy: Maps a learner state (3,) = (x [m], z [m], held) to an action (>= 2,)
            whose first two entries are (vx, vz) [m/s]; the grip entry is ignored.
        state: Start state (3,) = (x, z, held).
        config: Controller limits and control period.
        horizon: Number of control steps (20 = 1 s at the default 50 ms).

    Returns:
        Predicted gripper positions (horizon, 2) [m] after steps 1..horizon.
    """
    state = np.asarray(state, dtype=float)
    if state.shape != (3,):
        raise ConfigError(f"predict needs a state of shape (3,) = (x, z, held), got shape {state.shape}")
    if horizon < 0:
        raise ConfigError(f"horizon must be >= 0 steps, got {horizon}")
    x, z, held = float(state[0]), float(state[1]), float(state[2])
    dt = config.control_dt
    out = np.empty((horizon, 2))
    for i in range(horizon):
        a = policy(np.array([x, z, held]))
        vx, vz = limit_velocity(x, z, float(a[0]), float(a[1]), config)
        x += vx * dt
        z += vz * dt
        out[i, 0] = x
        out[i, 1] = z
    return out


def _solve3(a: np.ndarray, b0: float, b1: float, b2: float) -> np.ndarray:
    """Solves the 3x3 system ``a x = b`` by Cramer's rule.

    ``a`` is symmetric positive definite here (J J^T + lambda^2 I), so this is
    well conditioned; ``np.linalg.solve`` costs ~20 us of call overhead for it.
    """
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a.tolist()
    c0 = a11 * a22 - a12 * a21
    c1 = a12 * a20 - a10 * a22
    c2 = a10 * a21 - a11 * a20
    det = a00 * c0 + a01 * c1 + a02 * c2
    x0 = (b0 * c0 + a01 * (a12 * b2 - b1 * a22) + a02 * (b1 * a21 - a11 * b2)) / det
    x1 = (a00 * (b1 * a22 - a12 * b2) + b0 * c1 + a02 * (a10 * b2 - b1 * a20)) / det
    x2 = (a00 * (a11 * b2 - b1 * a21) + a01 * (b1 * a20 - a10 * b2) + b0 * c2) / det
    return np.array([x0, x1, x2])


def _clip(x: float, lo: float, hi: float) -> float:
    """``np.clip`` of one float, bit for bit (NaN propagates, a tie gives the bound), at a
    fraction of its call overhead on three-element arrays."""
    if x != x:
        return x
    x = x if x > lo else lo
    if x != x:
        return x
    return x if x < hi else hi


def _id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str, plural: str, count: int,
        path: Path | None = None) -> int:
    """The id of a named element, or a ModelError naming the file and listing the names there are."""
    i = mujoco.mj_name2id(model, kind, name)
    if i < 0:
        names = [mujoco.mj_id2name(model, kind, j) for j in range(count)]
        singular = {"bodies": "body"}.get(plural, plural[:-1])
        where = f"model {str(path)!r}" if path is not None else "model"
        raise ModelError(f"{where} is not a peg-insertion scene: it has no {singular} {name!r} "
                         f"(its {plural}: {names})")
    return i


class ArmSim:
    """The peg-insertion world with its Cartesian controller.

    Attributes:
        model: The compiled MuJoCo model.
        data: Its simulation state.
        config: The controller configuration.
        n_substeps: Physics steps per control step.
    """

    def __init__(self, model_path: str | Path | None = None, config: SimConfig = SimConfig(), *,
                 visual: bool = True) -> None:
        """Loads the model and checks that it has every named element the controller needs.

        Args:
            model_path: MJCF scene; None for the built-in ``models/scene.xml``.
            config: Controller configuration.
            visual: False leaves out what only draws (:func:`load_model`): the same
                physics, a little faster, for re-simulation where nothing is drawn.

        Raises:
            ModelError: The file is missing, does not parse, or lacks a named element.
            ConfigError: ``control_dt`` is not a whole multiple of the physics timestep.
        """
        self.config = config
        self.model_path = Path(model_path) if model_path is not None else scene_path()
        self.model = load_model(self.model_path, visual=visual)
        self.visual = visual  # whether self.model has what only draws (a recording's scene uses it)
        m = self.model
        if config.physics_dt is not None:
            m.opt.timestep = config.physics_dt
        ratio = config.control_dt / m.opt.timestep
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-6:
            raise ConfigError(
                f"control_dt {config.control_dt} s is not a whole multiple of the physics "
                f"timestep {m.opt.timestep} s"
            )
        self.n_substeps = int(round(ratio))
        self.data = mujoco.MjData(m)

        obj, mp = mujoco.mjtObj, self.model_path
        self._site = _id(m, obj.mjOBJ_SITE, "gripper", "sites", m.nsite, mp)
        joints = [_id(m, obj.mjOBJ_JOINT, n, "joints", m.njnt, mp) for n in _ARM_JOINTS]
        fingers = [_id(m, obj.mjOBJ_JOINT, n, "joints", m.njnt, mp) for n in _FINGER_JOINTS]
        self._arm_qadr = np.array([m.jnt_qposadr[j] for j in joints])
        self._arm_dof = np.array([m.jnt_dofadr[j] for j in joints])
        self._arm_range = np.array([m.jnt_range[j] for j in joints])
        self._finger_qadr = np.array([m.jnt_qposadr[j] for j in fingers])
        acts = [_id(m, obj.mjOBJ_ACTUATOR, n, "actuators", m.nu, mp) for n in _ARM_JOINTS]
        self._arm_act = np.array(acts)
        self._finger_act = np.array([_id(m, obj.mjOBJ_ACTUATOR, n, "actuators", m.nu, mp) for n in _FINGER_JOINTS])
        # Position servos lag a moving target by kv/kp seconds (their damping acts
        # on the joint speed); leading the target by that much removes the lag.
        self._lead = np.array([m.actuator_biasprm[a, 2] / m.actuator_biasprm[a, 1] for a in acts])
        self._peg_body = _id(m, obj.mjOBJ_BODY, "peg", "bodies", m.nbody, mp)
        peg_joint = _id(m, obj.mjOBJ_JOINT, "peg", "joints", m.njnt, mp)
        self._peg_qadr = int(m.jnt_qposadr[peg_joint])
        self._peg_geom = _id(m, obj.mjOBJ_GEOM, "peg", "geoms", m.ngeom, mp)
        self._pads = (
            _id(m, obj.mjOBJ_GEOM, "left_pad", "geoms", m.ngeom, mp),
            _id(m, obj.mjOBJ_GEOM, "right_pad", "geoms", m.ngeom, mp),
        )
        self._home = _id(m, obj.mjOBJ_KEY, "home", "keys", m.nkey, mp)

        # mj_jacSite fills the two halves of one buffer; one take() of flat indices then
        # picks the planar rows (x and z of the position Jacobian, y of the rotation one)
        # and the arm's columns, (3, 3).
        self._jac6 = np.zeros((6, m.nv))
        self._jacp, self._jacr = self._jac6[:3], self._jac6[3:]
        self._jac_take = np.array([[0], [2], [4]]) * m.nv + self._arm_dof[None, :]
        self._damp = (config.ik_damping**2) * np.eye(3)
        # The per-joint arithmetic after the IK runs on plain floats (cheaper than
        # numpy for three numbers, and the same IEEE operations in the same order).
        self._arm_bounds = [(float(lo), float(hi)) for lo, hi in self._arm_range]
        self._lead_list = self._lead.tolist()
        self._ctrl_index = np.concatenate((self._arm_act, self._finger_act))
        self._q_ref = [0.0, 0.0, 0.0]
        self._finger_ref = 0.0
        self._grip = 0.0
        self._xmat = self.data.site_xmat[self._site]
        self._xpos = self.data.site_xpos[self._site]
        self._peg_xmat = self.data.xmat[self._peg_body]  # live views, like the two above
        self._warning_counts = self.data.warning.number  # live view, (mjNWARNING,)
        self._warnings_seen = 0
        self.reset()

    # -- state -------------------------------------------------------------------------

    def reset(self, *, peg_offset: tuple[float, float] = (0.0, 0.0)) -> None:
        """Puts the world at keyframe ``home``: arm at rest, fingers open, peg on its stand.

        Args:
            peg_offset: Shift of the peg's start position along (x, y) [m], e.g. a
                seeded jitter of a millimetre or two.
        """
        m, d = self.model, self.data
        mujoco.mj_resetDataKeyframe(m, d, self._home)
        d.qpos[self._peg_qadr] += peg_offset[0]
        d.qpos[self._peg_qadr + 1] += peg_offset[1]
        mujoco.mj_forward(m, d)
        self._q_ref = d.qpos[self._arm_qadr].tolist()
        self._finger_ref = float(d.ctrl[self._finger_act[0]])
        self._grip = 0.0
        self._warnings_seen = sum(self._warning_counts.tolist())

    def integration_state(self) -> np.ndarray:
        """The full integration state (``mj_getState`` with ``mjSTATE_INTEGRATION``, warm starts
        included), float64: with :meth:`controller_state`, what a re-simulation restores."""
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        out = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, out, spec)
        return out

    def controller_state(self) -> np.ndarray:
        """The Cartesian controller's own state, (4,): arm joint targets [rad] and finger target [m].

        Together with ``mj_getState(..., mjSTATE_INTEGRATION)`` this is everything a
        re-simulation needs to continue bit for bit.
        """
        return np.array([*self._q_ref, self._finger_ref])

    def set_controller_state(self, state: np.ndarray) -> None:
        """Restores :meth:`controller_state` (after ``mj_setState``)."""
        state = np.asarray(state, dtype=float)
        if state.shape != (4,) or not np.all(np.isfinite(state)):
            raise ConfigError(f"controller state must be 4 finite numbers, got {state!r}")
        self._q_ref = state[:3].tolist()
        self._finger_ref = float(state[3])
        cfg = self.config
        self._grip = 1.0 if self._finger_ref > 0.5 * (cfg.finger_open + cfg.finger_closed) else 0.0

    @property
    def grip(self) -> float:
        """The grip in force: 1.0 if the last action closed the fingers, 0.0 if it opened them
        (0 after a reset, whose fingers are open)."""
        return self._grip

    @property
    def time(self) -> float:
        """Simulated time since the last reset [s]."""
        return float(self.data.time)

    def gripper_xz(self) -> np.ndarray:
        """Position of the gripper site (between the finger pads) in the plane, (2,) [m]."""
        return self._xpos[::2].copy()  # (x, y, z)[::2] = (x, z)

    def gripper_pitch(self) -> float:
        """Tilt of the gripper about y [rad]; 0 is level (fingers pointing down)."""
        xm = self._xmat
        return math.atan2(xm[2], xm[0])  # R = Ry(theta): R[0,2] = sin, R[0,0] = cos

    def peg_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The peg's centre position (3,) [m] and orientation quaternion (4,) (w, x, y, z)."""
        q = self.data.qpos[self._peg_qadr : self._peg_qadr + 7]
        return q[:3].copy(), q[3:].copy()

    def peg_axis(self) -> np.ndarray:
        """Unit vector along the peg's long axis (its body x) in world coordinates, (3,)."""
        return self._peg_xmat[::3].copy()  # column 0 of the row-major 3x3 matrix

    def finger_gap(self) -> float:
        """Distance between the inner faces of the finger pads [m] (0.05 open, 0.02 on the peg)."""
        q0, q1 = self.data.qpos.take(self._finger_qadr).tolist()
        return 0.05 - q0 - q1

    def held(self) -> bool:
        """Whether the peg touches both finger pads (a physical grasp, from the contact list)."""
        peg = self._peg_geom
        left, right = self._pads
        touch_left = touch_right = False
        for a, b in self.data.contact.geom.tolist():  # a plain loop beats numpy for ~10 contacts
            other = b if a == peg else a if b == peg else -1
            touch_left = touch_left or other == left
            touch_right = touch_right or other == right
        return touch_left and touch_right

    def joint_qpos(self) -> np.ndarray:
        """Shoulder, elbow and wrist angles (3,) [rad]."""
        return self.data.qpos[self._arm_qadr].copy()

    # -- control -----------------------------------------------------------------------

    def step(self, action: np.ndarray) -> StepInfo:
        """Applies one action for one control period.

        Args:
            action: (3,) = [vx [m/s], vz [m/s], grip in [0, 1]]; grip >= 0.5 closes.

        Returns:
            Whether the physics stayed sane. An unstable step leaves the world as
            MuJoCo left it; call :meth:`reset`. Non-finite velocities count as 0
            and a non-finite grip as open.

        Raises:
            ConfigError: ``action`` does not have 3 entries.
        """
        m, d, cfg = self.model, self.data, self.config
        if len(action) != 3:
            raise ConfigError(f"an action is [vx, vz, grip] (3 numbers), got {len(action)}: {action!r}")
        x, _, z = self._xpos.tolist()
        vx, vz = limit_velocity(x, z, float(action[0]), float(action[1]), cfg)
        grip = float(action[2])

        # Damped least squares (Wampler 1986): dq = J^T (J J^T + lambda^2 I)^-1 v,
        # on the planar rows of the site Jacobian: x, z and rotation about y.
        mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self._site)
        jac = self._jac6.take(self._jac_take)
        wy = -cfg.wrist_gain * self.gripper_pitch()
        # ndarray.dot calls the same BLAS routines as @ (syrk, gemv) with less overhead.
        dq = jac.T.dot(_solve3(jac.dot(jac.T) + self._damp, vx, vz, wy)).tolist()

        # Joint targets: integrate dq, stay within max_lag of the joint and inside its
        # range; the servos get the target led by their lag.
        dt, lag = cfg.control_dt, cfg.max_lag
        q_ref = self._q_ref
        ctrl = []
        for i, q in enumerate(d.qpos.take(self._arm_qadr).tolist()):
            lo, hi = self._arm_bounds[i]
            r = _clip(_clip(q_ref[i] + dq[i] * dt, q - lag, q + lag), lo, hi)
            q_ref[i] = r
            ctrl.append(r + self._lead_list[i] * dq[i])
        closed = grip >= 0.5
        self._grip = 1.0 if closed else 0.0
        goal = cfg.finger_closed if closed else cfg.finger_open
        step = cfg.finger_speed * cfg.control_dt
        self._finger_ref = min(max(goal, self._finger_ref - step), self._finger_ref + step)
        d.ctrl[self._ctrl_index] = [*ctrl, self._finger_ref, self._finger_ref]

        mujoco.mj_step(m, d, self.n_substeps)
        return self._check()

    def _check(self) -> StepInfo:
        """Detects unstable physics after a step."""
        d = self.data
        # MuJoCo counts its warnings (bad qacc, contact buffer full, ...); any new one
        # means the step cannot be trusted. It may also have reset the state itself.
        seen = sum(self._warning_counts.tolist())  # eight ints: a list is cheaper than numpy
        if seen != self._warnings_seen:
            self._warnings_seen = seen
            names = [mujoco.mjtWarning(i).name for i, c in enumerate(self._warning_counts) if c > 0]
            return StepInfo(True, f"MuJoCo warning {', '.join(names)} at t = {d.time:.3f} s")
        # np.add.reduce is np.sum without its Python wrapper (the same pairwise sum).
        qvel = d.qvel
        total = float(np.add.reduce(d.qpos)) + float(np.add.reduce(qvel))
        if not math.isfinite(total):
            return StepInfo(True, f"non-finite state at t = {d.time:.3f} s")
        vmax = max(map(abs, qvel.tolist()))  # all finite here: the same number as np.max(np.abs(qvel))
        if vmax > self.config.max_qvel:
            return StepInfo(True, f"joint speed {vmax:.3g} exceeds {self.config.max_qvel:g} at t = {d.time:.3f} s")
        return _STABLE
