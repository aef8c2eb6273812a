"""The intermittent supervisor: the scripted one, stepping in only when the actor would go wrong."""

from __future__ import annotations

from collections import deque
from typing import Callable

import numpy as np

from teleop.errors import check_count, check_number
from teleop.supervisors.base import Supervisor
from teleop.supervisors.scripted import ScriptedSupervisor
from teleop.tasks.peg import Observation

__all__ = ["IntermittentSupervisor"]


class IntermittentSupervisor(Supervisor):
    """Supervises only when needed: the headless stand-in for the person of Figure 4.

    Wraps a scripted supervisor that knows the target slot. Each step it looks
    at the kinematic prediction of the actor alone (the bars, 1 s ahead) and
    takes over when

    * the prediction heads for a wrong slot while the peg is held (the paper's
      Figure 4(b): "a momentary correction ... places the robot on track"), or
    * the actor stalls: its predicted displacement is below ``stall_distance``
      while the scripted supervisor wants to move, or the gripper has really moved
      less than ``stall_distance`` over the last ``stall_steps`` (pushing against
      the board, which the kinematic prediction cannot see), or the two disagree
      on the grip.

    Run it with k = 0, so that an intervention takes over (the supervisor
    "sets k = 0 whenever it loses confidence", section 2), and k = 1 otherwise.

    Once it takes over it keeps control for ``hold_steps`` steps, so the
    correction is momentary but not a flicker.

    Args:
        scripted: The supervisor whose actions are used when supervising.
        stall_distance: Predicted (or actual, over ``stall_steps``) displacement
            below which the actor counts as stalled [m].
        stall_steps: Window for the actual-displacement check [control steps].
        hold_steps: Minimum length of an intervention [control steps].
        slot_reach: A prediction "heads for" a slot when its end point is within
            this distance of the slot's mouth, in z [m].
    """

    def __init__(
        self,
        scripted: ScriptedSupervisor,
        *,
        stall_distance: float = 0.01,
        stall_steps: int = 20,
        hold_steps: int = 10,
        slot_reach: float = 0.05,
    ) -> None:
        w = "intermittent supervisor: "
        check_number("stall_distance", stall_distance, lo=0, where=w)
        check_number("slot_reach", slot_reach, lo=0, where=w)
        check_count("stall_steps", stall_steps, 1, where=w)
        check_count("hold_steps", hold_steps, 1, where=w)
        self.scripted = scripted
        self.stall_distance = float(stall_distance)
        self.stall_steps = int(stall_steps)
        self._recent: deque[np.ndarray] = deque(maxlen=self.stall_steps)
        self.hold_steps = int(hold_steps)
        self.slot_reach = float(slot_reach)
        self._predict: Callable[[np.ndarray], np.ndarray] | None = None
        self._actor: Callable[[np.ndarray], np.ndarray] | None = None
        self._slot = ""
        self._slot_z: dict[str, float] = {}
        self._slot_x = 0.0
        self._wall_x = 0.0
        self._clearance = 0.0
        self._countdown = 0
        self.interventions = 0

    def bind(self, session) -> None:
        """Give the supervisor the session's predictor and the slots' positions."""
        self._predict = session.predict_from
        self._actor = lambda s: session.learner.act(s)
        geometry = session.task.geometry
        self._slot_z = dict(geometry.slot_z)
        self._wall_x = float(geometry.wall_x)
        # Largest tip height error that still enters the opening (with 0.5 mm to spare).
        self._clearance = min(geometry.slot_half_height.values()) - geometry.peg_half_width - 0.0005
        # The tip leads the gripper by half the peg; "near the board" in gripper x.
        self._slot_x = geometry.wall_x - geometry.peg_half_length

    def reset(self, slot: str) -> None:
        self.scripted.reset(slot)
        self._slot = slot
        self._countdown = 0
        self._recent.clear()

    def needs_help(self, observation, a_scripted: np.ndarray) -> bool:
        """Would the actor, left alone, go wrong from here?"""
        if self._predict is None or self._actor is None:
            return True
        path = self._predict(observation.s)
        end = path[-1]
        moved = float(np.hypot(*(end - observation.gripper_xz)))
        if (self._actor(observation.s)[2] >= 0.5) != (a_scripted[2] >= 0.5):
            return True
        wants_to_move = float(np.hypot(a_scripted[0], a_scripted[1])) > 1e-3
        if moved < self.stall_distance and wants_to_move:
            return True
        if len(self._recent) == self.stall_steps and wants_to_move:
            if float(np.hypot(*(observation.gripper_xz - self._recent[0]))) < self.stall_distance:
                return True
        if observation.held and end[0] > self._slot_x - 0.1:
            # Where the peg's tip would be: the gripper's path plus the tip's offset
            # in the hand (the peg sags a little).
            sag = float(observation.peg_tip[2] - observation.gripper_xz[1])
            tip_z = path[:, 1] + sag
            nearest = min(self._slot_z, key=lambda n: abs(self._slot_z[n] - tip_z[-1]))
            if nearest != self._slot and abs(self._slot_z[nearest] - tip_z[-1]) < self.slot_reach:
                return True
            # About to reach the board's face off the target slot's opening: it
            # would hit the wall (and the peg slip in the hand).
            reach = path[:, 0] + float(observation.peg_tip[0] - observation.gripper_xz[0])
            at_face = reach >= self._wall_x - 0.003
            if at_face.any():
                i = int(np.argmax(at_face))
                if abs(tip_z[i] - self._slot_z[self._slot]) > self._clearance:
                    return True
        return False

    def act(self, observation: Observation) -> np.ndarray | None:
        """The scripted action while intervening, else None (the actor drives)."""
        a = self.scripted.act(observation)
        self._recent.append(np.array(observation.gripper_xz, dtype=float))
        if self._countdown > 0:
            self._countdown -= 1
            return a
        if self.needs_help(observation, a):
            self.interventions += 1
            self._countdown = self.hold_steps - 1
            return a
        return None
