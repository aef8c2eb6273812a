"""``teleop bench env``: the Gymnasium peg environment's step rate against ``teleop run``'s.

Three loops on the same model (built without its visual-only parts, as
``teleop run`` builds it), alternating, best and median of the repeats:

- the session: ``teleop run``'s control step (scripted supervisor, k from the
  visitation histogram, exploration, learning), as ``teleop bench peg`` times it;
- the environment made by ``gymnasium.make`` (its default wrappers included),
  stepping the session's own actions from the session's own trial starts (reset
  options): the same physics, step for step, without the learner;
- the same environment with :class:`~teleop.envs.supervised.SupervisorInfo`,
  stepping ``info["supervisor_action"]``: an agent that imitates the supervisor.

One control step is the same number of physics steps in all three, so the
ratio of control steps per second is the ratio of physics rates.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

__all__ = ["EnvBench", "bench_env", "print_env"]


@dataclass(frozen=True)
class EnvBench:
    """Control steps per second of the three loops (best and median of ``repeats``)."""

    control_steps: int
    substeps: int
    repeats: int
    session: tuple[float, float]
    env: tuple[float, float]
    env_supervised: tuple[float, float]
    same_trajectory: bool
    """The environment, stepping the session's actions, ended every repeat in the session's state."""

    @property
    def ratio(self) -> float:
        """The environment's best rate over the session's."""
        return self.env[0] / self.session[0]

    @property
    def ratio_supervised(self) -> float:
        return self.env_supervised[0] / self.session[0]


def bench_env(control_steps: int = 1500, repeats: int = 5, seed: int = 0) -> EnvBench:
    """Times the three loops of the module docstring, alternating, ``repeats`` times each."""
    import gymnasium

    from teleop.envs import PEG_ID, register_envs
    from teleop.envs.supervised import SupervisorInfo
    from teleop.session import SessionConfig
    from teleop.supervisors import ScriptedSupervisor
    from teleop.tasks.peg import peg_session

    register_envs()

    def session_run() -> tuple[float, list[tuple[dict, list[np.ndarray]]], int, np.ndarray]:
        session = peg_session(SessionConfig(slot="random", k="auto", seed=seed), visual=False)
        task = session.task
        session.set_supervisor(ScriptedSupervisor(task.geometry, task.sim.config))
        session.run_trial()  # warms caches and the learner's tables; the timed steps start a trial
        trials = [({"slot": task.slot, "peg_offset": task.peg_offset}, [])]
        t0 = time.perf_counter()
        for _ in range(control_steps):
            record = session.step()
            trials[-1][1].append(record.a)
            if record.outcome is not None:
                trials.append(({"slot": task.slot, "peg_offset": task.peg_offset}, []))
        elapsed = time.perf_counter() - t0
        return elapsed, trials, task.sim.n_substeps, task.observe().s

    def env_run(trials: list[tuple[dict, list[np.ndarray]]]) -> tuple[float, np.ndarray]:
        env = gymnasium.make(PEG_ID, max_time=30.0)
        env.reset(options=trials[0][0])
        for a in trials[0][1][:200]:
            env.step(a)
        t0 = time.perf_counter()
        for options, actions in trials:
            obs, _ = env.reset(options=options)
            for a in actions:
                obs = env.step(a)[0]
        elapsed = time.perf_counter() - t0
        env.close()
        return elapsed, obs

    def supervised_run() -> float:
        env = SupervisorInfo(gymnasium.make(PEG_ID, slot="random"))
        _, info = env.reset(seed=seed)
        for _ in range(200):
            _, _, term, trunc, info = env.step(info["supervisor_action"])
            if term or trunc:
                _, info = env.reset()
        t0 = time.perf_counter()
        for _ in range(control_steps):
            _, _, term, trunc, info = env.step(info["supervisor_action"])
            if term or trunc:
                _, info = env.reset()
        elapsed = time.perf_counter() - t0
        env.close()
        return elapsed

    sessions, envs, supervised = [], [], []
    substeps, same = 0, True
    for _ in range(repeats):
        elapsed, trials, substeps, last = session_run()
        sessions.append(elapsed)
        elapsed, obs = env_run(trials)
        envs.append(elapsed)
        same = same and np.array_equal(obs, last)
        supervised.append(supervised_run())

    def rates(times: list[float]) -> tuple[float, float]:
        return control_steps / min(times), control_steps / float(np.median(times))

    return EnvBench(control_steps, substeps, repeats, rates(sessions), rates(envs), rates(supervised), same)


def print_env(b: EnvBench) -> None:
    """The benchmark's lines: rates in control and physics steps per second, and the ratios."""
    def line(name: str, r: tuple[float, float]) -> str:
        return (f"  {name:<34} {r[0]:8,.0f} steps/s = {r[0] * b.substeps:9,.0f} physics steps/s"
                f"  (median {r[1]:,.0f} steps/s)")

    print(f"teleop bench env: gymnasium.make('teleop/PegInsertion-v0') vs teleop run's session on the same model,"
          f" {b.control_steps} control steps x {b.substeps} physics steps, best (median) of {b.repeats}")
    print(line("session (teleop run, learning)", b.session))
    print(line("env, the session's actions", b.env) + ("" if b.same_trajectory else "  TRAJECTORY DIFFERS"))
    print(line("env + SupervisorInfo, its actions", b.env_supervised))
    print(f"  ratio env / session                {b.ratio:8.2f}   (median {b.env[1] / b.session[1]:.2f})   aim >= 0.8")
    print(f"  ratio env + supervisor / session   {b.ratio_supervised:8.2f}   "
          f"(median {b.env_supervised[1] / b.session[1]:.2f})")
