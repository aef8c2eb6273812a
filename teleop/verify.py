"""``teleop replay --verify``: re-simulate a recording bit for bit.

The same :meth:`teleop.sim.ArmSim.step`, the same action per step, the recorded
post-reset state restored at every trial start (a reset draws a random peg
jitter, which replay must not draw again); it reports the largest deviation of
qpos from the recorded ``/state``, exactly 0 on the same MuJoCo version and
machine. Trials are independent given their start states, so they are
re-simulated in parallel processes.
"""

from __future__ import annotations

import functools
import logging
import math
import multiprocessing
import os
import pickle
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Sequence

import mujoco
import numpy as np

from teleop.errors import ConfigError, RecordingError
from teleop.paths import scene_path
from teleop.replay import (STATE_SPEC, check_model, integration_size, sim_config_of)

if TYPE_CHECKING:
    from teleop.recording import Recording
    from teleop.sim import ArmSim, SimConfig

_log = logging.getLogger(__name__)

__all__ = ["VerifyResult", "verify"]


@dataclass(frozen=True)
class VerifyResult:
    """The outcome of :func:`verify`."""

    path: Path
    """The recording."""
    steps: int
    """Control steps re-simulated."""
    compared: int
    """Steps whose qpos was compared with the recorded /state."""
    trials: int
    """Trials (segments starting at a recorded state) re-simulated."""
    max_deviation: float
    """Largest |qpos − recorded qpos| over every compared step and coordinate."""
    worst_step: int | None
    """Session step of the largest deviation (None when it is 0)."""
    sim_seconds: float
    """Simulated time re-simulated [s]."""
    wall_seconds: float
    """Wall time of the re-simulation, reading included [s]."""
    resim_seconds: float
    """Wall time of the re-simulation alone [s]."""
    jobs: int
    """Processes used."""
    truncated: bool
    """The file was cut off (a crash); its prefix was verified."""
    skipped: int
    """Steps not compared: the last step of an ``unstable`` trial (its recorded state
    is already the reset one) and steps whose /state was cut off."""

    @property
    def speed(self) -> float:
        """Simulated seconds per wall second (reading included)."""
        return self.sim_seconds / self.wall_seconds if self.wall_seconds > 0 else math.inf

    @property
    def exact(self) -> bool:
        return self.max_deviation == 0.0 and self.compared > 0


@dataclass(frozen=True)
class _Segment:
    state: np.ndarray
    controller: np.ndarray
    actions: np.ndarray  # (n, 3)
    expected: np.ndarray  # (n, nq), NaN rows where nothing is compared
    compare: np.ndarray  # (n,) bool
    step_ids: np.ndarray  # (n,)


_WORKER_SIM: dict[tuple[str, str], ArmSim] = {}


def _worker_sim(model_path: str, sim_config: SimConfig, visual: bool = False) -> ArmSim:
    """This process's simulator for re-simulation, loaded once; without what only draws
    unless ``visual`` (the same physics, ~5 % faster: ``load_model``)."""
    from teleop.sim import ArmSim

    key = (model_path, repr(sim_config), visual)
    sim = _WORKER_SIM.get(key)
    if sim is None:
        sim = _WORKER_SIM[key] = ArmSim(model_path, sim_config, visual=visual)
    return sim


def _start_segment(sim: ArmSim, seg: _Segment) -> None:
    """Put ``sim`` in the recorded start state of ``seg`` (physics and controller)."""
    m, d = sim.model, sim.data
    mujoco.mj_setState(m, d, seg.state, STATE_SPEC)
    # The live session ran mj_forward on this state too (ArmSim.reset, or
    # Session.start_recording): the controller reads the derived kinematics.
    mujoco.mj_forward(m, d)
    sim.set_controller_state(seg.controller)


def _resimulate(model_path: str, sim_config: SimConfig, seg: _Segment, visual: bool = False) -> tuple[float, int]:
    """Re-simulate one segment; returns (max deviation, index of it in the segment)."""
    sim = _worker_sim(model_path, sim_config, visual)
    m, d = sim.model, sim.data
    _start_segment(sim, seg)
    n = len(seg.actions)
    out = np.empty((n, m.nq))
    step = sim.step
    qpos = d.qpos
    for i in range(n):
        step(seg.actions[i])
        out[i] = qpos
    if not seg.compare.any():
        return 0.0, -1
    dev = np.abs(out[seg.compare] - seg.expected[seg.compare]).max(axis=1)
    j = int(np.argmax(dev))
    return float(dev[j]), int(np.flatnonzero(seg.compare)[j])


_VERIFY_TOPICS = frozenset({"/inputs", "/state", "/events"})
"""What re-simulation reads: the actions, the states to compare with, the trial starts and ends (not /step)."""


def _segments(rec: Recording, nq: int) -> tuple[list[_Segment], int]:
    """The recording as re-simulation segments, one per trial; and the count of steps not compared.

    Each segment starts at its recorded ``trial_start`` state (the first may start at
    the initial state). Works on the raw messages, with one array conversion per
    segment, so that reading costs little next to the physics.

    Raises:
        RecordingError: Steps out of order, a trial without its start state, malformed fields.
    """
    name = str(rec.path)
    n_int = integration_size(rec)
    try:
        starts: dict[int, dict[str, Any]] = {}
        unstable: set[int] = set()
        for m in rec.events:
            d = m.data
            kind = d.get("kind")
            if kind == "trial_start":
                starts[int(d["trial"])] = d
            elif kind == "trial_end":
                (unstable.add if d.get("outcome") == "unstable" else unstable.discard)(int(d["trial"]))
        qpos_of = {int(m.data["step"]): m.data["qpos"] for m in rec.states}
        inputs = [m.data for m in rec.inputs]
        if any("trial" not in d for d in inputs):
            # "trial" is optional in /inputs; /step names it too (read only when needed).
            from teleop.recording import read_recording

            steps = rec.steps or read_recording(rec.path, topics=("/step",)).steps
            trial_of = {int(m.data["step"]): int(m.data.get("trial", 0)) for m in steps}
            inputs = [d if "trial" in d else {**d, "trial": trial_of.get(int(d["step"]), 0)} for d in inputs]
        segs: list[_Segment] = []
        skipped = 0
        start = (rec.initial_state[:n_int].copy(), rec.initial_state[n_int:].copy())
        cur: list[dict[str, Any]] = []
        last = -1

        def close() -> None:
            nonlocal skipped
            if not cur:
                return
            n = len(cur)
            ids = [int(d["step"]) for d in cur]
            expected = np.full((n, nq), np.nan)
            compare = np.zeros(n, dtype=bool)
            rows, values = [], []
            end_unstable = int(cur[-1]["trial"]) in unstable
            for j, i in enumerate(ids):
                q = qpos_of.get(i)
                # The last step of an unstable trial: its recorded state is already the reset one.
                if q is None or len(q) != nq or (end_unstable and j == n - 1):
                    skipped += 1
                    continue
                rows.append(j)
                values.append(q)
            if rows:
                expected[rows] = np.array(values, dtype=np.float64)  # null (non-finite) becomes NaN
                compare[rows] = True
            actions = np.array([d["a"] for d in cur], dtype=np.float64)
            segs.append(_Segment(start[0], start[1], actions, expected, compare, np.array(ids)))

        for d in inputs:
            i = int(d["step"])
            if i <= last:
                raise RecordingError(f"{name!r}: control steps out of order ({last} then {i})")
            last = i
            if d["reset"]:
                close()
                cur = []
                ev = starts.get(int(d["trial"]))
                if ev is not None:
                    start = (np.asarray(ev["state"], dtype=np.float64),
                             np.asarray(ev["controller"], dtype=np.float64))
                elif segs:  # only the very first trial may start from the initial state alone
                    raise RecordingError(f"{name!r}: trial {d['trial']} has no trial_start state; cannot re-simulate")
            cur.append(d)
        close()
    except RecordingError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise RecordingError(f"{name!r} is not a usable session recording: missing or malformed "
                             f"field ({type(exc).__name__}: {exc})") from None
    return segs, skipped


def _fork_map(fn: Callable[[Any], Any], items: Sequence[Any], jobs: int) -> list[Any]:
    """``[fn(x) for x in items]`` in this process and ``jobs - 1`` forked children.

    Every process takes the next item from a counter in shared memory, so they
    share the work however long each item takes, and this process works too
    instead of waiting. The children inherit ``fn`` and ``items`` (nothing is
    pickled on the way out) and send their results back through a pipe. Items a
    child took but did not deliver (it died) are computed here.

    Raises:
        Exception: Whatever ``fn`` raised, in this process or (re-raised here) in a child.
    """
    counter = multiprocessing.RawValue("l", 0)
    lock = multiprocessing.Lock()

    def work() -> list[tuple[int, Any]]:
        out = []
        while True:
            with lock:
                i = counter.value
                counter.value = i + 1
            if i >= len(items):
                return out
            out.append((i, fn(items[i])))

    children = []
    for _ in range(jobs - 1):
        read_fd, write_fd = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: work, report, and leave without running the parent's exit handlers
            code = 0
            try:
                os.close(read_fd)
                try:
                    payload = pickle.dumps((True, work()))
                except Exception as exc:  # noqa: BLE001 - handed to the parent, which raises it
                    payload = pickle.dumps((False, exc))
                with os.fdopen(write_fd, "wb") as f:
                    f.write(payload)
            except BaseException:  # noqa: BLE001 - nothing may escape a forked child
                code = 1
            finally:
                os._exit(code)
        os.close(write_fd)
        children.append((pid, read_fd))
    reports = []
    try:
        results = dict(work())
    finally:  # wait for the children even if this process's share failed
        for pid, read_fd in children:
            with os.fdopen(read_fd, "rb") as f:
                reports.append(f.read())
            os.waitpid(pid, 0)
    for blob in reports:
        try:
            ok, payload = pickle.loads(blob)
        except Exception:  # noqa: BLE001 - the child died before it reported
            continue
        if not ok:
            raise payload
        results.update(payload)
    return [results[i] if i in results else fn(items[i]) for i in range(len(items))]


def verify(path: str | Path, model_path: str | Path | None = None, *, jobs: int | None = None) -> VerifyResult:
    """Re-simulate a recording and compare every qpos with the recorded one.

    Args:
        path: The ``.mcap`` file.
        model_path: The scene it was recorded with; None for the built-in one.
        jobs: Processes to spread the trials over; None uses every core.

    Returns:
        The deviation and speed; ``max_deviation == 0`` on the same MuJoCo and machine.

    Raises:
        RecordingError: Not a recording, damaged, incompatible, a different model,
            or a state that does not fit the model (one line).
    """
    from teleop.recording import read_recording

    t0 = time.perf_counter()
    rec = read_recording(path, topics=_VERIFY_TOPICS)
    check_model(rec, model_path)
    name = str(rec.path)
    sim_config = sim_config_of(rec)
    mp = str(model_path) if model_path is not None else str(scene_path())
    try:
        sim = _worker_sim(mp, sim_config)
    except ConfigError as exc:
        raise RecordingError(f"{name!r}: its settings do not fit the model: {exc}") from None
    need = mujoco.mj_stateSize(sim.model, STATE_SPEC)
    n_int = integration_size(rec)
    if n_int != need:
        raise RecordingError(f"{name!r}: recorded state has {n_int} numbers, "
                             f"the model's integration state {need}")
    segs, skipped = _segments(rec, sim.model.nq)
    for seg in segs:
        if seg.state.size != need or seg.controller.shape != (4,):
            raise RecordingError(f"{name!r}: a trial_start state does not fit the model")
    n_jobs = max(1, min(jobs or (os.cpu_count() or 1), len(segs)))
    t1 = time.perf_counter()
    # Longest segments first, so no process is left with a long one at the end.
    order = sorted(range(len(segs)), key=lambda i: -len(segs[i].actions))
    by_length = [segs[i] for i in order]
    resim = functools.partial(_resimulate, mp, sim_config)
    if n_jobs == 1:
        done = [resim(seg) for seg in by_length]
    elif "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1:
        # fork is fast (the children inherit the loaded model and the segments) but
        # unsafe in a process with other threads (a lock held at the fork stays held).
        done = _fork_map(resim, by_length, n_jobs)
    else:
        ctx = multiprocessing.get_context("forkserver" if "forkserver" in multiprocessing.get_all_start_methods()
                                          else "spawn")
        try:
            with ProcessPoolExecutor(n_jobs, mp_context=ctx) as pool:
                done = list(pool.map(resim, by_length))
        except BrokenProcessPool:  # workers could not start (e.g. no importable __main__)
            n_jobs = 1
            done = [resim(seg) for seg in by_length]
    results: list[tuple[float, int]] = [(0.0, -1)] * len(segs)
    for i, r in zip(order, done):
        results[i] = r
    # That ran without the geoms that only draw. Their absence changes nothing in
    # MuJoCo's physics, but a deviation reported must never be its doing: a trial
    # that deviates runs again on the model with everything.
    for i, (dev, _) in enumerate(results):
        if dev != 0:  # NaN too
            results[i] = _resimulate(mp, sim_config, segs[i], visual=True)
    t2 = time.perf_counter()
    worst, worst_step = 0.0, None
    for seg, (dev, j) in zip(segs, results):
        if dev > worst or (math.isnan(dev) and not math.isnan(worst)):
            worst, worst_step = dev, int(seg.step_ids[j])
    n_steps = sum(len(s.actions) for s in segs)
    return VerifyResult(
        path=rec.path, steps=n_steps, compared=sum(int(s.compare.sum()) for s in segs),
        trials=len(segs), max_deviation=worst, worst_step=worst_step,
        sim_seconds=n_steps * sim_config.control_dt, wall_seconds=time.perf_counter() - t0,
        resim_seconds=t2 - t1, jobs=n_jobs, truncated=rec.truncated, skipped=skipped,
    )
