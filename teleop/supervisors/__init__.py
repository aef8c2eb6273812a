"""Supervisors, one per module: whoever supplies aS (see :mod:`teleop.supervisors.base`).

- :class:`ScriptedSupervisor`: the peg task's waypoint controller, always supervising;
- :class:`IntermittentSupervisor`: the scripted one, stepping in only when needed;
- :class:`MouseSupervisor`: a person's mouse and keyboard, written by the browser;
- :class:`ReplayedSupervisor`: a recorded session's supervisor;
- :class:`MountainCarSupervisor`, :class:`PendulumSupervisor`: for Gymnasium's
  ``MountainCarContinuous-v0`` and ``Pendulum-v1`` (``teleop gym``).
"""

from teleop.supervisors.base import Supervisor
from teleop.supervisors.intermittent import IntermittentSupervisor
from teleop.supervisors.mountain_car import MountainCarSupervisor
from teleop.supervisors.mouse import MouseSupervisor
from teleop.supervisors.pendulum import PendulumSupervisor
from teleop.supervisors.replayed import ReplayedSupervisor
from teleop.supervisors.scripted import PAPER_SCRIPTED, PHASES, ScriptedConfig, ScriptedSupervisor, waypoint_action

__all__ = [
    "IntermittentSupervisor",
    "MountainCarSupervisor",
    "MouseSupervisor",
    "PHASES",
    "PendulumSupervisor",
    "ReplayedSupervisor",
    "PAPER_SCRIPTED",
    "ScriptedConfig",
    "ScriptedSupervisor",
    "Supervisor",
    "waypoint_action",
]
