"""A supervisor for Gymnasium's ``MountainCarContinuous-v0``: push along the velocity."""

from __future__ import annotations

from typing import Any

import numpy as np

from teleop.errors import check_number
from teleop.supervisors.base import Supervisor

__all__ = ["MountainCarSupervisor"]


class MountainCarSupervisor(Supervisor):
    """Pumps energy into the car: full force in the direction it moves (forward from rest).

    Pushing along the velocity adds ``force * v`` of power every step, so each swing
    climbs higher until the car passes the flag; from any start it needs about
    106 steps and scores about 89 (100 at the flag less 0.1 per step of full force).

    Args:
        force: The magnitude of the push, in (0, 1] (the action Box is [-1, 1]).
    """

    def __init__(self, force: float = 1.0) -> None:
        self.force = check_number("force", force, lo=0, hi=1, where="mountain-car supervisor: ")
        self._push = np.array([self.force])
        self._pull = np.array([-self.force])

    @property
    def name(self) -> str:
        return "mountain_car"

    def act(self, observation: Any) -> np.ndarray:
        """``[force]`` if the velocity (observation's second entry) is >= 0, else ``[-force]``."""
        return (self._push if observation.s[1] >= 0.0 else self._pull).copy()
