"""A real-time loop: one control step per control period, paced against the wall clock.

The browser app runs the session's control step (``Session.step``, Figure 2) in
this loop's own thread, so GUI callbacks never step the simulation and a slow
browser never slows the arm.

Step ``i`` is *due* at the start of its period and must finish by the period's
end, its *deadline*. A step that finishes later is an *overrun*; a period in
which no step even starts (the thread was kept from running for longer than a
period) counts as missed too, so :attr:`LoopStats.overrun_fraction` is the share
of control periods of wall-clock time that lacked an on-time step. After a late
step, or a wake-up more than half a period late, the loop re-anchors its
schedule to now instead of bursting to catch up (a person steering the arm
wants the present, not a fast-forward of the past).
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Iterator

from teleop.errors import ConfigError

__all__ = ["LoopStats", "RealTimeLoop", "StepTiming", "realtime_threads", "request_priority", "request_realtime"]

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


def request_realtime(priority: int) -> bool:
    """Run the calling thread in the round-robin real-time class at ``priority``.

    A real-time thread runs whenever it is ready, ahead of every ordinary
    program (browsers included); Linux keeps 5 % of each CPU for ordinary
    programs (``sched_rt_runtime_us``), so a runaway thread cannot freeze the
    machine. Needs privileges (CAP_SYS_NICE); without them nothing changes and
    the refusal is logged.

    Args:
        priority: 1 (lowest) .. 99.

    Returns:
        True if the calling thread now runs at ``priority``.
    """
    if not 1 <= priority <= 99:
        raise ConfigError(f"real-time priority must be in 1..99, got {priority}")
    try:  # pid 0: the calling thread only
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(priority))
        return True
    except (OSError, AttributeError) as exc:
        _log.info("no real-time scheduling at priority %d for thread %r (%s)",
                  priority, threading.current_thread().name, exc)
        return False


@contextmanager
def realtime_threads(priority: int) -> Iterator[bool]:
    """Threads started inside this block run at real-time ``priority``; the caller is put back after.

    Linux threads inherit their creator's scheduling class, so a server whose
    threads are started in here (viser's event loop, and the pool threads that
    loop starts later) all run real-time, while the calling thread returns to
    what it was (a test runner or a browser launched from it must not inherit).

    Why the server's threads at all, and not just the control thread: every
    thread of the process shares one GIL. An ordinary thread that holds the GIL
    and is then preempted by a busy program (a software-rendering browser) keeps
    the real-time control thread waiting for the GIL until the OS runs it again,
    a priority inversion that the control thread's own priority cannot fix
    (docs/benchmarks.md). Give them a priority below the control thread's.

    Yields:
        True if the calling thread (and so the threads it starts) runs real-time.
    """
    try:
        old_policy = os.sched_getscheduler(0)
        old_param = os.sched_getparam(0)
    except (OSError, AttributeError):
        yield False
        return
    ok = request_realtime(priority)
    try:
        yield ok
    finally:
        if ok:
            try:
                os.sched_setscheduler(0, old_policy, old_param)
            except OSError as exc:  # cannot happen as root; say so if it does
                _log.warning("could not put the calling thread back to its scheduling class (%s)", exc)


class _RunQueueClock:
    """The calling thread's time spent runnable but not running, from Linux's schedstat [s].

    It tells the OS's share of a late wake-up (the thread was ready, another
    one had the CPU) from the share spent blocked on a lock such as the GIL
    (not runnable, so not counted here). NaN where the file does not exist.
    """

    def __init__(self) -> None:
        self._fd: int | None = None
        try:
            self._fd = os.open(f"/proc/self/task/{threading.get_native_id()}/schedstat", os.O_RDONLY)
        except (OSError, AttributeError):
            self._fd = None

    def __call__(self) -> float:
        if self._fd is None:
            return math.nan
        try:
            return int(os.pread(self._fd, 128, 0).split()[1]) * 1e-9
        except (OSError, ValueError, IndexError):
            return math.nan

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


@dataclass(frozen=True)
class StepTiming:
    """Where the time of one control step went (kept only with ``trace=True``).

    All times are on the loop's clock [s]. ``start - due`` is the wake-up's
    lateness: ``queued`` of it the OS kept the thread waiting for a CPU; the rest
    it was blocked, in practice on the GIL held by another thread (or the timer
    fired late). Inside the step, ``end - start - cpu - queued_in_step`` is again
    time blocked (the GIL, or ``session.lock``).
    """

    due: float
    """When the step was planned to start [s]."""
    start: float
    """When it started [s]."""
    end: float
    """When it finished [s]."""
    cpu: float
    """The control thread's CPU time inside the step [s]."""
    queued: float
    """Time runnable but not running between the sleep and ``start`` [s] (NaN: unknown)."""
    queued_in_step: float
    """Time runnable but not running inside the step [s] (NaN: unknown)."""


@dataclass(frozen=True)
class LoopStats:
    """What the loop has done so far."""

    steps: int
    """Control steps run."""
    overruns: int
    """Steps that finished after their period's deadline."""
    elapsed: float
    """Wall-clock time since the loop started [s]."""
    period: float
    """Control period [s]."""
    mean_step_time: float
    """Mean time spent inside one control step [s]."""
    max_step_time: float
    """Longest single control step [s]."""
    max_lateness: float
    """Worst finish time past a step's deadline [s] (0 when never late)."""
    error: str | None
    """The exception that stopped the loop, if any (one line)."""

    @property
    def periods(self) -> int:
        """Control periods of wall-clock time begun since the start (whole periods,
        so that they compare with whole steps)."""
        return math.floor(self.elapsed / self.period) + 1 if self.elapsed > 0 else 0

    @property
    def missed_periods(self) -> int:
        """Periods that lacked an on-time step: overruns plus periods with no step at all
        (the current period's step may still be running: at most one too many)."""
        return max(0, self.periods - (self.steps - self.overruns)) if self.steps else 0

    @property
    def overrun_fraction(self) -> float:
        """Share of control periods without an on-time step, in [0, 1]."""
        return min(1.0, self.missed_periods / self.periods) if self.steps and self.periods > 0 else 0.0


class RealTimeLoop:
    """Calls ``step()`` once per ``period`` in a daemon thread.

    Args:
        step: The control step; called with no arguments from the loop thread.
        period: Control period [s], e.g. ``SimConfig.control_dt``.
        clock: Monotonic clock [s]; injectable for tests.
        history: How many steps' wall times (and timings) to keep for latency
            measurements (about 150 s at 20 Hz: a longer one kept filling,
            and growing the server, for many minutes of a session).
        trace: Keep a :class:`StepTiming` per step in :attr:`timings`.
    """

    def __init__(
        self,
        step: Callable[[], object],
        period: float,
        *,
        clock: Callable[[], float] = time.perf_counter,
        history: int = 3000,
        trace: bool = False,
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
        self._t_end: float | None = None
        self._error: str | None = None
        self.realtime_priority = 0
        """If > 0, the loop thread asks for SCHED_RR at this priority (needs privileges)."""
        self.step_times: deque[tuple[int, float, float]] = deque(maxlen=history)
        """(step index, ``time.time()`` when that step started, and when it finished) for latency probes."""
        self.timings: deque[StepTiming] | None = deque(maxlen=history) if trace else None
        """Per-step timings when built with ``trace=True``, else None."""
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
            end = self._clock() if self._t_end is None else self._t_end  # a stopped loop's time stops
            elapsed = 0.0 if self._t_start is None else end - self._t_start
            return LoopStats(
                steps=n,
                overruns=self._overruns,
                elapsed=elapsed,
                period=self.period,
                mean_step_time=self._busy / n if n else 0.0,
                max_step_time=self._max_busy,
                max_lateness=self._max_late,
                error=self._error,
            )

    def _sleep_until(self, due: float) -> None:
        """Sleep until ``due`` on the loop clock (or until stopped).

        No early wake-up with a busy wait for the last stretch: spinning while
        holding the GIL starves the server's other threads (docs/benchmarks.md).
        """
        wait = due - self._clock()
        if wait > 0:
            self._stop.wait(wait)

    def _run(self) -> None:
        if self.realtime_priority:
            request_realtime(self.realtime_priority)
        queued = _RunQueueClock() if self.timings is not None else None
        self._t_end = None
        try:
            self._loop(queued)
        finally:
            with self._lock:
                self._t_end = self._clock()
            if queued is not None:
                queued.close()

    def _loop(self, queued: _RunQueueClock | None) -> None:
        clock = self._clock
        period = self.period
        self._t_start = due = clock()
        q0 = queued() if queued is not None else math.nan
        while not self._stop.is_set():
            t0 = clock()
            q1 = queued() if queued is not None else math.nan
            c0 = time.thread_time() if queued is not None else 0.0
            try:
                self._step()
            except Exception as exc:  # a bug in the step: stop, keep the message for the UI
                _log.exception("control step failed; the real-time loop stops")
                with self._lock:
                    self._error = f"{type(exc).__name__}: {exc}"
                return
            t1 = clock()
            deadline = due + period  # fixed when the step was planned: no re-anchoring moves it
            with self._lock:
                self._steps += 1
                self._busy += t1 - t0
                self._max_busy = max(self._max_busy, t1 - t0)
                if t1 > deadline:
                    self._overruns += 1
                self._max_late = max(self._max_late, t1 - deadline)
            if self.timings is not None and queued is not None:
                q2 = queued()
                self.timings.append(StepTiming(due, t0, t1, time.thread_time() - c0, q1 - q0, q2 - q1))
            wall = time.time()
            self.step_times.append((self._steps, wall - (t1 - t0), wall))
            self.stepped.set()
            # The next step: at the deadline; right away after a late step (one step,
            # never a burst); and a period after this one started if the OS woke
            # this thread more than half a period late, or the next two would run
            # back to back.
            woke_late = t0 - (deadline - period) > 0.5 * period
            due = max(deadline, t1, t0 + period if woke_late else deadline)
            if queued is not None:
                q0 = queued()
            self._sleep_until(due)
