"""``teleop/ShipSteering-v0``: ship steering (section 3.1, Eq. 3) as a Gymnasium environment.

A thin adapter over :class:`teleop.tasks.ship.ShipTask`: one ``step`` is one
decision (25 Euler steps of 1 s at the chosen heading, fewer when the goal is
reached), the reward is minus the seconds it took, leaving the region is
charged the rest of the cap. ``terminated`` on ``success`` (the goal disc) and
``left_region``, ``truncated`` on ``timeout`` (the 3000-s cap). The task counts
the cap as a failure for its own critic; Gymnasium's convention is that a time
limit truncates, so that is what the environment says.

The action is the heading [rad], unbounded as in the task (the learner's
heading lives on the circle; the supervisor's is in [-pi, pi]). Trials start at
the paper's (3.66, -1.86) km, or, with ``start="random"``, uniformly in the
seed trials' region outside the goal disc; ``options={"start": (x, y)}`` fixes
one. No rendering (there is no MuJoCo scene; ``teleop ship`` draws Figure 3).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from teleop.envs._gym import require_gymnasium

gym = require_gymnasium()

import numpy as np  # noqa: E402
from gymnasium import spaces  # noqa: E402

from teleop.errors import ConfigError  # noqa: E402
from teleop.tasks.ship import ShipConfig, ShipTask  # noqa: E402

__all__ = ["OBSERVATIONS", "ShipSteeringEnv"]

OBSERVATIONS = ("learner", "full")
"""``learner``: (x, y) [km], the paper's state; ``full``: (x, y [km], time in the trial [s])."""

REGION_MARGIN = 0.1
"""The observation's bounds are the region widened by this [km]: the step that leaves it ends
up to one Euler step (at most 0.04 km) outside."""


class ShipSteeringEnv(gym.Env):
    """Steer across the current to the goal disc at the origin.

    Args:
        render_mode: None (there is nothing to render).
        start: ``"paper"`` (every trial from ``ShipConfig.start``) or ``"random"``.
        observation: ``"learner"`` (default) or ``"full"`` (:data:`OBSERVATIONS`).
        max_time: The cap before a trial is truncated [s].
    """

    metadata = {"render_modes": [], "render_fps": 1}

    def __init__(self, render_mode: str | None = None, start: str = "paper", observation: str = "learner",
                 max_time: float = 3000.0) -> None:
        if render_mode is not None:
            raise ConfigError(f"ShipSteering-v0 has no render modes, got {render_mode!r}")
        if start not in ("paper", "random"):
            raise ConfigError(f"start must be 'paper' or 'random', got {start!r}")
        if observation not in OBSERVATIONS:
            raise ConfigError(f"observation must be one of {', '.join(OBSERVATIONS)}, got {observation!r}")
        self.render_mode, self.start_choice, self.observation_kind = None, start, observation
        self.config = replace(ShipConfig(), max_time_s=float(max_time))
        self.task = ShipTask(self.config, np.array([self.config.start]))
        self.task.reset()
        self.action_space = spaces.Box(-np.inf, np.inf, shape=(1,), dtype=np.float64)
        x0, x1, y0, y1 = self.config.region
        m = REGION_MARGIN
        low, high = [x0 - m, y0 - m], [x1 + m, y1 + m]
        if observation == "full":
            low, high = low + [0.0], high + [self.config.max_time_s]
        self.observation_space = spaces.Box(np.array(low), np.array(high), dtype=np.float64)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """A new trial; ``options`` may give ``start`` = (x, y) [km]."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - {"start"})
        if unknown:
            raise ConfigError(f"unknown reset option {unknown[0]!r}; options: start")
        cfg = self.config
        if "start" in options:
            start = np.asarray(options["start"], dtype=np.float64).reshape(2)
        elif self.start_choice == "random":
            x0, x1, y0, y1 = cfg.seed_region
            while True:  # as the seed trials' starts: never inside the goal disc
                start = np.array([self.np_random.uniform(x0, x1), self.np_random.uniform(y0, y1)])
                if start @ start > cfg.goal_radius ** 2:
                    break
        else:
            start = np.array(cfg.start, dtype=np.float64)
        self.task = ShipTask(cfg, start[None, :])
        obs = self.task.reset()
        return self._observation(obs), self._info(obs, None)

    def step(self, action):
        """One decision: ``action`` = [heading [rad]] (from +x, counter-clockwise)."""
        tr = self.task.step(np.asarray(action, dtype=np.float64))
        truncated = tr.outcome == "timeout"
        return (self._observation(tr.observation), float(tr.reward), bool(tr.terminal) and not truncated, truncated,
                self._info(tr.observation, tr.outcome))

    def _observation(self, obs) -> np.ndarray:
        return obs.s.copy() if self.observation_kind == "learner" else np.array([*obs.s, obs.time])

    def _info(self, obs, outcome: str | None) -> dict[str, Any]:
        return {"outcome": outcome, "is_success": outcome == "success", "time": float(obs.time)}
