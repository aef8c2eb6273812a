"""A person's mouse and keyboard as a supervisor: the inbox the browser writes."""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike

from teleop.errors import ConfigError, check_number
from teleop.supervisors.base import Supervisor
from teleop.tasks.peg import Observation

_log = logging.getLogger(__name__)

__all__ = ["BROWSER_MAX_TIME", "MouseSupervisor", "person_session"]


class MouseSupervisor(Supervisor):
    """A person's mouse and keyboard as a supervisor: a thread-safe latest-value inbox.

    The web app writes it from its callbacks; the session's control step reads
    it through :meth:`act`. The person supervises while

    * a drag is in progress and fresh: the gripper is steered toward the drag
      target with a proportional law and the controller's speed limit;
    * a movement key was pressed within ``key_hold``: the gripper moves in that
      direction at ``key_speed``;
    * a grip command (close or open) was given within ``grip_window`` outside a
      drag: the gripper holds still and the fingers change (a takeover: k = 0,
      see :attr:`k_limit`).

    Otherwise :meth:`act` returns None (not supervising) and the session lets
    the actor drive or holds still, by setting.

    The grip is the person's only when the person commands it: a drag or a key
    moves the gripper and keeps the fingers as they are (the observation's
    ``grip``); a close or open command holds until that supervision ends.

    Trials have clean edges: :meth:`reset` (a new trial) ends the drag in
    progress, and updates of that drag are ignored until the next drag starts
    (:meth:`begin_drag`), so a mouse still held when a trial ends does not pull
    the fresh arm. :meth:`wants_to_start` tells a session that waits for the
    person whether the person has acted since.

    Args:
        max_speed: Speed limit of the commanded gripper velocity [m/s].
        workspace: (x_min, x_max, z_min, z_max) the target is clamped to [m].
        gain: Proportional gain from target error to velocity [1/s].
        stale_after: A drag with no update for this long counts as released [s]
            (a browser that vanished mid-drag).
        grip_window: How long a grip command outside a drag supervises [s].
        key_speed: Gripper speed while a movement key is held [m/s].
        key_hold: A movement key supervises for this long after each press or
            auto-repeat [s].
        clock: Monotonic clock [s]; injectable for tests.
    """

    def __init__(
        self,
        *,
        max_speed: float,
        workspace: tuple[float, float, float, float],
        gain: float = 4.0,
        stale_after: float = 0.5,
        grip_window: float = 0.5,
        key_speed: float = 0.1,
        key_hold: float = 0.6,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (np.isfinite(max_speed) and max_speed > 0):
            raise ConfigError(f"max_speed must be a positive number [m/s], got {max_speed!r}")
        ws = tuple(workspace)
        if len(ws) != 4 or not all(np.isfinite(v) for v in ws) or not (ws[0] < ws[1] and ws[2] < ws[3]):
            raise ConfigError(f"mouse supervisor: workspace must be (x_min, x_max, z_min, z_max), got {workspace!r}")
        for name, v in (("gain", gain), ("stale_after", stale_after), ("grip_window", grip_window),
                        ("key_speed", key_speed), ("key_hold", key_hold)):
            check_number(name, v, positive=True, where="mouse supervisor: ")
        self._max_speed = float(max_speed)
        self._workspace = tuple(float(v) for v in workspace)
        self._gain = float(gain)
        self._stale_after = float(stale_after)
        self.grip_window = float(grip_window)
        self.key_speed = min(float(key_speed), self._max_speed)
        self.key_hold = float(key_hold)
        self._clock = clock
        self._lock = threading.Lock()
        self._target: np.ndarray | None = None
        self._dragging = False
        self._last_update = -np.inf
        self._client: int | None = None
        self._grip: float | None = None  # the person's grip command in force, or None: keep the fingers
        self._grip_until = -np.inf
        self._key_v = np.zeros(2)
        self._key_until = -np.inf
        self._acted = False
        self._press = False
        self.rejected = 0  # count of ignored bad inputs, for the status panel

    # -- writers (any thread) ------------------------------------------------
    def begin_drag(self, client_id: int | None = None) -> None:
        """A drag started (phase ``"start"``): the person supervises from the next target on."""
        with self._lock:
            now = self._clock()
            self._dragging = True
            self._client = client_id
            self._target = None
            self._last_update = now
            self._acted = True
            if now >= self._grip_until:
                self._grip = None  # a new drag keeps the fingers as they are

    def set_target(self, xz: ArrayLike, *, client_id: int | None = None) -> None:
        """A new drag target [m] of the drag in progress; NaN/inf are ignored and logged,
        far targets clamped, and a target outside a drag (one begun before a new trial
        released it) ignored."""
        try:
            p = np.asarray(xz, dtype=float).reshape(-1)[:2]
        except (TypeError, ValueError):
            p = np.array([np.nan, np.nan])
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            with self._lock:
                self.rejected += 1
            _log.warning("mouse target ignored: not two finite numbers: %r", xz)
            return
        x0, x1, z0, z1 = self._workspace
        clamped = np.array([min(max(p[0], x0), x1), min(max(p[1], z0), z1)])
        with self._lock:
            if not self._dragging or (client_id is not None and self._client not in (None, client_id)):
                return
            self._target = clamped
            self._last_update = self._clock()

    def end_drag(self, client_id: int | None = None) -> None:
        """The drag ended (phase ``"end"``, blur or a disconnect)."""
        with self._lock:
            if client_id is None or self._client in (None, client_id):
                self._dragging = False

    def set_grip(self, closed: bool) -> None:
        """A grip command: True closes the fingers, False opens them.

        It holds for the rest of the drag or key movement in progress; outside
        them it is a momentary supervision of its own: for ``grip_window`` seconds
        the gripper holds where it is with the new grip (a takeover, k = 0), so the
        actor learns where to close and open.
        """
        with self._lock:
            self._grip = 1.0 if closed else 0.0
            self._grip_until = self._clock() + self.grip_window
            self._acted = True

    def close_grip(self) -> None:
        """Close the fingers (the G key)."""
        self.set_grip(True)

    def open_grip(self) -> None:
        """Open the fingers (the H key)."""
        self.set_grip(False)

    def key_move(self, dx: float, dz: float) -> None:
        """A movement key: move in direction (dx, dz) at ``key_speed`` for ``key_hold``.

        A held key's auto-repeat calls this again and again, so holding moves on.
        """
        n = float(np.hypot(dx, dz))
        if not np.isfinite(n) or n == 0.0:
            with self._lock:
                self.rejected += 1
            return
        with self._lock:
            now = self._clock()
            if now >= self._key_until and not self._dragging and now >= self._grip_until:
                self._grip = None  # a new key movement keeps the fingers as they are
            self._key_v = np.array([dx, dz]) * (self.key_speed / n)
            self._key_until = now + self.key_hold
            self._acted = True

    # -- readers -------------------------------------------------------------
    @property
    def active(self) -> bool:
        """The person supervises now: a fresh drag, a movement key or a grip command."""
        with self._lock:
            now = self._clock()
            return self._dragging_locked(now) or now < self._key_until or now < self._grip_until

    def _dragging_locked(self, now: float) -> bool:
        return self._dragging and (now - self._last_update) <= self._stale_after

    @property
    def dragging(self) -> bool:
        """A drag is in progress (and fresh)."""
        with self._lock:
            return self._dragging_locked(self._clock())

    @property
    def keys(self) -> bool:
        """A movement key supervises now."""
        with self._lock:
            return self._clock() < self._key_until

    @property
    def target(self) -> np.ndarray | None:
        """The drag's last accepted target (2,) [m], workspace-clamped, or None."""
        with self._lock:
            return None if self._target is None else self._target.copy()

    @property
    def grip(self) -> bool | None:
        """The person's grip command in force (True = closed), or None: the fingers stay as they are."""
        with self._lock:
            return None if self._grip is None else self._grip >= 0.5

    def wants_to_start(self) -> bool:
        """The person has acted (drag, key or grip) since the trial began."""
        with self._lock:
            return self._acted

    def reset(self, slot: str | None = None) -> None:
        """A new trial: the drag in progress is released (its later updates are ignored
        until the next drag starts), movement keys and grip commands end, and the
        person has not acted in it yet."""
        with self._lock:
            self._dragging = False
            self._target = None
            self._grip = None
            self._grip_until = -np.inf
            self._key_until = -np.inf
            self._acted = False

    @property
    def k_limit(self) -> float | None:
        """0.0 while the last :meth:`act` was a grip command outside a drag or key movement, else None.

        A grip command is a takeover: the person asks for the fingers to close (or
        open) here and now, which a blend at k > 0 would not do (at k = 0.8 the grip
        command reaches 0.2 of the way and the fingers stay open). The session caps
        that step's k at this value, as the intermittent supervisor's interventions
        use k = 0 (section 2: the supervisor "can set k = 0 whenever it loses
        confidence").
        """
        with self._lock:
            return 0.0 if self._press else None

    def act(self, observation: Observation) -> np.ndarray | None:
        """aS toward the drag target or along the key (speed-limited), or None when not supervising."""
        with self._lock:
            self._press = False
            now = self._clock()
            dragging = self._dragging_locked(now) and self._target is not None
            keys = now < self._key_until
            if not (dragging or keys or now < self._grip_until):
                self._grip = None  # supervision ended: the next one keeps the fingers as they are
                return None
            grip = self._grip
            if grip is None:  # keep the fingers as they are
                grip = 1.0 if getattr(observation, "grip", 0.0) >= 0.5 else 0.0
            if not (dragging or keys):
                self._press = True
                return np.array([0.0, 0.0, grip])  # a grip command: hold here
            if dragging:
                target = self._target.copy()
            else:
                v = self._key_v.copy()
        if dragging:
            v = self._gain * (target - np.asarray(observation.gripper_xz, dtype=float))
        speed = float(np.hypot(v[0], v[1]))
        if speed > self._max_speed:
            v *= self._max_speed / speed
        return np.array([v[0], v[1], grip])


BROWSER_MAX_TIME = 60.0
"""A browser trial's time limit [s]: a person needs longer than the scripted supervisor's 30 s."""


def person_session(
    slot: str = "upper",
    *,
    seed: int = 0,
    max_time: float = BROWSER_MAX_TIME,
    wait_for_start: bool = True,
    mouse_kwargs: dict[str, Any] | None = None,
) -> tuple[Any, MouseSupervisor]:
    """The session a person drives from the browser, and its mouse inbox.

    The person's rule (README, "Who drives"): while the person drags or presses
    keys their command takes over (``supervisor_min_weight`` 1: k = 0, which the
    panel can lower); released, the actor drives; every trial waits at home
    until the person acts or presses Start. ``teleop serve`` and ``teleop
    figure4`` build their sessions here, so both run the same rules.

    Args:
        slot: Target slot, one of ``teleop.tasks.peg.SLOTS``.
        seed: Master seed of the session.
        max_time: A trial's time limit [s].
        wait_for_start: Trials wait for the person (False: they start at once, for tests).
        mouse_kwargs: Extra keyword arguments of :class:`MouseSupervisor` (``stale_after``,
            ``clock``, ...).

    Returns:
        ``(session, mouse)``.

    Raises:
        ConfigError: An unknown slot or a bad setting.
    """
    from teleop.session import SessionConfig
    from teleop.sim import SimConfig
    from teleop.tasks.peg import PegConfig, check_slot, peg_session

    check_slot(slot)
    sim_config = SimConfig()
    mouse = MouseSupervisor(max_speed=float(sim_config.max_speed),
                            workspace=tuple(float(v) for v in sim_config.workspace),  # type: ignore[arg-type]
                            **(mouse_kwargs or {}))
    config = SessionConfig(slot=slot, seed=seed, supervisor_min_weight=1.0, wait_for_start=wait_for_start)
    session = peg_session(config, sim_config=sim_config, supervisor=mouse, task_config=PegConfig(max_time=max_time))
    return session, mouse
