"""The task protocol: what the session's control step needs from a task.

A task owns its rules: how a trial starts, what is observed, the reward of a
step, when a trial ends and whether its last state is terminal for the critic.
The session (:mod:`teleop.session`) owns Figure 2 and knows no task by name.
Only ``reset``, ``observe`` and ``step`` must be written; the other hooks have
defaults that fit a task without them.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, Callable, NamedTuple

import numpy as np

__all__ = ["Task", "Transition"]


class Transition(NamedTuple):
    """The result of one control step of a task."""

    observation: Any
    """What is observed after the step; its ``s`` is the learner's state."""
    reward: float
    """The step's reward, any charge for failing included."""
    outcome: str | None
    """The trial's outcome if this step ended it, else None."""
    terminal: bool
    """The critic takes V(s') = 0 (a time limit that bootstraps from V(s') is not terminal)."""


class Task(ABC):
    """One trial after another of a task the supervised actor-critic can learn.

    Observations carry ``s`` (the learner's state, 1-D) and ``time`` (since the
    trial started [s]).

    Attributes:
        targets: The trial targets a supervisor may be told and the learner is not
            (the peg's slots); empty for a task without targets.
        action_low: Lower bound of every action dimension (a supervisor's action is clipped to it).
        action_high: Upper bound of every action dimension.
    """

    targets: tuple[str, ...] = ()
    action_low: np.ndarray
    action_high: np.ndarray
    control_dt: float
    """The length of one control step [s]."""

    @abstractmethod
    def reset(self, rng: np.random.Generator | None, *, target: str | None = None) -> Any:
        """Start a trial (drawing whatever is random about it from ``rng``); the first observation."""

    @abstractmethod
    def observe(self) -> Any:
        """The current observation (no side effects)."""

    @abstractmethod
    def step(self, action: np.ndarray) -> Transition:
        """Apply one action for one control step and judge the result."""

    @property
    def target(self) -> str | None:
        """The current trial's target (None for a task without targets)."""
        return None

    def set_target(self, target: str) -> None:
        """Give the current trial another target before it has begun (the same state)."""

    def parameters(self) -> dict[str, Any]:
        """The task's parameters, for results and recordings (name -> a dict of fields)."""
        return {}

    def set_time_limit(self, seconds: float) -> None:
        """The time limit of trials from the next reset on [s]; a task without one ignores it."""

    @property
    def time_limit(self) -> float:
        """A trial's time limit [s] (inf for none)."""
        return float("inf")

    def express(self, a_super: np.ndarray, a_actor: np.ndarray) -> np.ndarray:
        """The supervisor's action in the actor's terms, before the blend (angles near the actor's)."""
        return a_super

    def command_speed(self, action: np.ndarray) -> float:
        """How fast an action moves the world, to tell a driven step from an idle one [task units/s]."""
        return float("inf")

    def predict(self, policy: Callable[[np.ndarray], np.ndarray], s: np.ndarray, horizon: int) -> np.ndarray:
        """Where ``policy`` alone would take the task from learner state ``s`` in ``horizon`` steps
        (a kinematic forecast, no physics); a task without a predictor returns an empty path."""
        return np.zeros((0, 2))

    def waiting_for_release(self, observation: Any) -> bool:
        """The trial is done but for the supervisor letting go (the peg held deep in its slot)."""
        return False
