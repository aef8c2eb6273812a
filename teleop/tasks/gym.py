"""Any Gymnasium environment with ``Box`` observations and actions as a :class:`Task`.

The session's control step (Figure 2, :mod:`teleop.session`) runs on it as on the
peg and the ship: the learner's state ``s`` is the environment's observation,
flattened to float64; an action is clipped to the action ``Box`` before
``env.step``; ``terminated`` is terminal for the critic (V(s') = 0) and
``truncated`` is not (the time limit bootstraps from V(s'), as the peg's timeout).

Each trial is one episode, reset with a seed drawn from the task's generator, so a
trial is reproducible on its own (its seed is in :attr:`GymTask.episode_seed`).

What counts as success is the environment's to say: ``info["is_success"]`` at the
episode's last step if the environment reports it, else a rule from
:data:`SUCCESS_RULES` for the environment's id, else it is undefined (None) and a
trial ends as "terminated" or "truncated".
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any, Callable, NamedTuple

import numpy as np

from teleop.errors import ConfigError
from teleop.tasks.base import Task, Transition

__all__ = ["GymObservation", "GymTask", "SUCCESS_RULES", "SuccessRule", "check_env_id", "import_gymnasium", "make_env"]

INSTALL_HINT = "pip install -e '.[gym]'"
"""How to install gymnasium with this project (the ``gym`` extra)."""


def import_gymnasium() -> Any:
    """The gymnasium module, or a ConfigError saying how to install it."""
    try:
        import gymnasium
    except ImportError:
        raise ConfigError(f"teleop gym needs gymnasium, which is not installed: {INSTALL_HINT}") from None
    return gymnasium


class GymObservation(NamedTuple):
    """What the session and a supervisor see at one step of a Gymnasium episode."""

    s: np.ndarray
    """The learner's state: the observation flattened to float64, shape ``(D,)``."""
    time: float
    """Time since the episode started: steps times ``control_dt`` [s]."""
    obs: Any
    """The observation as the environment returned it."""
    info: dict
    """The environment's ``info`` of the reset or the last step."""


class SuccessRule(ABC):
    """Decides at the end of an episode whether it succeeded; sees every step."""

    description: str = ""
    """One line for results.json and the docs."""

    def reset(self) -> None:
        """A new episode starts."""

    def step(self, obs: np.ndarray, reward: float, terminated: bool, truncated: bool, info: dict) -> None:
        """One step happened."""

    @abstractmethod
    def success(self, terminated: bool, truncated: bool, info: dict) -> bool:
        """The episode that just ended succeeded."""


class ReachedGoal(SuccessRule):
    """Success is termination: the environment ends an episode only at its goal (MountainCar)."""

    description = "terminated (the car reached the flag at position >= 0.45) before the time limit"

    def success(self, terminated: bool, truncated: bool, info: dict) -> bool:
        return bool(terminated)


class StaysUpright(SuccessRule):
    """The pendulum ends the episode balanced: within ``angle`` of upright at each of the last ``steps`` steps."""

    def __init__(self, angle: float = 0.2, steps: int = 40) -> None:
        self.angle, self.steps = angle, steps
        self.description = (f"|angle from upright| < {angle:g} rad at each of the episode's last {steps} steps "
                            "(Pendulum never terminates; 200 steps)")
        self._upright = 0

    def reset(self) -> None:
        self._upright = 0

    def step(self, obs: np.ndarray, reward: float, terminated: bool, truncated: bool, info: dict) -> None:
        theta = math.atan2(float(obs[1]), float(obs[0]))
        self._upright = self._upright + 1 if abs(theta) < self.angle else 0

    def success(self, terminated: bool, truncated: bool, info: dict) -> bool:
        return self._upright >= self.steps


SUCCESS_RULES: dict[str, Callable[[], SuccessRule]] = {
    "MountainCarContinuous-v0": ReachedGoal,
    "Pendulum-v1": StaysUpright,
}
"""Success for environments that report no ``info["is_success"]``, by environment id."""


def _box(space: Any, what: str, env_id: str) -> Any:
    from gymnasium.spaces import Box

    if not isinstance(space, Box):
        raise ConfigError(f"{env_id}: its {what} space is {type(space).__name__}, not Box; teleop gym runs "
                          "environments with Box observations and actions")
    return space


def make_env(env_id: str, max_steps: int | None = None) -> Any:
    """``gymnasium.make(env_id)``, its spaces checked; a time limit added if it has none.

    Raises:
        ConfigError: gymnasium is missing, the id is unknown (the message names close
            ones), the environment cannot be made, or its spaces are not ``Box``.
    """
    gymnasium = import_gymnasium()
    from gymnasium import error as gym_error

    check_env_id(env_id)
    try:
        env = gymnasium.make(env_id, max_episode_steps=max_steps) if max_steps else gymnasium.make(env_id)
    except gym_error.Error as exc:
        raise ConfigError(f"cannot make Gymnasium environment {env_id!r}: {_one_line(exc)}") from None
    except (ImportError, ModuleNotFoundError) as exc:  # an environment whose own dependency is missing
        raise ConfigError(f"cannot make Gymnasium environment {env_id!r}: {_one_line(exc)}") from None
    try:
        _box(env.observation_space, "observation", env_id)
        _box(env.action_space, "action", env_id)
    except ConfigError:
        env.close()
        raise
    if not max_steps and (env.spec is None or env.spec.max_episode_steps is None):
        env = gymnasium.wrappers.TimeLimit(env, DEFAULT_MAX_STEPS)
    return env


def check_env_id(env_id: str) -> None:
    """Raises a ConfigError unless gymnasium knows ``env_id`` (the message names close ones)."""
    gymnasium = import_gymnasium()
    from gymnasium import error as gym_error

    try:
        gymnasium.spec(env_id)
    except (gym_error.Error, ImportError, ModuleNotFoundError) as exc:
        raise ConfigError(f"unknown Gymnasium environment {env_id!r}: {_one_line(exc)}") from None


DEFAULT_MAX_STEPS = 1000
"""The time limit given to an environment registered without one [steps]."""


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


class GymTask(Task):
    """A Gymnasium environment as a task of the session (one episode per trial).

    Args:
        env: A gymnasium environment with ``Box`` observation and action spaces.
        rng: Draws each episode's reset seed.
        success: Decides success where the environment reports no ``is_success``; None: undefined.
        env_id: The environment's id, for messages and results.
    """

    targets = ()

    def __init__(self, env: Any, rng: np.random.Generator, *, success: SuccessRule | None = None,
                 env_id: str | None = None) -> None:
        self.env = env
        self.env_id = env_id or (env.spec.id if env.spec is not None else type(env.unwrapped).__name__)
        obs_space = _box(env.observation_space, "observation", self.env_id)
        act_space = _box(env.action_space, "action", self.env_id)
        self.obs_low = np.asarray(obs_space.low, dtype=np.float64).reshape(-1)
        self.obs_high = np.asarray(obs_space.high, dtype=np.float64).reshape(-1)
        self.action_low = np.asarray(act_space.low, dtype=np.float64).reshape(-1)
        self.action_high = np.asarray(act_space.high, dtype=np.float64).reshape(-1)
        if not (np.isfinite(self.action_low).all() and np.isfinite(self.action_high).all()):
            raise ConfigError(f"{self.env_id}: its action Box is unbounded ({act_space}); the blend and the "
                              "exploration need bounded actions")
        self._act_shape, self._act_dtype = act_space.shape, act_space.dtype
        dt = getattr(env.unwrapped, "dt", None)
        # Environments without a physical step (MountainCar) count time in steps.
        self.control_dt = float(dt) if isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0 else 1.0
        self.rng = rng
        self.success_rule = success
        self.episode_seed: int | None = None
        self._obs: GymObservation | None = None
        self._steps = 0

    def _observation(self, obs: Any, info: dict) -> GymObservation:
        s = np.asarray(obs, dtype=np.float64).reshape(-1)
        return GymObservation(s=s, time=self._steps * self.control_dt, obs=obs, info=info)

    def reset(self, rng: np.random.Generator | None = None, *, target: str | None = None) -> GymObservation:
        self.episode_seed = int((rng or self.rng).integers(2**31 - 1))
        obs, info = self.env.reset(seed=self.episode_seed)
        self._steps = 0
        if self.success_rule is not None:
            self.success_rule.reset()
        self._obs = self._observation(obs, dict(info))
        return self._obs

    def observe(self) -> GymObservation:
        if self._obs is None:
            return self.reset()
        return self._obs

    def env_action(self, action: np.ndarray) -> np.ndarray:
        """``action`` clipped to the action Box, in the space's shape and dtype."""
        a = np.clip(np.asarray(action, dtype=np.float64), self.action_low, self.action_high)
        return a.reshape(self._act_shape).astype(self._act_dtype)

    def step(self, action: np.ndarray) -> Transition:
        obs, reward, terminated, truncated, info = self.env.step(self.env_action(action))
        self._steps += 1
        reward, terminated, truncated, info = float(reward), bool(terminated), bool(truncated), dict(info)
        if self.success_rule is not None:
            self.success_rule.step(np.asarray(obs), reward, terminated, truncated, info)
        self._obs = self._observation(obs, info)
        outcome = None
        if terminated or truncated:
            ok = self.judge(terminated, truncated, info)
            outcome = ("terminated" if terminated else "truncated") if ok is None else (
                "success" if ok else ("failure" if terminated else "timeout"))
        return Transition(self._obs, reward, outcome, terminated)

    def judge(self, terminated: bool, truncated: bool, info: dict) -> bool | None:
        """Whether the episode that ended succeeded: ``info["is_success"]``, else the rule, else None."""
        if "is_success" in info:
            return bool(info["is_success"])
        if self.success_rule is not None:
            return self.success_rule.success(terminated, truncated, info)
        return None

    @property
    def success_definition(self) -> str:
        """How success is decided for this environment, in words."""
        if self.success_rule is not None:
            return f'info["is_success"] if the environment reports it, else {self.success_rule.description}'
        return 'info["is_success"] at the last step, if the environment reports it (else undefined: null)'

    def parameters(self) -> dict[str, Any]:
        spec = self.env.spec
        return {"gym": {"env_id": self.env_id, "max_episode_steps": None if spec is None else spec.max_episode_steps,
                        "kwargs": {} if spec is None else {k: repr(v) for k, v in spec.kwargs.items()},
                        "control_dt": self.control_dt, "success": self.success_definition,
                        "action_low": self.action_low.tolist(), "action_high": self.action_high.tolist()}}
