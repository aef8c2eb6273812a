"""``teleop/PegInsertion-v0``: the peg task (section 3.2) as a Gymnasium environment.

A thin adapter over :class:`teleop.tasks.peg.PegTask`: one ``step`` is one
control step of the task (``control_dt`` = 0.05 s), with the task's reward (-1
per step, a failure charged the rest of the time limit), ``terminated`` on
``success``, ``wrong_slot``, ``dropped`` and ``unstable``, ``truncated`` on
``timeout``. The target slot is hidden from the observation, as from the
paper's learner, and given in ``info["slot"]``.

``reset(seed=S)`` draws the slot (if ``slot="random"``) and then the peg's start
jitter from the environment's generator; ``options`` can fix either (``slot``,
``peg_offset`` [m]) and the trial's time limit (``max_time`` [s]), which is how
an exported recording's trial is started again exactly (:mod:`teleop.export`).

Rendering: ``render_mode="rgb_array"`` draws the side view of ``teleop figure4``
(:class:`teleop.offscreen.SideView`) offscreen, with the target slot marked;
without a display it uses MuJoCo's EGL backend (set before MuJoCo is imported,
see :func:`teleop.envs._gym.choose_offscreen_gl`). There is no ``"human"`` mode:
the browser UI (``teleop serve``) is the way to watch and steer the arm.
"""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Any

from teleop.envs._gym import choose_offscreen_gl, require_gymnasium

choose_offscreen_gl()  # before anything below imports MuJoCo
gym = require_gymnasium()

import numpy as np  # noqa: E402
from gymnasium import spaces  # noqa: E402

from teleop.errors import ConfigError  # noqa: E402
from teleop.sim import ArmSim, SimConfig  # noqa: E402
from teleop.tasks.peg import SLOTS, PegConfig, PegTask  # noqa: E402

__all__ = ["OBSERVATIONS", "PegInsertionEnv"]

OBSERVATIONS = ("learner", "full")
"""``learner``: s = (gripper x [m], z [m], held in {0, 1}), what the paper's actor and critic see.
``full``: s, then MuJoCo's qpos and qvel, then the Cartesian controller's 4 targets
(:meth:`teleop.sim.ArmSim.controller_state`): the simulator's state (the time in the
trial and the task's count of steps with the peg lost aside)."""

POSITION_MARGIN = 0.05
"""The observation's x and z bounds are the controller's workspace widened by this [m]: the
controller pulls a gripper that strays outside back in, and that takes a step or two."""


def _config(cls: type, given: dict[str, Any] | None, name: str) -> Any:
    """A frozen config from a JSON-like dict (lists become tuples), refusing unknown names."""
    given = dict(given or {})
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(given) - known)
    if unknown:
        raise ConfigError(f"{name}: unknown field {unknown[0]!r}; fields: {', '.join(sorted(known))}")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in given.items()})


class PegInsertionEnv(gym.Env):
    """Grasp the peg, carry it to the hidden target slot, push it in, let go.

    Args:
        render_mode: None or ``"rgb_array"``.
        slot: The target slot of every trial, or ``"random"`` (drawn at each reset).
        observation: ``"learner"`` (default) or ``"full"`` (:data:`OBSERVATIONS`).
        max_time: A trial's time limit before it is truncated [s] (``PegConfig.max_time``).
        task: More :class:`teleop.tasks.peg.PegConfig` fields, by name (a recording's).
        sim: :class:`teleop.sim.SimConfig` fields, by name (a recording's).
        model_path: An MJCF scene other than the built-in one.
        width: Width of rendered frames [px].
        height: Height of rendered frames [px].

    Raises:
        ConfigError: A value the task refuses (one line).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, render_mode: str | None = None, slot: str = "random", observation: str = "learner",
                 max_time: float = 30.0, task: dict[str, Any] | None = None, sim: dict[str, Any] | None = None,
                 model_path: str | None = None, width: int = 320, height: int = 356) -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ConfigError(f"render_mode must be None or 'rgb_array', got {render_mode!r} (there is no 'human' "
                              "mode: teleop serve is the way to watch the arm)")
        if slot not in (*SLOTS, "random"):
            raise ConfigError(f"unknown slot {slot!r}; valid: {', '.join((*SLOTS, 'random'))}")
        if observation not in OBSERVATIONS:
            raise ConfigError(f"observation must be one of {', '.join(OBSERVATIONS)}, got {observation!r}")
        self.render_mode, self.slot_choice, self.observation_kind = render_mode, slot, observation
        self.model_path, self.width, self.height = model_path, int(width), int(height)
        task_config = replace(_config(PegConfig, task, "task"), max_time=max_time)
        sim_config = _config(SimConfig, sim, "sim")
        # Nothing is drawn from this model: without its visual-only parts it steps the same physics, faster.
        self.task = PegTask(ArmSim(model_path, sim_config, visual=False), SLOTS[0], task_config)
        self._default_limit = task_config.max_time
        self.metadata = {**self.metadata, "render_fps": round(1.0 / sim_config.control_dt)}
        self.action_space = spaces.Box(self.task.action_low.copy(), self.task.action_high.copy(), dtype=np.float64)
        x0, x1, z0, z1 = sim_config.workspace
        m = POSITION_MARGIN
        low, high = [x0 - m, z0 - m, 0.0], [x1 + m, z1 + m, 1.0]
        if observation == "full":
            n = self.task.sim.model.nq + self.task.sim.model.nv + 4
            low, high = low + [-np.inf] * n, high + [np.inf] * n
        self.observation_space = spaces.Box(np.array(low), np.array(high), dtype=np.float64)
        self._view = None

    # -- the Gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """A new trial: ``options`` may give ``slot``, ``peg_offset`` [m] and ``max_time`` [s]."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - {"slot", "peg_offset", "max_time"})
        if unknown:
            raise ConfigError(f"unknown reset option {unknown[0]!r}; options: slot, peg_offset, max_time")
        slot = options.get("slot") or self.slot_choice
        if slot == "random":
            slot = SLOTS[int(self.np_random.integers(len(SLOTS)))]
        self.task.set_time_limit(options.get("max_time", self._default_limit))
        offset = options.get("peg_offset")
        if offset is None:  # the task draws it, from this environment's generator
            obs = self.task.reset(self.np_random, target=slot)
        else:
            obs = self.task.reset(target=slot, peg_offset=offset)
        return self._observation(obs), self._info(obs, None)

    def step(self, action):
        """One control step: ``action`` = [vx [m/s], vz [m/s], grip (>= 0.5 closes)]."""
        tr = self.task.step(np.asarray(action, dtype=np.float64))
        terminated = bool(tr.terminal)
        truncated = tr.outcome == "timeout"
        return self._observation(tr.observation), float(tr.reward), terminated, truncated, \
            self._info(tr.observation, tr.outcome)

    def render(self):
        """The side view of the scene, (height, width, 3) uint8; None without ``render_mode``."""
        if self.render_mode != "rgb_array":
            return None
        if self._view is None:
            from teleop.offscreen import SideView, ViewConfig

            self._view = SideView(self.model_path, ViewConfig(width=self.width, height=self.height))
        frame = self._view.render(self.task.sim.data.qpos)
        self._mark_target(frame)
        return frame

    def close(self) -> None:
        if self._view is not None:
            self._view.close()
            self._view = None

    # -- pieces ------------------------------------------------------------------------------
    def _observation(self, obs) -> np.ndarray:
        if self.observation_kind == "learner":
            return obs.s.copy()
        sim = self.task.sim
        return np.concatenate([obs.s, sim.data.qpos, sim.data.qvel, sim.controller_state()])

    def _info(self, obs, outcome: str | None) -> dict[str, Any]:
        return {"slot": self.task.slot, "outcome": outcome, "is_success": outcome == "success",
                "time": float(obs.time), "peg_offset": float(self.task.peg_offset)}

    def _mark_target(self, frame: np.ndarray) -> None:
        """A yellow square behind the board at the target slot's height (the UI marks it with an
        arrow), where the arm and the peg never come."""
        geo = self.task.geometry
        u, v = self._view.project(np.array([[geo.wall_x + geo.wall_depth + 0.02, geo.slot_z[self.task.slot]]]))[0]
        r = max(2, self.width // 80)
        u0, v0 = int(round(u)) - r, int(round(v)) - r
        frame[max(v0, 0):max(v0 + 2 * r + 1, 0), max(u0, 0):max(u0 + 2 * r + 1, 0)] = (250, 200, 40)
