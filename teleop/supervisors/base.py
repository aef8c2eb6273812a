"""The supervisor's interface: whoever supplies aS, the supervisor's action (Figure 1).

A supervisor answers :meth:`Supervisor.act` with an action for the session's
task (for the peg, ``[vx [m/s], vz [m/s], grip in [0, 1]]``), or with None when
it is not supervising right now (a person who let go of the mouse). Everything
else is an optional hook with a default that does nothing, so a supervisor
needs only ``act``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, Mapping

import numpy as np

__all__ = ["Supervisor", "as_supervisor"]


class Supervisor(ABC):
    """Supplies aS each control step; the hooks below are optional.

    Attributes:
        k_limit: Read right after each :meth:`act` that returned an action: a number
            caps that step's k (0 = a takeover, such as a person's grip press);
            None leaves k to the session's settings.
    """

    k_limit: float | None = None

    @property
    def name(self) -> str:
        """What to call it in messages and recordings (its class's name)."""
        return type(self).__name__

    @abstractmethod
    def act(self, observation: Any) -> np.ndarray | None:
        """The supervisor's action for this step, or None if not supervising."""

    def reset(self, slot: str | None) -> None:
        """A trial starts, aimed at ``slot`` (the task's target; None for a task without one)."""

    def bind(self, session: Any) -> None:
        """The supervisor is given to ``session`` (e.g. to use its predictor)."""

    def wants_to_start(self) -> bool:
        """Whether a trial that waits for its supervisor may start (a person acted)."""
        return True

    def settings_change(self) -> Mapping[str, Any] | None:
        """Runtime settings to change before the next step (a replayed person's), or None."""
        return None

    def ends_trial(self) -> bool:
        """Whether the trial is to end by hand after this step (a replayed reset)."""
        return False

    def next_slot(self) -> str | None:
        """The target of the trial after this one, if the supervisor decides it (replayed)."""
        return None


class _Adapted(Supervisor):
    """Any object with ``act`` as a :class:`Supervisor`: its own hooks, where it has them.

    What the object offers is looked up once, here, so the control step calls plain
    methods; a ``k_limit`` attribute is read through on every step.
    """

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self._act = inner.act
        for hook in ("reset", "bind", "wants_to_start", "settings_change", "ends_trial", "next_slot"):
            own = getattr(inner, hook, None)
            if callable(own):
                setattr(self, hook, own)

    def act(self, observation: Any) -> np.ndarray | None:
        return self._act(observation)

    @property
    def name(self) -> str:
        return type(self.inner).__name__

    @property
    def k_limit(self) -> float | None:  # type: ignore[override]
        return getattr(self.inner, "k_limit", None)


def as_supervisor(obj: Any) -> Supervisor:
    """``obj`` if it is a :class:`Supervisor`, else an adapter around anything with ``act``.

    Raises:
        TypeError: ``obj`` has no ``act``.
    """
    if isinstance(obj, Supervisor):
        return obj
    if not callable(getattr(obj, "act", None)):
        raise TypeError(f"a supervisor needs an act(observation) method; {type(obj).__name__} has none")
    return _Adapted(obj)
