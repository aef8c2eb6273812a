"""A recorded session's supervisor: a person's browser session becomes a headless one."""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from teleop.supervisors.base import Supervisor
from teleop.tasks.peg import Observation

_log = logging.getLogger(__name__)

__all__ = ["ReplayedSupervisor"]



class ReplayedSupervisor(Supervisor):
    """A recorded session's supervisor, fed to a fresh session step by step.

    Trial i of the new session gets the aS of the i-th recorded trial that was
    recorded from its start (a trial the recording joined mid-way is skipped),
    step by step within the trial: the recorded action, or None where the
    supervisor was inactive. Past the end of a recorded trial (the new actor
    is slower) and after the last recorded trial it returns None, so the actor
    drives alone.

    Bound to a session (:meth:`Session.set_supervisor` calls :meth:`bind`), it
    also replays what the person did besides steering: the runtime settings in
    force (k slider or schedule, learning, exploration, autonomy when released)
    and their changes at the recorded steps, the target slot of each next
    trial, and a trial ended by hand ("reset"). With the recording's seed and a
    recording that started with a fresh learner, the new session repeats the
    recorded one bit for bit: a person's browser session becomes a headless
    regression test.

    Args:
        trials: Per trial, the recorded aS of every step, (3,) arrays or None.
        slots: The recorded target slot of each trial.
        changes: Per trial, per step, the settings changed just before it
            (``(name, value)`` pairs, see :attr:`teleop.replay.RecordedStep.changes`).
        initial_settings: Settings in force when the first replayed trial started.
        resets: Per trial, whether it was ended by hand ("reset").
        metadata: The recording's metadata, to warn about a session that differs.
        source: Where the actions came from, for messages.
    """

    def __init__(
        self,
        trials: list[list[np.ndarray | None]],
        slots: list[str | None] | None = None,
        *,
        changes: list[list[tuple]] | None = None,
        initial_settings: dict | None = None,
        resets: list[bool] | None = None,
        metadata: dict | None = None,
        source: str = "recording",
        ks: list[list[float]] | None = None,
    ) -> None:
        self.trials = trials
        self.ks = ks
        """Per trial, per step, the recorded k (None: not known); see :attr:`k_limit`."""
        self.k_limit: float | None = None
        """0.0 at a step whose recorded k was 0 while supervising (a takeover, such as a
        grip press, whatever the settings said), else None: the session then computes
        k from its settings as the recording did."""
        self.slots = slots if slots is not None else [None] * len(trials)
        self.changes = changes if changes is not None else [[()] * len(t) for t in trials]
        self.initial_settings = dict(initial_settings or {})
        self.resets = resets if resets is not None else [False] * len(trials)
        self.metadata = metadata or {}
        self.source = source
        self._pending: dict[str, Any] = {}
        self._trial = -1
        self._step = 0
        self._ends = False

    @property
    def trial_index(self) -> int:
        """Index of the recorded trial being replayed (-1 before the first reset)."""
        return self._trial

    def bind(self, session) -> None:
        """The recorded settings apply from the first step; warn where ``session`` differs from the recorded one."""
        self._pending = dict(self.initial_settings)
        recorded = (self.metadata.get("parameters") or {}).get("session") or {}
        if "seed" in recorded and recorded["seed"] != session.config.seed:
            _log.warning("replayed supervisor from %s: recorded seed %r, this session has %r "
                         "(other peg positions and exploration)", self.source, recorded["seed"],
                         session.config.seed)
        if self.slots and self.slots[0] not in (None, session.task.target):
            _log.warning("replayed supervisor from %s: first trial recorded for slot %r, this session "
                         "starts with %r (pass --slot %s)", self.source, self.slots[0], session.task.target,
                         self.slots[0])

    def settings_change(self) -> dict[str, Any] | None:
        """The settings the person changed just before the next recorded step."""
        out, self._pending = self._pending, {}
        if 0 <= self._trial < len(self.trials) and self._step < len(self.trials[self._trial]):
            out.update(self.changes[self._trial][self._step])
        return out or None

    def ends_trial(self) -> bool:
        """The recorded trial was ended by hand after the step just replayed."""
        ends, self._ends = self._ends, False
        return ends

    def next_slot(self) -> str | None:
        """The recorded slot of the trial after this one."""
        nxt = self._trial + 1
        return self.slots[nxt] if nxt < len(self.slots) else None

    def reset(self, slot: str | None = None) -> None:
        """The next trial: move on to the next recorded one."""
        self._trial += 1
        self._step = 0
        self._ends = False
        if self._trial < len(self.slots) and slot is not None and self.slots[self._trial] not in (None, slot):
            _log.warning("replayed supervisor: trial %d was recorded for slot %r, now %r",
                         self._trial + 1, self.slots[self._trial], slot)

    def act(self, observation: Observation) -> np.ndarray | None:
        """The recorded aS of this step in this trial (a copy), or None."""
        self.k_limit = None
        if not 0 <= self._trial < len(self.trials):
            return None
        actions = self.trials[self._trial]
        i = self._step
        self._step += 1
        if i >= len(actions):
            return None
        self._ends = i == len(actions) - 1 and self.resets[self._trial]
        a = actions[i]
        if a is not None and self.ks is not None and self.ks[self._trial][i] == 0.0:
            self.k_limit = 0.0  # equal to the settings' k where that was 0 too: exact either way
        return None if a is None else a.copy()
