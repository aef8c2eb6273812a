"""A real-time loop: one control step per control period, paced against the wall clock.

The browser app runs the session's control step (``Session.step``, Figure 2) in
this loop's own thread, so GUI callbacks never step the simulation and a slow
browser never slows the arm. A step that finishes after its period's deadline
is an *overrun*; the loop then re-anchors its schedule to now instead of
bursting to catch up (a person steering the arm wants the present, not a
fast-forward of the past).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

from teleop.errors import ConfigError

__all__ = ["LoopStats", "RealTimeLoop", "request_priority"]

_log = logging.getLogger(__name__)


def request_priority(nice: int) -> bool:
    """Ask the OS to run the calling thread, and threads it starts later, at ``nice``.

    Linux keeps a nice value per thread and new threads inherit their creator's,
    so calling this before the server starts its threads raises all of them. A
    browser on the same machine (software WebGL keeps a core busy) otherwise
    delays the control thread's wake-ups by tens of milliseconds. Lowering the
    nice value needs privileges (CAP_SYS_NICE); without them nothing changes and
    the refusal is logged.

    Args:
        nice: Target nice value, -20 (most favoured) .. 19.

    Returns:
        True if the calling thread now runs at ``nice``.
    """
    if not -20 <= nice <= 19:
        raise ConfigError(f"nice must be in -20..19, got {nice}")
    try:
        tid = threading.get_native_id()
        if os.getpriority(os.PRIO_PROCESS, tid) == nice:
            return True
        os.setpriority(os.PRIO_PROCESS, tid, nice)
        return True
    except (OSError, AttributeError) as exc:  # no privilege, or not a POSIX system
        _log.info("could not set the server's nice value to %d (%s); the control loop may "
                  "overrun while other programs keep the CPU busy", nice, exc)
        return False


@dataclass(frozen=True)
class LoopStats:
    """What the loop has done so far."""

    steps: int
    """Control steps run."""
    overruns: int
    """Steps that finished after their period's deadline."""
    elapsed: float
    """Wall-clock time since the loop started [s]."""
    mean_step_time: float
    """Mean time spent inside one control step [s]."""
    max_step_time: float
    """Longest single control step [s]."""
    max_lateness: float
    """Worst finish time past a period's deadline [s] (0 when never late)."""
    error: str | None
    """The exception that stopped the loop, if any (one line)."""

    @property
    def overrun_fraction(self) -> float:
        """Overruns per control step, in [0, 1]."""
        return self.overruns / self.steps if self.steps else 0.0


class RealTimeLoop:
    """Calls ``step()`` once per ``period`` in a daemon thread.

    Args:
        step: The control step; called with no arguments from the loop thread.
        period: Control period [s], e.g. ``SimConfig.control_dt``.
        clock: Monotonic clock [s]; injectable for tests.
        history: How many (step index, wall time) pairs to keep for latency
            measurements.
    """

    def __init__(
        self,
        step: Callable[[], object],
        period: float,
        *,
        clock: Callable[[], float] = time.perf_counter,
        history: int = 20000,
    ) -> None:
        if not (period > 0 and period < 10):
            raise ConfigError(f"control period must be in (0, 10) s, got {period!r}")
        self._step = step
        self.period = float(period)
        self._clock = clock
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._steps = 0
        self._overruns = 0
        self._busy = 0.0
        self._max_busy = 0.0
        self._max_late = 0.0
        self._t_start: float | None = None
        self._error: str | None = None
        self.realtime_priority = 0
        """If > 0, the loop thread asks for SCHED_RR at this priority (needs privileges)."""
        self.paused = False
        """While True the loop keeps time but does not step (nothing is counted)."""
        self.step_times: deque[tuple[int, float]] = deque(maxlen=history)
        """(step index, ``time.time()`` when that step finished) for latency probes."""
        self.stepped = threading.Event()
        """Set after every step, so a renderer can send the new state at once."""

    @property
    def steps(self) -> int:
        """Control steps completed so far."""
        return self._steps

    @property
    def running(self) -> bool:
        """True while the loop thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        """Start the loop thread (idempotent)."""
        if self.running:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="teleop-control", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Ask the loop to stop after the current step and wait for it [s]."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def stats(self) -> LoopStats:
        """A snapshot of the counters."""
        with self._lock:
            n = self._steps
            elapsed = 0.0 if self._t_start is None else self._clock() - self._t_start
            return LoopStats(
                steps=n,
                overruns=self._overruns,
                elapsed=elapsed,
                mean_step_time=self._busy / n if n else 0.0,
                max_step_time=self._max_busy,
                max_lateness=self._max_late,
                error=self._error,
            )

    def _run(self) -> None:
        if self.realtime_priority:
            try:  # round-robin real-time class for this thread only (pid 0 = the caller)
                os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(self.realtime_priority))
            except (OSError, AttributeError) as exc:
                _log.info("no real-time scheduling for the control thread (%s)", exc)
        clock = self._clock
        self._t_start = clock()
        deadline = self._t_start + self.period
        while not self._stop.is_set():
            if self.paused:
                self._stop.wait(self.period)
                deadline = clock() + self.period
                continue
            t0 = clock()
            try:
                self._step()
            except Exception as exc:  # a bug in the step: stop, keep the message for the UI
                _log.exception("control step failed; the real-time loop stops")
                with self._lock:
                    self._error = f"{type(exc).__name__}: {exc}"
                return
            t1 = clock()
            with self._lock:
                self._steps += 1
                self._busy += t1 - t0
                self._max_busy = max(self._max_busy, t1 - t0)
                if t1 > deadline:
                    self._overruns += 1
                    self._max_late = max(self._max_late, t1 - deadline)
            self.step_times.append((self._steps, time.time()))
            self.stepped.set()
            if t1 > deadline:
                deadline = t1  # re-anchor: never burst to catch up
            else:
                self._stop.wait(deadline - t1)
                overslept = clock() - deadline
                if overslept > 0.5 * self.period:
                    # The OS kept this thread asleep well past its deadline: re-anchor
                    # here too, or the next steps would run back to back.
                    deadline += overslept
            deadline += self.period
