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

import argparse
import time
from dataclasses import dataclass

from teleop.errors import ConfigError
from teleop.tasks import ship

__all__ = ["PegBench", "ShipBench", "bench_peg", "bench_ship", "cli_main"]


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

    spec = mujoco.mjtState.mjSTATE_INTEGRATION

    def session_run() -> tuple[float, np.ndarray, np.ndarray, dict[int, np.ndarray], Session]:
        # As `teleop run` builds it: without what only draws (the same physics).
        session = Session(SessionConfig(slot="random", k="auto", seed=seed), visual=False)
        session.set_supervisor(ScriptedSupervisor(session.task.geometry, session.sim.config))
        for _ in range(200):  # warm caches and the learner's tables
            session.step()
        d = session.sim.data
        start = session.sim_state()
        ctrls = np.empty((control_steps, d.ctrl.size))
        resets: dict[int, np.ndarray] = {}
        t0 = time.perf_counter()
        for i in range(control_steps):
            record = session.step()
            ctrls[i] = d.ctrl  # as set for this step (after a reset: the keyframe's, replaced by the reset state)
            if record.outcome is not None:
                resets[i + 1] = session.sim_state()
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
        model, n_sub, dt = session.sim.model, session.sim.n_substeps, session.sim.config.control_dt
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


def cli_main(args: argparse.Namespace) -> int:
    """``teleop bench <which>``: runs one benchmark and prints its ratio to the baseline."""
    which = args.which
    if getattr(args, "minutes", None) is not None and which != "soak":
        raise ConfigError("--minutes applies to teleop bench soak only")
    if which == "soak":
        import importlib.util

        if importlib.util.find_spec("playwright") is None:
            raise ConfigError("bench soak drives a real chromium through playwright, which is not installed: "
                              "pip install -e '.[test]' (and Debian's chromium: apt-get install chromium)")
        from web.bench_soak import cli_main as soak

        return soak(args.minutes)
    if which == "ship":
        b = bench_ship()
        _print_ship(b, 10, 1000)
        return 0
    if which == "peg":
        _print_peg(bench_peg())
        return 0
    if which == "web":
        import importlib.util

        if importlib.util.find_spec("playwright") is None:
            raise ConfigError("bench web drives a real chromium through playwright, which is not installed: "
                              "pip install -e '.[test]' (and Debian's chromium: apt-get install chromium)")
        from web.bench_web import bench_web

        return bench_web()
    if which == "replay":
        from teleop.replay import bench_replay

        r = bench_replay()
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
        return 0
    print(f"teleop bench {which}: not available yet")
    return 2
