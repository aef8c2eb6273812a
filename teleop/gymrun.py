"""``teleop gym``: the supervised actor-critic (Figure 2) on a Gymnasium environment.

The environment becomes a task (:class:`teleop.tasks.gym.GymTask`) of the same
:class:`teleop.session.Session` the peg and the ship run on, with the same learner
(:class:`teleop.learner.SupervisedActorCritic`, CMACs over the observation) and
the same gain schedulers (:mod:`teleop.gain`). Before training, every
``eval_every`` trials and after the last, the actor alone (k = 1, no exploration,
no learning) runs the evaluation episodes; the supervisor alone (k = 0) runs the
same episodes once, so the actor's return can be set against its supervisor's. Results go to ``results.json`` and
``learning.png``, written as one set.
"""

from __future__ import annotations

import copy
import importlib
import math
import os
import sys
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Literal

import numpy as np

from teleop.errors import ConfigError, check_count, check_number
from teleop.gain import ConstantGain, HistogramConfig
from teleop.learner import LearnerConfig, SupervisedActorCritic
from teleop.session import Session, SessionConfig, TrialResult
from teleop.supervisors.base import Supervisor, as_supervisor
from teleop.tasks.gym import SUCCESS_RULES, GymObservation, GymTask, check_env_id, make_env
from teleop.tiles import TileCoder

__all__ = ["GymConfig", "GymPreset", "PRESETS", "TileRange", "build_session", "load_supervisor", "main", "run"]

HASH_ABOVE = 1 << 21
"""An unhashed CMAC with more features than this is hashed into a table of this size
(observations of many dimensions); ``results.json`` says when."""
DEFAULT_TILES_PER_DIM = 10
"""Tiles across a bounded observation dimension when neither ``--tiles`` nor a preset says."""
UNBOUNDED = 1e6
"""An observation bound at or beyond this magnitude counts as unbounded (float32's max is used as "none")."""


@dataclass(frozen=True)
class TileRange:
    """One observation dimension's tiling: its width, and its range where the space gives none."""

    width: float
    """Tile width, in the units of the observation."""
    low: float | None = None
    """Lower end of the tiled range (states below it share the edge tiles); None: the space's bound."""
    high: float | None = None
    """Upper end of the tiled range; None: the space's bound."""

    def __post_init__(self) -> None:
        check_number("tile width", self.width, positive=True)
        if (self.low is None) != (self.high is None):
            raise ConfigError("a tile range needs both ends, LO:HI:WIDTH")
        if self.low is not None:
            check_number("tile range low", self.low)
            check_number("tile range high", self.high)
            if not self.low < self.high:
                raise ConfigError(f"a tile range needs LO < HI, got {self.low:g}:{self.high:g}")


@dataclass(frozen=True)
class GymPreset:
    """Figure 2's parameters for one environment (docs/gym-tasks.md says why each)."""

    learner: LearnerConfig
    """The learner's parameters (sigma has one entry per action dimension)."""
    tiles_per_dim: tuple[int, ...]
    """Tiles across each observation dimension's bounds."""
    histogram: HistogramConfig
    """The visitation histogram of ``--k auto``."""
    trials: int
    """Training trials by default."""
    supervisor: str | None
    """The supervisor used by default (a name in :data:`SUPERVISORS`)."""


PRESETS: dict[str, GymPreset] = {
    "MountainCarContinuous-v0": GymPreset(
        learner=LearnerConfig(alpha=0.1, beta=0.3, gamma=0.99, lam=0.7, sigma=(0.3,), td_scale=1.0),
        tiles_per_dim=(9, 9), histogram=HistogramConfig(increment=0.0016, decay=0.999), trials=100,
        supervisor="mountain_car"),
    "Pendulum-v1": GymPreset(
        learner=LearnerConfig(alpha=0.1, beta=0.3, gamma=0.95, lam=0.7, sigma=(0.4,), td_scale=0.05),
        tiles_per_dim=(8, 8, 10), histogram=HistogramConfig(increment=0.0016, decay=0.999), trials=200,
        supervisor="pendulum"),
}
"""The parameters chosen for the environments teleop ships supervisors for."""

SUPERVISORS: dict[str, Callable[[], Supervisor]] = {}
"""Supervisors by name (filled below: they live in :mod:`teleop.supervisors`)."""


def _builtin_supervisors() -> dict[str, Callable[[], Supervisor]]:
    from teleop.supervisors.mountain_car import MountainCarSupervisor
    from teleop.supervisors.pendulum import PendulumSupervisor

    return {"mountain_car": MountainCarSupervisor, "pendulum": PendulumSupervisor}


SUPERVISORS.update(_builtin_supervisors())


class _Function(Supervisor):
    """A user's function ``f(observation) -> action | None`` as a supervisor (it sees the env's observation)."""

    def __init__(self, fn: Callable[[Any], Any], name: str) -> None:
        self._fn, self._name = fn, name

    @property
    def name(self) -> str:
        return self._name

    def act(self, observation: GymObservation) -> Any:
        return self._fn(observation.obs)


def load_supervisor(spec: str | None) -> Supervisor | None:
    """The supervisor ``spec`` names: a name in :data:`SUPERVISORS`, ``none``, or ``module:callable``.

    ``module:callable`` is imported (the current folder is searched last); a class is instantiated without arguments and used
    as a teleop supervisor (its ``act`` gets a :class:`GymObservation`); any other
    callable is called each step with the environment's observation and returns the
    action (anything of the action's shape) or None when it is not supervising.

    Raises:
        ConfigError: An unknown name, a module that does not import, a missing or
            non-callable attribute.
    """
    if spec is None or spec == "none":
        return None
    if spec in SUPERVISORS:
        return SUPERVISORS[spec]()
    if ":" not in spec:
        raise ConfigError(f"unknown supervisor {spec!r}; valid: {', '.join(SUPERVISORS)}, none, or module:callable")
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise ConfigError(f"--supervisor {spec!r}: expected module:callable, e.g. mypkg.supervisors:push")
    if os.getcwd() not in sys.path:
        sys.path.append(os.getcwd())  # a supervisor in the current folder, searched after everything installed
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # noqa: BLE001 - whatever the user's module raises, it is one line
        raise ConfigError(f"--supervisor {spec!r}: cannot import {module_name!r}: "
                          f"{type(exc).__name__}: {' '.join(str(exc).split())}") from None
    obj: Any = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ConfigError(f"--supervisor {spec!r}: module {module_name!r} has no {attr!r}")
        obj = getattr(obj, part)
    if isinstance(obj, type):
        try:
            instance = obj()
            return as_supervisor(instance)
        except TypeError as exc:
            raise ConfigError(f"--supervisor {spec!r}: the class must take no arguments and have "
                              f"act(observation): {exc}") from None
    if not callable(obj):
        raise ConfigError(f"--supervisor {spec!r}: {attr!r} is a {type(obj).__name__}, not a callable")
    return _Function(obj, spec)


@dataclass(frozen=True)
class GymConfig:
    """A ``teleop gym`` run."""

    env_id: str
    """The Gymnasium environment, e.g. Pendulum-v1."""
    supervisor: str | None = None
    """A supervisor name, ``none``, ``module:callable``, or None for the environment's own."""
    trials: int | None = None
    """Training trials (None: the preset's, else 100)."""
    k: float | Literal["auto"] = "auto"
    """Gain: "auto" (visitation histogram, section 3.1) or a constant in [0, 1]."""
    seed: int = 0
    """Master seed: SeedSequence(seed).spawn(4) gives the session's, the episodes', the learner's
    and the evaluation episodes' streams."""
    tiles: tuple[TileRange, ...] | None = None
    """One tiling per observation dimension; None: the preset's, or the bounds in 10 tiles."""
    n_tilings: int = 25
    """Tilings per CMAC (section 3)."""
    learner: dict[str, Any] = field(default_factory=dict)
    """Overrides of the preset's :class:`LearnerConfig` fields."""
    increment: float | None = None
    """The visitation histogram's increment per visited tile and trial (None: the preset's)."""
    eval_every: int | None = None
    """Evaluate the actor alone every this many trials (None: trials / 10; 0: only at the end)."""
    eval_episodes: int = 10
    """Episodes per evaluation (the same seeds every time, for actor and supervisor)."""
    max_steps: int | None = None
    """Episode time limit [steps]; None: the environment's."""

    def __post_init__(self) -> None:
        if self.trials is not None:
            check_count("trials", self.trials, 1)
        check_count("seed", self.seed, 0)
        check_count("n_tilings", self.n_tilings, 1)
        check_count("eval_episodes", self.eval_episodes, 1)
        if self.eval_every is not None:
            check_count("eval_every", self.eval_every, 0)
        if self.max_steps is not None:
            check_count("max_steps", self.max_steps, 1)
        if self.k != "auto":
            check_number("k", self.k, lo=0, hi=1)
        if self.increment is not None:
            check_number("increment", self.increment, lo=0)


def tile_coder(task: GymTask, tiles: tuple[TileRange, ...] | None, preset: GymPreset | None,
               n_tilings: int) -> tuple[TileCoder, dict[str, Any]]:
    """The CMAC over the task's observation, and a description of it for results.json.

    Widths come from ``tiles`` or else from the bounds (the preset's count of tiles per
    dimension, or 10). A dimension whose bounds are infinite (or beyond ±1e6) needs its
    range from ``tiles`` (``LO:HI:W``): there is nothing to divide.

    Raises:
        ConfigError: The wrong number of tilings, or an unbounded dimension without a range.
    """
    low, high = task.obs_low, task.obs_high
    d = low.size
    if tiles is not None and len(tiles) != d:
        raise ConfigError(f"--tiles gives {len(tiles)} entr{'y' if len(tiles) == 1 else 'ies'}, but {task.env_id}'s "
                          f"observation has {d} dimension{'s' * (d != 1)}; give one W or LO:HI:W per dimension")
    counts = preset.tiles_per_dim if preset is not None and len(preset.tiles_per_dim) == d else (
        (DEFAULT_TILES_PER_DIM,) * d)
    lo, hi, widths = np.empty(d), np.empty(d), np.empty(d)
    for i in range(d):
        given = tiles[i] if tiles is not None else None
        if given is not None and given.low is not None:
            lo[i], hi[i] = given.low, given.high
        else:
            if not (abs(low[i]) < UNBOUNDED and abs(high[i]) < UNBOUNDED):
                raise ConfigError(
                    f"{task.env_id}: observation dimension {i} is unbounded ([{low[i]:g}, {high[i]:g}]); give its "
                    f"range and tile width with --tiles (LO:HI:W for it, W or LO:HI:W for each of the {d})")
            lo[i], hi[i] = low[i], high[i]
        widths[i] = given.width if given is not None else (hi[i] - lo[i]) / counts[i]
    memory = None
    per_tiling = int(np.prod(np.floor((hi - lo) / widths) + 2))
    if per_tiling * n_tilings > HASH_ABOVE:
        memory = HASH_ABOVE  # integer hashing (teleop.tiles): many-dimensional observations
    coder = TileCoder(low=lo, high=hi, widths=widths, n_tilings=n_tilings, memory_size=memory)
    return coder, {"low": lo.tolist(), "high": hi.tolist(), "widths": widths.tolist(), "n_tilings": n_tilings,
                   "hashed_into": memory, "features": coder.n_features}


def learner_config(cfg: GymConfig, task: GymTask, preset: GymPreset | None) -> LearnerConfig:
    """The preset's learner (or a generic one: σ a tenth of each action's range), the overrides
    applied, the actor clipped to the action Box."""
    n = task.action_low.size
    base = preset.learner if preset is not None else LearnerConfig(
        gamma=0.99, sigma=tuple(0.1 * (task.action_high - task.action_low)))
    over = dict(cfg.learner)
    if "sigma" in over and len(over["sigma"]) == 1 and n > 1:
        over["sigma"] = tuple(over["sigma"]) * n
    learner = replace(base, **over)
    if learner.n_actions != n:
        raise ConfigError(f"--sigma gives {learner.n_actions} values, but {task.env_id}'s action has {n} dimensions")
    return replace(learner, action_low=tuple(task.action_low), action_high=tuple(task.action_high))


@dataclass
class Built:
    """A training session and what it was built from."""

    session: Session
    task: GymTask
    preset: GymPreset | None
    supervisor_name: str
    tiles: dict[str, Any]
    histogram: HistogramConfig | None
    trials: int


def _seeds(seed: int) -> list[np.random.SeedSequence]:
    return np.random.SeedSequence(seed).spawn(4)


def build_session(cfg: GymConfig) -> Built:
    """The training session of ``cfg`` (the environment made, the supervisor loaded).

    Raises:
        ConfigError: Anything ``cfg`` names that does not exist or does not fit.
    """
    check_env_id(cfg.env_id)
    preset = PRESETS.get(cfg.env_id)
    spec = cfg.supervisor if cfg.supervisor is not None else (preset.supervisor if preset is not None else None)
    if spec is None:
        raise ConfigError(f"teleop has no supervisor for {cfg.env_id}; give --supervisor module:callable "
                          f"(or none: the actor alone); built in: {', '.join(SUPERVISORS)}")
    if spec == "none" and cfg.k != "auto":
        raise ConfigError("--k does not apply with --supervisor none (the actor alone drives: k = 1)")
    supervisor = load_supervisor(spec)  # before the environment: a bad spec costs nothing
    seeds = _seeds(cfg.seed)
    env = make_env(cfg.env_id, cfg.max_steps)
    try:
        rule = SUCCESS_RULES.get(cfg.env_id)
        task = GymTask(env, np.random.default_rng(seeds[1]), success=rule() if rule else None, env_id=cfg.env_id)
        tiles, tiles_info = tile_coder(task, cfg.tiles, preset, cfg.n_tilings)
        learner = SupervisedActorCritic(tiles, tiles, learner_config(cfg, task, preset),
                                        np.random.default_rng(seeds[2]))
    except Exception:
        env.close()
        raise
    histogram = None
    if cfg.k == "auto":
        histogram = preset.histogram if preset is not None else HistogramConfig()
        if cfg.increment is not None:
            histogram = replace(histogram, increment=cfg.increment)
        gain: Any = histogram.build(tiles)
    else:
        gain = ConstantGain(float(cfg.k))
    session = Session(task, learner, gain, SessionConfig(slot=None, k=cfg.k, seed=cfg.seed),
                      supervisor=supervisor,
                      parameters={"tiles": tiles_info, "histogram": None if histogram is None else asdict(histogram)})
    trials = cfg.trials if cfg.trials is not None else (preset.trials if preset is not None else 100)
    return Built(session, task, preset, spec, tiles_info, histogram, trials)


@dataclass(frozen=True)
class Evaluation:
    """The actor alone (or the supervisor alone) on the evaluation episodes."""

    after_trial: int
    """Training trials before it."""
    returns: tuple[float, ...]
    """The return of each evaluation episode."""
    successes: tuple[bool | None, ...]
    """Each episode's success (None where the environment defines none)."""

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.returns))

    @property
    def success_rate(self) -> float | None:
        known = [s for s in self.successes if s is not None]
        return float(np.mean(known)) if known else None

    def as_dict(self) -> dict[str, Any]:
        return {"after_trial": self.after_trial, "mean_return": self.mean_return, "success_rate": self.success_rate,
                "returns": list(self.returns), "successes": list(self.successes)}


def _success(outcome: str) -> bool | None:
    return True if outcome == "success" else (False if outcome in ("failure", "timeout") else None)


def evaluate(built: Built, cfg: GymConfig, env: Any, *, learner: SupervisedActorCritic | None,
             supervisor: Supervisor | None, after_trial: int) -> Evaluation:
    """The evaluation episodes (the same seeds every call) with learning and exploration off:
    the actor alone (k = 1) given ``learner``, else ``supervisor`` alone (k = 0)."""
    rule = SUCCESS_RULES.get(cfg.env_id)
    task = GymTask(env, np.random.default_rng(_seeds(cfg.seed)[3]), success=rule() if rule else None,
                   env_id=cfg.env_id)
    alone = learner is not None
    base = built.session.learner
    k = 1.0 if alone else 0.0
    session = Session(task, copy.deepcopy(learner) if alone else base.fresh(np.random.default_rng(0)),
                      ConstantGain(k), SessionConfig(slot=None, k=k, learning=False, exploration=False,
                                                     seed=cfg.seed), supervisor=None if alone else supervisor)
    results = [session.run_trial() for _ in range(cfg.eval_episodes)]
    return Evaluation(after_trial, tuple(r.return_ for r in results), tuple(_success(r.outcome) for r in results))


@dataclass
class Run:
    """What :func:`run` returns."""

    built: Built
    results: list[TrialResult]
    episode_seeds: list[int]
    evaluations: list[Evaluation]
    supervisor_alone: Evaluation | None
    eval_every: int
    """The evaluations' period in force [trials] (0: before training and at the end only)."""


def run(cfg: GymConfig, *, progress: bool = True) -> Run:
    """Train for the configured trials, evaluating the actor alone as configured."""
    from tqdm import tqdm

    built = build_session(cfg)
    session, task = built.session, built.task
    every = cfg.eval_every if cfg.eval_every is not None else max(1, built.trials // 10)
    eval_env = make_env(cfg.env_id, cfg.max_steps)
    results: list[TrialResult] = []
    seeds: list[int] = []
    evaluations: list[Evaluation] = []
    try:
        supervisor_alone = None
        if session.supervisor is not None:
            supervisor_alone = evaluate(built, cfg, eval_env, learner=None, supervisor=session.supervisor,
                                        after_trial=0)
            session.set_supervisor(session.supervisor)  # reset for the training trial it interrupted
        evaluations.append(evaluate(built, cfg, eval_env, learner=session.learner, supervisor=None, after_trial=0))
        bar = tqdm(total=built.trials, unit="trial", disable=not progress, dynamic_ncols=True, leave=True)
        try:
            for n in range(1, built.trials + 1):
                seeds.append(int(task.episode_seed))
                result = session.run_trial()
                results.append(result)
                text = f"return {result.return_:.1f} {result.outcome}  k {result.mean_k:.2f}"
                if (every and n % every == 0) or n == built.trials:
                    e = evaluate(built, cfg, eval_env, learner=session.learner, supervisor=None, after_trial=n)
                    evaluations.append(e)
                    text += f"  alone {e.mean_return:.1f}"
                bar.set_postfix_str(text, refresh=False)
                bar.update(1)
        finally:
            bar.close()
    finally:
        eval_env.close()
        task.env.close()
    return Run(built, results, seeds, evaluations, supervisor_alone, every)


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def summary(r: Run) -> dict[str, Any]:
    """The claims' numbers: trial 1, the success rate, the hand-over, actor alone against supervisor."""
    res = r.results
    succ = [_success(x.outcome) for x in res]
    known = [s for s in succ if s is not None]
    head, tail = res[:10], res[-10:]
    final = r.evaluations[-1]
    sup = r.supervisor_alone
    return {
        "trials": len(res),
        "trial1_success": succ[0] if succ else None,
        "trial1_return": res[0].return_ if res else None,
        "success_rate": float(np.mean(known)) if known else None,
        "successes": sum(bool(s) for s in known),
        "mean_k_first10": _mean([x.mean_k for x in head]),
        "mean_k_last10": _mean([x.mean_k for x in tail]),
        "k1_share_last10": _mean([x.k1_share for x in tail]),
        "supervisor_share_first10": _mean([x.supervisor_active_share for x in head]),
        "supervisor_share_last10": _mean([x.supervisor_active_share for x in tail]),
        "mean_return_last10": _mean([x.return_ for x in tail]),
        "actor_alone_mean_return": final.mean_return,
        "actor_alone_success_rate": final.success_rate,
        "supervisor_alone_mean_return": None if sup is None else sup.mean_return,
        "supervisor_alone_success_rate": None if sup is None else sup.success_rate,
    }


def payload(r: Run, cfg: GymConfig) -> dict[str, Any]:
    """results.json."""
    b = r.built
    return {
        "command": "gym",
        "env_id": cfg.env_id,
        "supervisor": b.supervisor_name,
        "k": cfg.k,
        "seed": cfg.seed,
        "success_definition": b.task.success_definition,
        "trials": [
            {"trial": x.trial, "episode_seed": s, "outcome": x.outcome, "success": _success(x.outcome),
             "return": x.return_, "steps": x.steps, "mean_k": x.mean_k,
             "supervisor_active_share": x.supervisor_active_share, "k1_share": x.k1_share}
            for x, s in zip(r.results, r.episode_seeds)
        ],
        "summary": summary(r),
        "evaluations": [e.as_dict() for e in r.evaluations],
        "supervisor_alone": None if r.supervisor_alone is None else r.supervisor_alone.as_dict(),
        "parameters": {**b.session.parameters(), "eval_episodes": cfg.eval_episodes,
                       "eval_every": r.eval_every, "preset": b.preset is not None},
    }


def plot(r: Run, path: Path, title: str) -> None:
    """learning.png: return per trial with the actor alone's and the supervisor's, and k over trials."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trials = np.array([x.trial for x in r.results])
    returns = np.array([x.return_ for x in r.results])
    ok = np.array([x.outcome == "success" for x in r.results])
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True, constrained_layout=True)
    ax0.plot(trials, returns, ".-", lw=1, ms=3, color="C0", label="training trial")
    if ok.any():
        ax0.plot(trials[ok], returns[ok], "o", ms=3, mfc="none", color="C2", label="succeeded")
    ev = r.evaluations
    ax0.plot([e.after_trial for e in ev], [e.mean_return for e in ev], "o-", color="k", ms=4, lw=1.2,
             label=f"actor alone (k = 1, mean of {len(ev[0].returns)})")
    if r.supervisor_alone is not None:
        ax0.axhline(r.supervisor_alone.mean_return, ls="--", lw=1, color="C3", label="supervisor alone")
    ax0.set_ylabel("return")
    ax0.legend(fontsize=8, loc="lower right")
    ax0.set_title(title, fontsize=10)
    ax1.plot(trials, [x.mean_k for x in r.results], ".-", lw=1, ms=3, label="mean k")
    ax1.plot(trials, [x.k1_share for x in r.results], ".-", lw=1, ms=3, label="steps at k = 1")
    ax1.plot(trials, [x.supervisor_active_share for x in r.results], ".-", lw=1, ms=3, label="supervisor active")
    ax1.set_ylim(-0.03, 1.03)
    ax1.set_ylabel("share")
    ax1.set_xlabel("trial")
    ax1.legend(fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(cfg: GymConfig, out: Path) -> int:
    """``teleop gym``: train, evaluate, write ``results.json`` and ``learning.png``."""
    from teleop.cli.args import plural
    from teleop.headless import write_json
    from teleop.paths import write_files

    r = run(cfg)
    data = payload(r, cfg)
    title = f"teleop gym {cfg.env_id}: supervisor {r.built.supervisor_name}, k {cfg.k}, seed {cfg.seed}"
    try:
        write_files({out / "learning.png": lambda p: plot(r, p, title),
                     out / "results.json": lambda p: write_json(p, data)})
    except OSError as exc:
        raise ConfigError(f"cannot write the results to {str(exc.filename or out)!r}: {exc.strerror or exc}") from None
    s = data["summary"]

    def pct(x: float | None) -> str:
        return "n/a" if x is None else f"{100 * x:.0f}%"

    sup = "" if s["supervisor_alone_mean_return"] is None else (
        f", supervisor alone {s['supervisor_alone_mean_return']:.1f} ({pct(s['supervisor_alone_success_rate'])})")
    print(f"{cfg.env_id}: {plural(s['trials'], 'trial')}, success {pct(s['success_rate'])} (trial 1: {s['trial1_success']}), "
          f"mean k {s['mean_k_first10']:.2f} -> {s['mean_k_last10']:.2f}; actor alone {s['actor_alone_mean_return']:.1f} "
          f"({pct(s['actor_alone_success_rate'])}){sup}  -> {out / 'results.json'}")
    if not math.isfinite(s["actor_alone_mean_return"]):
        print("teleop gym: warning: the actor alone's return is not finite", file=sys.stderr)
    return 0
