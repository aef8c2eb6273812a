"""A supervisor attached to an environment: its action for the state an agent acts in, in ``info``.

``SupervisorInfo(env)`` adds, at every ``reset`` and ``step``,

- ``info["supervisor_action"]``: aS for the observation just returned, as a float64
  array of the action's shape, clipped to the action space, as the session clips it;
  all NaN when the supervisor is not supervising (it returned None), so that every
  info has the same shape and vector environments can stack them;
- ``info["supervisor_active"]``: whether it returned an action.

Any agent can then learn from it as Figure 2's actor does (aS in Eq. 1) or simply
imitate it. The supervisor sees the task's whole observation (the peg's
supervisor knows the hidden slot); it is a :class:`teleop.supervisors.Supervisor`
or anything with ``act(observation)``, or a name: ``"scripted"`` for the peg (the
waypoint supervisor), ``"steer_to_origin"`` for the ship (section 3.1's).
"""

from __future__ import annotations

from typing import Any

from teleop.envs._gym import require_gymnasium

gym = require_gymnasium()

import numpy as np  # noqa: E402

from teleop.errors import ConfigError  # noqa: E402

__all__ = ["SUPERVISORS", "SupervisorInfo"]

SUPERVISORS = {"PegInsertionEnv": ("scripted",), "ShipSteeringEnv": ("steer_to_origin",)}
"""The supervisors one can attach by name, per environment class."""


def _by_name(env: Any, name: str) -> Any:
    kind = type(env).__name__
    if name not in SUPERVISORS.get(kind, ()):
        names = ", ".join(SUPERVISORS.get(kind, ())) or "none"
        raise ConfigError(f"unknown supervisor {name!r} for {kind}; by name: {names} (or pass an object with act())")
    if name == "scripted":
        from teleop.supervisors import ScriptedSupervisor

        return ScriptedSupervisor(env.task.geometry, env.task.sim.config)
    from teleop.tasks.ship import SteerToOrigin

    return SteerToOrigin()


class SupervisorInfo(gym.Wrapper):
    """Puts the supervisor's action for the current state into ``info`` (see the module).

    Args:
        env: A teleop environment (made by ``gymnasium.make`` or directly).
        supervisor: A name (:data:`SUPERVISORS`), a Supervisor, or anything with ``act``;
            default: the environment's own scripted supervisor.
    """

    def __init__(self, env: gym.Env, supervisor: Any = None) -> None:
        super().__init__(env)
        from teleop.supervisors.base import as_supervisor

        base = env.unwrapped
        if not hasattr(base, "task"):
            raise ConfigError(f"SupervisorInfo needs a teleop environment, got {type(base).__name__}")
        if supervisor is None:
            supervisor = SUPERVISORS[type(base).__name__][0]
        self.supervisor = as_supervisor(_by_name(base, supervisor) if isinstance(supervisor, str) else supervisor)
        shape = self.action_space.shape
        self._none = np.full(shape, np.nan)
        self._low, self._high = self.action_space.low, self.action_space.high

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.supervisor.reset(self.env.unwrapped.task.target)
        return obs, self._add(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._add(info)

    def _add(self, info: dict[str, Any]) -> dict[str, Any]:
        raw = self.supervisor.act(self.env.unwrapped.task.observe())
        if raw is None:
            a, active = self._none.copy(), False
        else:
            a = np.asarray(raw, dtype=np.float64).reshape(self._none.shape)
            active = bool(np.isfinite(a).all())
            a = np.clip(a, self._low, self._high) if active else self._none.copy()
        return {**info, "supervisor_action": a, "supervisor_active": active}
