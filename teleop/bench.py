"""Benchmarks behind ``teleop bench``; each prints a ratio to a baseline measured in the same run.

``teleop bench ship`` times the default reproduction of Figure 3 (cases ``sac``
and ``two_phase``, 10 runs x 1000 trials, the 1000 seed trials of every
two-phase run included) with the compiled kernel, then measures the
straightforward per-step Python implementation of the same algorithm
(:func:`teleop.tasks.ship.run_reference`: TileCoder + SupervisedActorCritic +
VisitationGain/TrialSchedule, bit-identical results) on a small subset, and
prints decisions per second of both and their ratio. One decision is one step
of Figure 2 (25 Euler steps of Eq. 3 plus one learning update).
"""

from __future__ import annotations

import functools
import hashlib
import math
import multiprocessing
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import mujoco
import numpy as np

from teleop.errors import ConfigError
from teleop.paths import scene_path
from teleop.recording.writer import Recorder
from teleop.replay import STATE_SPEC
from teleop.verify import _Segment, _start_segment, _worker_sim
from teleop.sim import SimConfig
from teleop.tasks import ship

__all__ = ["BENCHMARKS", "PegBench", "ShipBench", "bench_peg", "bench_recording_overhead", "bench_replay", "bench_ship",
           "main"]


@dataclass(frozen=True)
class ShipBench:
    """Measured speeds of the ship experiment."""

    warmup_s: float
    """Wall time of the first kernel call (loads or compiles the numba cache) [s]."""
    full_wall_s: float
    """Wall time of the full reproduction with the kernel [s]."""
    full_decisions: int
    """Decisions in the full reproduction."""
    kernel_subset_dps: float
    """Kernel decisions per second on the subset (one thread, best of 5)."""
    reference_subset_dps: float
    """Per-step Python decisions per second on the same subset."""
    subset_decisions: int
    """Decisions in the subset."""

    @property
    def full_dps(self) -> float:
        """Kernel decisions per second over the full reproduction (all threads)."""
        return self.full_decisions / self.full_wall_s

    @property
    def ratio_subset(self) -> float:
        """Kernel / reference decisions per second on the same subset (one thread each)."""
        return self.kernel_subset_dps / self.reference_subset_dps

    @property
    def ratio_full(self) -> float:
        """Full-run kernel (threads) / reference decisions per second."""
        return self.full_dps / self.reference_subset_dps

    @property
    def reference_full_estimate_s(self) -> float:
        """Estimated wall time of the full reproduction with the per-step Python version [s]."""
        return self.full_decisions / self.reference_subset_dps


def bench_ship(
    *,
    runs: int = 10,
    trials: int = 1000,
    subset_trials: int = 60,
    subset_seed_trials: int = 60,
    seed: int = 0,
) -> ShipBench:
    """Measures the kernel on the full reproduction and both implementations on a subset.

    The subset is run 0 of ``sac`` for ``subset_trials`` trials plus run 0 of
    ``two_phase`` with ``subset_seed_trials`` seed trials and ``subset_trials``
    RL trials, so it contains both supervised and autonomous decisions.

    Args:
        runs: Runs per case of the full reproduction.
        trials: RL trials per run of the full reproduction.
        subset_trials: RL trials per case of the subset.
        subset_seed_trials: Seed trials of the subset's two-phase run.
        seed: Master seed.

    Returns:
        The measurements.
    """
    config = ship.ShipConfig()
    t0 = time.perf_counter()
    ship.run_case(config, "sac", 0, 1, seed)
    warmup = time.perf_counter() - t0

    t0 = time.perf_counter()
    res = ship.run_experiment(config, ["sac", "two_phase"], runs, trials, seed)
    full_wall = time.perf_counter() - t0
    full_dec = sum(int(r.decisions.sum()) for rs in res.cases.values() for r in rs)

    small = ship.ShipConfig(n_seed_trials=subset_seed_trials)
    kernel_s = reference_s = 0.0
    n_dec = 0
    for case in ("sac", "two_phase"):
        # The kernel's share of the subset takes milliseconds: best of 5 against timer noise.
        best = float("inf")
        for _ in range(5):
            t0 = time.perf_counter()
            k = ship.run_case(small, case, 0, subset_trials, seed)
            best = min(best, time.perf_counter() - t0)
        kernel_s += best
        t0 = time.perf_counter()
        r = ship.run_reference(small, case, 0, subset_trials, seed)
        reference_s += time.perf_counter() - t0
        n_dec += int(r.decisions.sum())
        if int(k.decisions.sum()) != int(r.decisions.sum()):  # same work, or the ratio means nothing
            raise RuntimeError(f"bench ship: kernel and reference disagree on {case}")
    return ShipBench(
        warmup_s=warmup,
        full_wall_s=full_wall,
        full_decisions=full_dec,
        kernel_subset_dps=n_dec / kernel_s,
        reference_subset_dps=n_dec / reference_s,
        subset_decisions=n_dec,
    )


def _print_ship(b: ShipBench, runs: int, trials: int) -> None:
    print(f"teleop bench ship: sac + two_phase, {runs} runs x {trials} trials (+ seed trials)")
    print(f"  kernel warm-up (numba cache load/compile): {b.warmup_s:.2f} s")
    print(
        f"  kernel, full reproduction: {b.full_wall_s:.2f} s wall, {b.full_decisions} decisions, "
        f"{b.full_dps:,.0f} decisions/s"
    )
    print(f"  subset ({b.subset_decisions} decisions, same work in both, one thread):")
    print(f"    kernel    {b.kernel_subset_dps:12,.0f} decisions/s")
    print(f"    reference {b.reference_subset_dps:12,.0f} decisions/s (per-step Python: TileCoder + learner + gain)")
    print(f"    ratio     {b.ratio_subset:12,.1f}x")
    print(
        f"  full reproduction vs reference: {b.ratio_full:,.1f}x "
        f"(reference would take about {b.reference_full_estimate_s:.0f} s)"
    )


@dataclass(frozen=True)
class PegBench:
    """Measured speeds of a headless peg session against raw ``mj_step``."""

    control_steps: int
    """Control steps per timed run."""
    substeps: int
    """Physics steps per control step."""
    session_pps: float
    """Physics steps per second inside a learning session (best of the repeats)."""
    raw_pps: float
    """Physics steps per second of raw ``mj_step`` on the same model and controls."""
    control_dt: float
    """Control period [s]."""
    session_pps_median: float = float("nan")
    """Physics steps per second inside the session, median of the repeats."""
    raw_pps_median: float = float("nan")
    """Raw ``mj_step`` physics steps per second, median of the repeats."""
    repeats: int = 1
    """Alternating (session, raw) runs measured."""

    @property
    def ratio(self) -> float:
        return self.session_pps / self.raw_pps

    @property
    def realtime(self) -> float:
        """Simulated seconds per wall second inside the session."""
        return self.session_pps * self.control_dt / self.substeps


def bench_peg(control_steps: int = 1500, repeats: int = 5, seed: int = 0) -> PegBench:
    """A headless session against raw ``mj_step`` on the same physics.

    The session runs with the scripted supervisor, k from the visitation
    histogram, learning and exploration on. The baseline replays the controls the
    session set, from the same start state and with the same trial resets (the
    recorded post-reset states), through bare ``mj_step``: the same physics bit
    for bit, without the Python around it. The two alternate; best of ``repeats``
    (what the machine can do between interruptions, as ``timeit`` reports), and
    the medians (what a run typically gets on a shared machine).
    """
    import mujoco
    import numpy as np

    from teleop.session import Session, SessionConfig
    from teleop.supervisors import ScriptedSupervisor
    from teleop.tasks.peg import peg_session

    spec = mujoco.mjtState.mjSTATE_INTEGRATION

    def session_run() -> tuple[float, np.ndarray, np.ndarray, dict[int, np.ndarray], Session]:
        # As `teleop run` builds it: without what only draws (the same physics).
        session = peg_session(SessionConfig(slot="random", k="auto", seed=seed), visual=False)
        sim = session.task.sim
        session.set_supervisor(ScriptedSupervisor(session.task.geometry, sim.config))
        for _ in range(200):  # warm caches and the learner's tables
            session.step()
        d = sim.data
        start = sim.integration_state()
        ctrls = np.empty((control_steps, d.ctrl.size))
        resets: dict[int, np.ndarray] = {}
        t0 = time.perf_counter()
        for i in range(control_steps):
            record = session.step()
            ctrls[i] = d.ctrl  # as set for this step (after a reset: the keyframe's, replaced by the reset state)
            if record.outcome is not None:
                resets[i + 1] = sim.integration_state()
        elapsed = time.perf_counter() - t0
        return elapsed, start, ctrls, resets, session

    def raw_run(model, start, ctrls, resets, n_sub: int) -> float:
        data = mujoco.MjData(model)
        mujoco.mj_setState(model, data, start, spec)
        t0 = time.perf_counter()
        for i, c in enumerate(ctrls):
            if i in resets:
                mujoco.mj_setState(model, data, resets[i], spec)
            data.ctrl[:] = c
            mujoco.mj_step(model, data, n_sub)
        return time.perf_counter() - t0

    sessions, raws = [], []
    n_sub = dt = 0
    for _ in range(repeats):
        elapsed, start, ctrls, resets, session = session_run()
        sim = session.task.sim
        model, n_sub, dt = sim.model, sim.n_substeps, sim.config.control_dt
        sessions.append(elapsed)
        raws.append(raw_run(model, start, ctrls, resets, n_sub))
    physics = control_steps * n_sub
    return PegBench(control_steps, n_sub, physics / min(sessions), physics / min(raws), dt,
                    physics / float(np.median(sessions)), physics / float(np.median(raws)), repeats)


def _print_peg(b: PegBench) -> None:
    med_rt = b.session_pps_median * b.control_dt / b.substeps
    print(f"teleop bench peg: learning session (scripted supervisor, histogram k, exploration) vs raw mj_step,"
          f" {b.control_steps} control steps x {b.substeps} physics steps, best (median) of {b.repeats}")
    print(f"  raw mj_step        {b.raw_pps:10,.0f} physics steps/s  (median {b.raw_pps_median:,.0f})")
    print(f"  session            {b.session_pps:10,.0f} physics steps/s  (median {b.session_pps_median:,.0f})")
    print(f"  ratio              {b.ratio:10.2f}   (median {b.session_pps_median / b.raw_pps_median:.2f})   aim >= 0.6")
    print(f"  real-time factor   {b.realtime:10.0f}x  (median {med_rt:.0f}x)   aim >= 100x")


def _print_replay(r: dict[str, float]) -> None:
    print(f"teleop bench replay: scripted session, {int(r['steps'])} steps per run, "
          f"medians of {int(r['repeats'])} alternating runs (plain, recording); --verify: medians of 5")
    print(f"  session step, wall:  plain {r['step_us_plain']:5.0f} us, recording {r['step_us_recording']:5.0f} us,"
          f" ratio {r['recording_ratio']:.3f}x (+{100 * (r['recording_ratio'] - 1):.1f} %;"
          f" fastest runs {r['recording_ratio_best']:.3f}x; pairs {r['recording_ratio_pairs_min']:.2f}"
          f"-{r['recording_ratio_pairs_max']:.2f}x)   target <= 1.10x")
    print(f"  session step, CPU:   plain {r['cpu_us_plain']:5.0f} us, recording {r['cpu_us_recording']:5.0f} us,"
          f" ratio {r['cpu_ratio']:.3f}x (+{100 * (r['cpu_ratio'] - 1):.1f} %): control thread"
          f" {r['control_us_recording'] - r['control_us_plain']:+.0f} us, writer thread {r['writer_us']:.0f} us")
    print(f"  --verify, 1 process:  {r['verify_speed_1']:5.0f}x real time, fastest run"
          f" {r['verify_speed_1_best']:.0f}x (sim-s per wall-s, reading included)")
    print(f"  --verify, {int(r['jobs'])} processes: {r['verify_speed_all']:5.0f}x real time, fastest run"
          f" {r['verify_speed_all_best']:.0f}x (re-simulation alone {r['verify_resim_speed_all']:.0f}x;"
          f" reading {r['verify_read_ms']:.0f} ms; a fresh process first loads the model,"
          f" {r['model_load_ms']:.0f} ms)   target >= 200x")
    print(f"  one core, per CPU-s:  re-simulation {r['verify_speed_cpu']:.0f}x, its physics alone "
          f"{r['physics_speed_cpu']:.0f}x (the controller is {100 * r['controller_share']:.0f} % of it)")
    print(f"  the machine's ceiling: the physics alone in {int(r['jobs'])} processes {r['physics_speed_all']:.0f}x,"
          f" fastest run {r['physics_speed_all_best']:.0f}x (recorded ctrl, no controller, nothing read);"
          f" --verify reaches {r['verify_speed_all'] / r['physics_speed_all']:.2f} of it")
    print(f"  max |qpos deviation|: {r['max_deviation']:.3g}")
    extra = r["writer_work_scene_us"] - r["writer_work_us"]
    print(f"  writer's work per step (this thread, fastest of 5): {r['writer_work_us']:.0f} us; with the Foxglove"
          f" scene channels {r['writer_work_scene_us']:.0f} us, +{extra:.0f} us ="
          f" +{100 * extra / r['cpu_us_plain']:.1f} % of a plain step's CPU")


BENCHMARKS = ("ship", "peg", "replay", "env", "sweep")
"""The benchmarks of the headless core; ``teleop bench web`` and ``soak`` live in ``web/``."""


def main(which: str) -> int:
    """Run one benchmark of the headless core and print its ratio to the baseline."""
    if which == "ship":
        _print_ship(bench_ship(), 10, 1000)
    elif which == "peg":
        _print_peg(bench_peg())
    elif which == "replay":
        _print_replay(bench_replay())
    elif which == "env":
        from teleop.envs._gym import require_gymnasium
        from teleop.envs.bench import bench_env, print_env

        require_gymnasium("teleop bench env")
        print_env(bench_env())
    elif which == "sweep":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise ConfigError("bench sweep runs on Ray, which is not installed: pip install -e '.[sweep]'")
        from teleop.sweep.bench import main as sweep_main

        return sweep_main()
    else:
        raise ConfigError(f"unknown benchmark {which!r}; valid: {', '.join(BENCHMARKS)}")
    return 0


# ---------------------------------------------------------------- recording and replay

def _physics_alone(model_path: str, sim_config: SimConfig, item: tuple[_Segment, np.ndarray, np.ndarray]) -> bool:
    """Re-simulate one segment with its recorded ``ctrl`` (``item`` = segment, the ctrl
    the controller set at each step, the final qpos), without the controller: the
    physics alone. Returns whether it ended in the same state."""
    seg, ctrl, end = item
    sim = _worker_sim(model_path, sim_config)
    m, d = sim.model, sim.data
    mujoco.mj_setState(m, d, seg.state, STATE_SPEC)
    mujoco.mj_forward(m, d)
    for c in ctrl:
        d.ctrl[:] = c
        mujoco.mj_step(m, d, sim.n_substeps)
    return bool(np.array_equal(d.qpos, end))


def _controller_and_physics(model_path: str, sim_config: SimConfig, segs: list[_Segment]
                            ) -> tuple[float, float, list[tuple[_Segment, np.ndarray, np.ndarray]]]:
    """CPU time [s] of re-simulating ``segs`` as :func:`verify` does, and of the physics alone.

    The first pass is :func:`_resimulate`'s loop (``ArmSim.step``: the controller,
    then ``mj_step``) and keeps the ``ctrl`` the controller set at every step. The
    second restores the same start states and only sets those ``ctrl`` before each
    ``mj_step`` (:func:`_physics_alone`): the very same trajectory without the
    controller's Python (checked: both passes end in the same states; NaN times if
    not). Also returns the items for :func:`_physics_alone`.
    """
    sim = _worker_sim(model_path, sim_config)
    m, d = sim.model, sim.data
    items = []
    c0 = time.process_time()
    for seg in segs:
        _start_segment(sim, seg)
        ctrl = np.empty((len(seg.actions), m.nu))
        for i, a in enumerate(seg.actions):
            sim.step(a)
            ctrl[i] = d.ctrl
        items.append((seg, ctrl, d.qpos.copy()))
    full = time.process_time() - c0
    c0 = time.process_time()
    same = all([_physics_alone(model_path, sim_config, item) for item in items])
    physics = time.process_time() - c0
    return (full, physics, items) if same else (math.nan, math.nan, items)


def bench_replay(*, trials: int = 4, repeats: int = 30, verify_trials: int = 8, verify_repeats: int = 5,
                 seed: int = 0, directory: str | Path | None = None) -> dict[str, float]:
    """``teleop bench replay``: what recording costs a session, and how fast ``--verify`` is.

    Recording overhead: the same headless session (scripted supervisor, same
    seed, so the very same steps) is run ``repeats`` times without and with
    recording, alternating (against drift of the machine's load); the ratio of
    the median step times is the overhead. Many short pairs rather than a few
    long ones: on a shared machine the speed of the same run drifts by 10-20 %
    within seconds, which a median over many alternations cancels. Wall time (the writer thread runs
    concurrently) is what a session sees but is noisy on a shared machine;
    process CPU time (both threads) is the steadier measure of the same cost.
    It is split into the control thread's CPU time and the rest (the writer thread).

    Verify speed: re-simulating a recording of ``verify_trials`` trials, in one process and in
    every core, as simulated seconds per wall second (reading included; the median
    and the fastest of ``verify_repeats`` alternating runs: the fastest is what the
    software does when others leave the machine alone), with the time of reading
    the file and laying out the trials. The model is loaded once per process (``teleop replay --verify`` pays
    that too; the medians do not, it is reported apart). Then, in this process,
    the CPU time of the re-simulation alone and of its physics alone (``mj_step``
    on the same controls, without the controller), fastest of 3: the speed of one
    free core, and the ceiling that physics sets. And that physics alone in as many
    processes as ``--verify`` uses, alternating with the verify runs (wall time, median
    and fastest): the machine's ceiling for ``--verify``.

    Returns:
        ``step_us_plain``/``step_us_recording``/``recording_ratio`` (wall; the ratio of
        the fastest runs ``recording_ratio_best``, the range over alternating pairs
        ``recording_ratio_pairs_min``/``_max``),
        ``cpu_us_plain``/``cpu_us_recording``/``cpu_ratio`` (process CPU),
        ``control_us_plain``/``control_us_recording`` (control-thread CPU),
        ``writer_us`` (the rest of the process CPU, per step), ``verify_speed_1``,
        ``verify_speed_all`` (and their fastest, ``_best``), ``verify_resim_speed_all``, ``verify_read_ms``,
        ``verify_speed_cpu`` (re-simulation per CPU second), ``physics_speed_cpu``
        (its physics alone), ``physics_speed_all`` (and ``_best``: the physics alone in
        ``jobs`` processes, wall), ``controller_share`` (of the re-simulation's CPU time),
        ``model_load_ms``, ``jobs``, ``max_deviation``, ``steps`` (per overhead run), ``repeats``,
        ``writer_work_us``/``writer_work_scene_us`` (:func:`_scene_work`)
        [µs per step, x real time].
    """
    from teleop.recording import read_recording
    from teleop.recording.session import start_recording, stop_recording
    from teleop.replay import sim_config_of
    from teleop.verify import _VERIFY_TOPICS, _fork_map, _segments, _worker_sim, verify
    from teleop.session import SessionConfig
    from teleop.supervisors import ScriptedSupervisor
    from teleop.tasks.peg import peg_session

    def one(path: Path | None, n_trials: int = trials) -> tuple[float, float, float, int]:
        s = peg_session(SessionConfig(slot="upper", seed=seed))
        s.set_supervisor(ScriptedSupervisor(s.task.geometry, s.task.sim.config))
        if path is not None:
            start_recording(s, path)
        w0, c0, th0 = time.perf_counter(), time.process_time(), time.thread_time()
        for _ in range(n_trials):
            s.run_trial()
        th = time.thread_time() - th0
        if path is not None:
            # Counted in: the writer's work still queued (the last chunk's compression)
            # is part of what recording these steps costs.
            stop_recording(s)
        w, c, n = time.perf_counter() - w0, time.process_time() - c0, s.steps
        return w / n * 1e6, c / n * 1e6, th / n * 1e6, n

    plain, recorded = [], []
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        for rep in range(repeats):
            plain.append(one(None))
            recorded.append(one(Path(tmp) / f"bench{rep}.mcap"))
        v_file = Path(tmp) / "verify.mcap"
        one(v_file, verify_trials)
        rec = read_recording(v_file, topics=_VERIFY_TOPICS)
        mp, sim_config = str(scene_path()), sim_config_of(rec)
        segs, _ = _segments(rec, _worker_sim(mp, sim_config).model.nq)
        split = [_controller_and_physics(mp, sim_config, segs)]
        # The machine's ceiling for --verify: the physics alone (recorded ctrl, no
        # controller, nothing read) in as many processes, longest trials first.
        items = sorted(split[0][2], key=lambda it: -len(it[1]))
        physics_alone = functools.partial(_physics_alone, mp, sim_config)
        v1s, vas, ceiling = [], [], []
        for _ in range(verify_repeats):
            v1s.append(verify(v_file, jobs=1))
            vas.append(verify(v_file))
            t0 = time.perf_counter()
            forkable = "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1
            same = all(_fork_map(physics_alone, items, vas[-1].jobs if forkable else 1))
            ceiling.append(vas[-1].sim_seconds / (time.perf_counter() - t0) if same else math.nan)
        split += [_controller_and_physics(mp, sim_config, segs) for _ in range(2)]
        scene_work = _scene_work(read_recording(v_file), Path(tmp))
        from teleop.sim import ArmSim

        t0 = time.perf_counter()
        ArmSim(mp, sim_config, visual=False)  # what a fresh process pays once; the medians above do not
        model_ms = 1e3 * (time.perf_counter() - t0)
    med = lambda xs: float(np.median(xs))  # noqa: E731
    pw, rw = med([x[0] for x in plain]), med([x[0] for x in recorded])
    pc, rc = med([x[1] for x in plain]), med([x[1] for x in recorded])
    best = min(x[0] for x in recorded) / min(x[0] for x in plain)
    pairs = [r[0] / p[0] for p, r in zip(plain, recorded)]  # each recording run over the plain run before it
    sim_s = v1s[0].sim_seconds
    # The fastest of the three: on a shared machine a median of a few sub-second CPU
    # times still carries others' load (the controller's share came out negative).
    full, physics = min(x[0] for x in split), min(x[1] for x in split)
    return {
        "steps": float(plain[0][3]), "repeats": float(repeats), "step_us_plain": pw, "step_us_recording": rw, "recording_ratio": rw / pw,
        "recording_ratio_best": best, "recording_ratio_pairs_min": min(pairs),
        "recording_ratio_pairs_max": max(pairs),
        "cpu_us_plain": pc, "cpu_us_recording": rc, "cpu_ratio": rc / pc,
        "control_us_plain": med([x[2] for x in plain]), "control_us_recording": med([x[2] for x in recorded]),
        "writer_us": med([x[1] - x[2] for x in recorded]),
        "verify_speed_1": med([v.speed for v in v1s]), "verify_speed_all": med([v.speed for v in vas]),
        "verify_speed_1_best": max(v.speed for v in v1s), "verify_speed_all_best": max(v.speed for v in vas),
        "jobs": float(vas[0].jobs),
        "verify_resim_speed_all": med([v.sim_seconds / v.resim_seconds for v in vas]),
        "physics_speed_all": med(ceiling), "physics_speed_all_best": max(ceiling),
        "verify_read_ms": med([1e3 * (v.wall_seconds - v.resim_seconds) for v in v1s + vas]),
        "verify_speed_cpu": sim_s / full, "physics_speed_cpu": sim_s / physics,
        "controller_share": 1.0 - physics / full,
        "max_deviation": max(v.max_deviation for v in v1s + vas), "model_load_ms": model_ms,
        "writer_work_us": scene_work[0], "writer_work_scene_us": scene_work[1],
    }


def _scene_work(rec: Any, directory: Path, repeats: int = 5) -> tuple[float, float]:
    """The writer thread's work per control step [µs, thread CPU, fastest of ``repeats``], without
    and with the Foxglove scene channels, on the steps of ``rec``.

    The recorder's own per-step work (encoding, indexing, chunking, zstd) done directly in this
    thread, the writer thread idle: no polling, no queue, no other thread's load in it, so the
    two numbers differ by what the scene channels cost, also on a shared machine.
    """
    from teleop.recording.foxglove import SceneChannels
    from teleop.sim import load_model

    scene = SceneChannels(load_model(scene_path()))
    # What Recorder.control_step queues: (t, (t_after, step, trial, reset, slot, a, s, aS, aA, aE, k, r, delta,
    # supervisor_active, qpos, qvel)).
    items = [(i.data["t"], (t.data["t"], i.data["step"], i.data["trial"], i.data["reset"], i.data["slot"], i.data["a"],
                            s.data["s"], s.data["aS"], s.data["aA"], s.data["aE"], s.data["k"], s.data["r"],
                            s.data["delta"], s.data["supervisor_active"], t.data["qpos"], t.data["qvel"]))
             for i, s, t in zip(rec.inputs, rec.steps, rec.states)]
    best = {False: math.inf, True: math.inf}
    for rep in range(repeats):
        for with_scene in (False, True):
            r = Recorder(directory / f"work{rep}{int(with_scene)}.mcap", metadata={}, attachments={},
                         initial_state=np.zeros(2), scene=scene if with_scene else None)
            c0 = time.thread_time()
            for t, v in items:
                r._write_control_step("", t, 0, 0.0, v)
            r._flush()
            best[with_scene] = min(best[with_scene], (time.thread_time() - c0) / len(items) * 1e6)
            r.close()
    return best[False], best[True]


def _busy(n: int) -> int:
    """Fixed GIL-holding work standing in for a control step (sim + learner)."""
    acc = 0
    for i in range(n):
        acc += i * i
    return acc


def bench_recording_overhead(n_steps: int = 2000, *, work_us: float = 300.0,
                             gil_free_fraction: float = 0.8, repeats: int = 5,
                             directory: str | Path | None = None) -> dict[str, float]:
    """Measure what recording adds to a control step, against a baseline from the same run.

    Each fake step does a fixed amount of work (about ``work_us``, standing in
    for a headless session's step): the fraction ``gil_free_fraction`` without
    the GIL (``mj_step`` releases it, and physics is most of a headless step;
    stood in for by hashing a buffer), the rest GIL-holding Python (the
    learner, the session logic). It builds session-sized
    messages (/inputs, /step with 3-vectors, /state with nq = 16, nv = 15); the
    baseline hands them to a no-op, the recording run to a :class:`Recorder`
    (``inputs`` + ``step`` + ``state``, then ``close``). The writer thread runs
    concurrently and competes for the GIL, so its work shows in the step time.
    Wall time is what a session sees but is noisy on a shared machine; process
    CPU time (both threads) is the steadier measure of the same cost. Medians
    over ``repeats`` alternating runs.

    Args:
        n_steps: Control steps per run.
        work_us: Approximate work per step [µs].
        gil_free_fraction: Share of ``work_us`` done without the GIL, in [0, 1]; 0 is
            the worst case, where every µs the writer thread spends is taken from the step.
        repeats: Alternating baseline/recording runs; medians are reported.
        directory: Where to write the temporary recordings; a temporary folder when None.

    Returns:
        ``baseline_us_per_step`` and ``recording_us_per_step`` (wall [µs]),
        ``overhead_ratio`` (their ratio), ``cpu_baseline_us_per_step``,
        ``cpu_recording_us_per_step``, ``cpu_overhead_ratio`` (process CPU),
        ``caller_us_per_step`` (CPU of the control thread in the three calls),
        ``writer_us_per_message`` (CPU of the writer thread per message: encode,
        chunk, compress, write), ``writer_messages_per_s`` (its reciprocal), ``bytes_per_step``.
    """
    if n_steps < 1 or repeats < 1:
        raise ConfigError(f"n_steps and repeats must be >= 1, got {n_steps} and {repeats}")
    if not 0.0 <= gil_free_fraction <= 1.0:
        raise ConfigError(f"gil_free_fraction must be in [0, 1], got {gil_free_fraction}")
    rng = np.random.default_rng(0)
    # A pool of distinct values, so compression sees data like a session's, not one repeated vector.
    pool = 64
    qpos, qvel = rng.standard_normal((pool, 16)), rng.standard_normal((pool, 15))
    vec = rng.standard_normal((pool, 5, 3))
    blob = rng.bytes(1 << 16)
    per_py = per_hash = math.inf
    for _ in range(5):  # calibrate both kinds of work (fastest of five)
        t0 = time.perf_counter()
        _busy(2000)
        per_py = min(per_py, (time.perf_counter() - t0) / 2000)
        t0 = time.perf_counter()
        hashlib.sha256(blob).digest()  # hashlib releases the GIL for large buffers
        per_hash = min(per_hash, time.perf_counter() - t0)
    n_py = int((1.0 - gil_free_fraction) * work_us * 1e-6 / per_py)
    n_hash = int(round(gil_free_fraction * work_us * 1e-6 / per_hash))
    work_buf = blob * max(1, n_hash)

    def work() -> None:
        _busy(n_py)
        if n_hash:
            hashlib.sha256(work_buf).digest()

    def messages(i: int) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
        j = i % pool
        v = vec[j]
        return (
            {"step": i, "a": v[0], "reset": i == 0, "slot": "middle"},
            {"step": i, "s": v[1], "aS": v[2], "aA": v[3], "aE": v[4], "k": 0.5, "a": v[0],
             "r": -1.0, "delta": 0.25, "supervisor_active": True},
            {"step": i, "qpos": qpos[j], "qvel": qvel[j]},
        )

    def noop(t: float, msg: Mapping[str, Any]) -> None:
        return None

    def run(rec: Recorder | None, do_work: bool) -> tuple[float, float, float]:
        """(wall, process CPU, control-thread CPU) per step [µs], including close()."""
        f_in, f_step, f_state = (rec.inputs, rec.step, rec.state) if rec else (noop, noop, noop)
        w0, c0, th0 = time.perf_counter(), time.process_time(), time.thread_time()
        for i in range(n_steps):
            if do_work:
                work()
            m_in, m_step, m_state = messages(i)
            t = i * 0.05
            f_in(t, m_in)
            f_step(t, m_step)
            f_state(t, m_state)
        th = time.thread_time() - th0
        if rec is not None:
            rec.close()
        scale = 1e6 / n_steps
        return ((time.perf_counter() - w0) * scale, (time.process_time() - c0) * scale, th * scale)

    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        def recorder(name: str) -> Recorder:
            return Recorder(Path(tmp) / name, metadata={"bench": True}, attachments={},
                            initial_state=np.zeros(4))
        base, recd, calls, bytes_per_step = [], [], [], 0.0
        for rep in range(repeats):  # alternate, against drift of the machine's load
            base.append(run(None, True))
            recd.append(run(recorder(f"work{rep}.mcap"), True))
            bytes_per_step = (Path(tmp) / f"work{rep}.mcap").stat().st_size / n_steps
            empty = run(None, False)
            calls.append((run(recorder(f"calls{rep}.mcap"), False), empty))
    med = lambda xs: float(np.median(xs))  # noqa: E731
    b_wall, r_wall = med([x[0] for x in base]), med([x[0] for x in recd])
    b_cpu, r_cpu = med([x[1] for x in base]), med([x[1] for x in recd])
    caller = med([c[2] - e[2] for c, e in calls])
    writer = max(0.0, med([c[1] - c[2] for c, _ in calls]) / 3)  # CPU outside the control thread
    return {
        "n_steps": float(n_steps),
        "gil_free_fraction": float(gil_free_fraction),
        "baseline_us_per_step": b_wall,
        "recording_us_per_step": r_wall,
        "overhead_ratio": r_wall / b_wall,
        "cpu_baseline_us_per_step": b_cpu,
        "cpu_recording_us_per_step": r_cpu,
        "cpu_overhead_ratio": r_cpu / b_cpu,
        "caller_us_per_step": caller,
        "writer_us_per_message": writer,
        "writer_messages_per_s": 1e6 / writer if writer > 0 else math.inf,
        "bytes_per_step": bytes_per_step,
    }
