"""Ship steering (section 3.1, Figure 3): the paper's quantitative result.

A ship at constant speed ``C = 0.01 km/s`` crosses a current that runs along x
and grows with y (Eq. 3: ``dx/dt = C (cos phi - y)``, ``dy/dt = C sin phi``).
State: position (x, y) [km]; action: heading phi [rad], measured from +x
counter-clockwise, so "steer left" is phi = pi. Euler steps of 1 s, a decision
every 25 s, goal disc of radius 0.1 km at the origin, reward -1 per second.
The supervisor steers straight at the origin (1111 s from the start); the
minimum-time path comes from :mod:`teleop.tasks.zermelo` (536.0 s; paper
536.6 s).

Two implementations of one algorithm live here:

* :func:`run_case` drives the compiled kernel
  (:func:`teleop.tasks.ship_kernel.run_trials`): what ``teleop ship`` uses;
* :func:`run_reference` is the straightforward per-step Python version built
  from :class:`~teleop.tiles.TileCoder`,
  :class:`~teleop.learner.SupervisedActorCritic` and :mod:`teleop.gain`. A test
  checks that both give the same results bit for bit; ``teleop bench ship``
  uses it as the baseline.

Cases (:data:`CASES`): ``sac`` (Figure 2 with the visitation-histogram k),
``two_phase`` (1000 supervised seed trials from random starts with k = 0, then
k = 1), ``rl_alone`` (k = 1 from the first trial, no supervisor) and ``eq2``
(as ``sac`` but Eq. 2, Benbrahim & Franklin).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Literal, Sequence

import numpy as np

from teleop.errors import ConfigError, check_count, check_number
from teleop.paths import write_together
from teleop.tasks import ship_kernel, zermelo
from teleop.tiles import MAX_FEATURES

__all__ = [
    "CASES",
    "ExperimentResult",
    "RunResult",
    "ShipCase",
    "ShipConfig",
    "cli_main",
    "interpretations",
    "parse_cases",
    "plot_figure3",
    "results_dict",
    "run_case",
    "run_experiment",
    "run_reference",
    "supervisor_heading",
    "supervisory_error_deg",
    "supervisor_rollout",
]


MAX_TOTAL_TRIALS = 10_000_000
"""Most trials one experiment runs, over all cases and runs (seed trials included): each
keeps about 200 bytes of results until results.json is written (2 GB at the limit)."""


@dataclass(frozen=True)
class ShipConfig:
    """Every parameter of the ship experiment (defaults: section 3.1 and the project's choices)."""

    speed: float = 0.01
    """Ship speed C [km/s] (Eq. 3); the current is -C y along x."""
    dt: float = 1.0
    """Euler step [s]."""
    decision_steps: int = 25
    """Euler steps between decisions (25 s)."""
    start: tuple[float, float] = (3.66, -1.86)
    """Start position of every non-seed trial [km]."""
    goal_radius: float = 0.1
    """Radius of the goal disc around the origin [km]."""
    region: tuple[float, float, float, float] = (-2.0, 10.0, -3.0, 3.0)
    """(x_min, x_max, y_min, y_max) [km]: the tiled box; leaving it fails the trial."""
    max_time_s: float = 3000.0
    """Trial cap [s]; reaching it fails the trial (whole Euler steps)."""
    tile_width: float = 0.5
    """CMAC tile width along x and y [km]."""
    n_tilings: int = 25
    """Tilings per CMAC (actor, critic and visitation histogram), uniform offsets."""
    alpha: float = 0.1
    """Actor step size (section 3), divided by n_tilings."""
    beta: float = 0.3
    """Critic step size (section 3), divided by n_tilings."""
    gamma: float = 1.0
    """Discount factor (no discounting)."""
    lam: float = 0.7
    """TD(lambda) trace decay."""
    sigma_deg: float = 10.0
    """Exploration std of a_E on the heading [deg]."""
    td_scale: float = 0.04
    """Footnote 3: scale on delta [s] in the actor update; 1.0 diverges (see README)."""
    critic_init: float = -1000.0
    """Initial V(s) for all s [s of reward]."""
    actor_init: float = math.pi
    """Initial heading of the actor everywhere [rad]: pi = steer left (-x)."""
    k_increment: float = 0.0008
    """Visitation histogram: increment per visited tile at a trial's end."""
    k_decay: float = 0.999
    """Visitation histogram: decay of every tile weight once per trial."""
    k_max: float = 1.0
    """Cap on k."""
    n_seed_trials: int = 1000
    """Two-phase baseline: supervised seed trials (k = 0) before k = 1."""
    seed_region: tuple[float, float, float, float] = (0.0, 6.0, -2.0, 2.0)
    """(x_min, x_max, y_min, y_max) [km] of the seed trials' random starts."""
    trace_cutoff: float = 1e-4
    """Eligibility traces below this are zeroed (the learner's default)."""

    def __post_init__(self) -> None:
        # Every field is checked here: the compiled kernel trusts them (a NaN there
        # crashed the process, a fractional count wrote out of bounds).
        w = "ship: "
        for name, n in (("start", 2), ("region", 4), ("seed_region", 4)):
            v = getattr(self, name)
            if not (isinstance(v, (tuple, list)) and len(v) == n):
                raise ConfigError(f"ship: {name} must be {n} finite numbers, got {v!r}")
            for x in v:
                check_number(name, x, where=w)
        for name in ("speed", "dt", "goal_radius", "tile_width"):
            check_number(name, getattr(self, name), positive=True, where=w)
        for name in ("alpha", "beta", "sigma_deg", "td_scale", "k_increment", "trace_cutoff", "max_time_s"):
            check_number(name, getattr(self, name), lo=0, where=w)
        for name in ("gamma", "lam", "k_decay", "k_max"):
            check_number(name, getattr(self, name), lo=0, hi=1, where=w)
        for name in ("critic_init", "actor_init"):
            check_number(name, getattr(self, name), where=w)
        check_count("decision_steps", self.decision_steps, 1, where=w)
        check_count("n_tilings", self.n_tilings, 1, where=w)
        check_count("n_seed_trials", self.n_seed_trials, 0, where=w)
        sx0, sx1, sy0, sy1 = self.seed_region
        if not (sx0 < sx1 and sy0 < sy1):
            raise ConfigError(f"ship: seed_region {self.seed_region} must be (x_min, x_max, y_min, y_max), min < max")
        if max(abs(sx0), abs(sx1)) ** 2 + max(abs(sy0), abs(sy1)) ** 2 <= self.goal_radius ** 2:
            raise ConfigError(f"ship: seed_region {self.seed_region} lies inside the goal disc")
        x0, x1, y0, y1 = self.region
        if not (x0 < -self.goal_radius and x0 < self.start[0] < x1 and y0 < self.start[1] < y1
                and y1 > self.goal_radius and y0 < -self.goal_radius and x1 > self.goal_radius):
            raise ConfigError(f"ship: region {self.region} must contain the start {self.start} and the goal disc")
        per_tiling = (math.floor((x1 - x0) / self.tile_width) + 2) * (math.floor((y1 - y0) / self.tile_width) + 2)
        if per_tiling * self.n_tilings > MAX_FEATURES:
            raise ConfigError(f"ship: tile_width {self.tile_width} over region {self.region} makes "
                              f"{per_tiling * self.n_tilings} features (more than {MAX_FEATURES}); use wider tiles")
        if self.max_steps < self.decision_steps:
            raise ConfigError(f"ship: max_time_s must be >= one decision, got {self.max_time_s}")

    @property
    def max_steps(self) -> int:
        """The trial cap in Euler steps."""
        return int(round(self.max_time_s / self.dt))

    @property
    def sigma_rad(self) -> float:
        """Exploration std [rad]."""
        return math.radians(self.sigma_deg)


@dataclass(frozen=True)
class ShipCase:
    """One line of Figure 3 (or of the extra comparisons)."""

    name: str
    """Key in results.json."""
    description: str
    """One sentence for the README and results.json."""
    gain: Literal["visitation", "constant", "schedule"]
    """How k is set: visitation histogram, constant, or k = 0 then 1 by trial."""
    rule: Literal["eq1", "eq2"]
    """Actor update rule."""
    supervised: bool
    """Whether a supervisor exists (False: a_S is None, k_used = 1)."""
    seeded: bool
    """Whether the run starts with config.n_seed_trials supervised seed trials."""
    stochastic: bool = False
    """Footnote 2: k is the probability of the actor's heading instead of a blend."""


CASES: dict[str, ShipCase] = {
    c.name: c
    for c in (
        ShipCase("sac", "supervised actor-critic, Figure 2, Eq. 1, k from the visitation histogram",
                 "visitation", "eq1", True, False),
        ShipCase("two_phase", "1000 supervised seed trials (k = 0, random starts), then k = 1",
                 "schedule", "eq1", True, True),
        ShipCase("rl_alone", "reinforcement learning alone: k = 1 from the first trial, no supervisor",
                 "constant", "eq1", False, False),
        ShipCase("eq2", "as sac but Eq. 2 (delta modulates the supervisory error)",
                 "visitation", "eq2", True, False),
        ShipCase("sac_stochastic", "as sac but footnote 2: each decision takes the actor's heading (with "
                 "exploration) with probability k, else the supervisor's, and learns with that k (0 or 1)",
                 "visitation", "eq1", True, False, stochastic=True),
    )
}
"""The experiment's cases, by name."""

def interpretations(config: ShipConfig) -> list[str]:
    """Every reading of an ambiguous sentence of section 3.1 (with this config's numbers)."""
    c = config
    x0, x1, y0, y1 = c.region
    cap = c.max_steps * c.dt
    return [
        "Heading phi is the action, in radians from +x counter-clockwise; 'steer left' is phi = pi "
        f"(actor weights all pi/{c.n_tilings}).",
        "The supervisor's heading atan2(-y, -x) is taken on the branch nearest the actor's heading "
        "(a_S = a_A + wrap(atan2(-y, -x) - a_A) to [-pi, pi)), so a_S - a_A and the blend "
        "k(a_A + a_E) + (1 - k)a_S are angles on the circle, not across the +-pi cut. The supervisor "
        "alone (1111 s from the default start) uses atan2 directly.",
        f"One decision = one step of Figure 2: choose the heading, integrate Eq. 3 for {c.decision_steps} "
        f"Euler steps of {c.dt:g} s (stopping at the step that enters the goal disc), reward = "
        "-(seconds elapsed), then update.",
        f"The goal is reached when x^2 + y^2 <= {c.goal_radius:g}^2 after an Euler step.",
        f"The tiled region is x in [{x0:g}, {x1:g}] km, y in [{y0:g}, {y1:g}] km (the supervisor from any "
        "seed start of the default seed region stays within x in [-1.27, 8.28], y in [-2, 2]; the optimal "
        "path from the default start peaks at y = 1.0). "
        "A ship that leaves it fails the trial at once and receives the reward it would have collected "
        "by drifting until the cap, -(cap - t), so every failed trial has return -cap and leaving early "
        "is never cheaper than trying.",
        f"Trials are capped at {cap:g} s ({c.max_steps // c.decision_steps} decisions; with the defaults "
        "the slowest supervised seed trial takes 1936 s). A trial that reaches the cap fails; its last transition "
        "is terminal (V(s') = 0).",
        f"A failed trial's time to goal is recorded as the cap ({cap:g} s) with success False.",
        "k is computed at each decision state; 'visited' tiles are the tiles active at the decision "
        f"states of the trial (each gets +{c.k_increment:g} once at the trial's end, after every "
        f"histogram weight has decayed by {c.k_decay:g}); k = min({c.k_max:g}, sum of the "
        f"{c.n_tilings} active weights).",
        "rl_alone: no supervisor at all (a_S is None), so k = 1 always and the supervisory term is 0.",
        "eq2: identical to sac (same k schedule, same noise) except the actor update is Eq. 2.",
        "sac_stochastic (footnote 2): at each decision, after the exploration draw, one uniform draw u "
        "from the same generator; k_used = 1 if u < k else 0, and both the heading and the update use "
        "k_used (so a decision is either the actor's heading with exploration or the supervisor's).",
        f"two_phase: the {c.n_seed_trials} seed trials start uniformly in the seed region {c.seed_region} "
        f"(x_min, x_max, y_min, y_max; a start inside the goal disc is redrawn) with k = 0; the RL "
        f"trials then start at {c.start} with k = 1. Seed trials learn exactly like other trials "
        "(critic TD(lambda), actor Eq. 1 with k = 0, i.e. pure supervised error).",
        f"td_scale (footnote 3) = {c.td_scale:g} (default 0.04 = 1/25): delta is a sum of rewards in "
        f"seconds and a decision lasts {c.decision_steps * c.dt:g} s (25 s by default), so delta / 25 is "
        "the TD error in decision-time units; with "
        "td_scale = 1 (Figure 2 taken literally) the actor's heading jumps by radians per update and "
        "diverges.",
        "td_scale multiplies delta wherever it enters the actor update (both terms of Eq. 2); the "
        "critic uses the unscaled delta.",
        "Every trial of every run starts with cleared traces; weights persist across trials of a "
        f"run; runs are independent. Traces below {c.trace_cutoff:g} are zeroed (the learner's cutoff).",
        "Random streams: run r of any case uses SeedSequence(seed, spawn_key=(r,)).spawn(2): child 0 "
        "for exploration, child 1 for the seed-trial starts; so all cases of run r see the same noise "
        "(common random numbers), and results do not depend on the number of threads.",
        "The optimal time is the continuous-time minimum (Pontryagin, d tan(phi)/dt = C, closed-form "
        "extremals, shooting on the initial heading) to the edge of the goal disc.",
        "Cumulative reward of a run = sum of all its trial returns, seed trials included.",
        "Figure 3 right: mean over runs per RL trial with a 10th-90th percentile band; two-phase is "
        "plotted from its first RL trial (after its seed trials).",
    ]




@dataclass(frozen=True)
class RunResult:
    """One run of one case: per-trial outcomes and the final learner state."""

    time_s: np.ndarray
    """Time to goal per trial [s] (cap on failure), shape (n_trials,), seed trials first."""
    success: np.ndarray
    """Goal reached, shape (n_trials,)."""
    returns: np.ndarray
    """Sum of rewards per trial, shape (n_trials,)."""
    decisions: np.ndarray
    """Decisions (learning steps) per trial, shape (n_trials,)."""
    path: np.ndarray
    """Positions of the last trial at every Euler step [km], shape (m, 2)."""
    theta: np.ndarray
    """Final critic weights, shape (n_features,)."""
    w: np.ndarray
    """Final actor weights (heading), shape (n_features,)."""
    hist: np.ndarray
    """Final visitation-histogram weights, shape (n_features,)."""
    n_seed: int
    """How many of the trials were seed trials."""


@dataclass(frozen=True)
class ExperimentResult:
    """All runs of all requested cases plus the reference times."""

    config: ShipConfig
    """The parameters used."""
    runs: int
    """Runs per case."""
    trials: int
    """RL trials per run (after the seed trials for two_phase)."""
    seed: int
    """Master seed."""
    cases: dict[str, list[RunResult]]
    """Case name -> one result per run."""
    optimal: zermelo.OptimalPath
    """The minimum-time path from the start."""
    supervisor_time_s: float
    """The supervisor's time to goal from the start [s]."""
    supervisor_path: np.ndarray
    """The supervisor's path from the start [km], shape (m, 2)."""


# ---------------------------------------------------------------- task pieces
def supervisor_heading(x: float, y: float) -> float:
    """The hand-crafted supervisor: steer straight at the origin [rad]."""
    return math.atan2(-y, -x)


def _wrap_near(angle: float, ref: float) -> float:
    """``angle`` moved by a multiple of 2 pi to within [-pi, pi) of ``ref`` [rad]."""
    d = angle - ref
    d = d - 2.0 * math.pi * math.floor((d + math.pi) / (2.0 * math.pi))
    return ref + d


def supervisor_rollout(config: ShipConfig, start: Sequence[float] | None = None) -> tuple[float, np.ndarray]:
    """The supervisor alone (k = 0, no learning) from ``start``.

    Args:
        config: Task parameters.
        start: Start position [km]; default ``config.start``.

    Returns:
        (time to goal [s] or inf past the cap, path [km] of shape (m, 2)).
    """
    x, y = (config.start if start is None else start)
    path = [(x, y)]
    c, dt = config.speed, config.dt
    steps = 0
    while steps < config.max_steps:
        phi = supervisor_heading(x, y)
        ch, sh = math.cos(phi), math.sin(phi)
        for _ in range(config.decision_steps):
            x, y = x + dt * (c * (ch - y)), y + dt * (c * sh)
            steps += 1
            path.append((x, y))
            if x * x + y * y <= config.goal_radius * config.goal_radius:
                return steps * dt, np.array(path)
    return math.inf, np.array(path)


def _tile_coder_args(config: ShipConfig) -> tuple[list[float], list[float], list[float]]:
    x0, x1, y0, y1 = config.region
    return [x0, y0], [x1, y1], [config.tile_width, config.tile_width]


def _streams(seed: int, run: int) -> tuple[np.random.Generator, np.random.Generator]:
    """(exploration, seed starts) generators of run ``run``; independent of the case."""
    explore, starts = np.random.SeedSequence(seed, spawn_key=(run,)).spawn(2)
    return np.random.default_rng(explore), np.random.default_rng(starts)


def _starts(config: ShipConfig, case: ShipCase, n_trials: int, rng: np.random.Generator) -> np.ndarray:
    """Start positions of every trial [km], shape (n_seed + n_trials, 2)."""
    n_seed = config.n_seed_trials if case.seeded else 0
    out = np.empty((n_seed + n_trials, 2))
    x0, x1, y0, y1 = config.seed_region
    r2 = config.goal_radius * config.goal_radius
    for i in range(n_seed):
        while True:  # redraw a start inside the goal disc (probability ~7e-4)
            x = rng.uniform(x0, x1)
            y = rng.uniform(y0, y1)
            if x * x + y * y > r2:
                break
        out[i] = (x, y)
    out[n_seed:] = config.start
    return out


def _check_run_args(case: str, n_trials: int, seed: int) -> ShipCase:
    if case not in CASES:
        raise ConfigError(f"ship: unknown case {case!r}; valid cases: {', '.join(CASES)}")
    if n_trials < 1:
        raise ConfigError(f"ship: trials must be >= 1, got {n_trials}")
    if seed < 0:
        raise ConfigError(f"ship: seed must be >= 0, got {seed}")
    return CASES[case]


# ------------------------------------------------------------ compiled path
def run_case(config: ShipConfig, case: str, run: int, n_trials: int, seed: int) -> RunResult:
    """One run of one case with the compiled kernel.

    Args:
        config: Parameters.
        case: A key of :data:`CASES`.
        run: Run index (selects the random streams).
        n_trials: RL trials (two_phase adds config.n_seed_trials before them).
        seed: Master seed, >= 0.

    Returns:
        The run's per-trial outcomes and final weights.
    """
    spec = _check_run_args(case, n_trials, seed)
    rng, start_rng = _streams(seed, run)
    starts = _starts(config, spec, n_trials, start_rng)
    n_total = starts.shape[0]
    low, high, widths = (np.array(v, dtype=np.float64) for v in _tile_coder_args(config))
    n_dim = (np.floor((high - low) / widths) + 2).astype(np.int64)
    n_t = config.n_tilings
    n_feat = int(n_t * n_dim[0] * n_dim[1])
    offsets = np.arange(n_t, dtype=np.int64) / n_t
    theta = np.full(n_feat, config.critic_init / n_t)
    w = np.full(n_feat, config.actor_init / n_t)
    hist = np.zeros(n_feat)
    time_s = np.empty(n_total)
    success = np.zeros(n_total, dtype=np.bool_)
    returns = np.empty(n_total)
    decisions = np.empty(n_total, dtype=np.int64)
    path = np.empty((config.max_steps + 1, 2))
    gain_mode = {"visitation": ship_kernel.GAIN_VISITATION, "constant": ship_kernel.GAIN_CONSTANT,
                 "schedule": ship_kernel.GAIN_SCHEDULE}[spec.gain]
    m = ship_kernel.run_trials(
        rng, starts, theta, w, hist, low, high, widths, n_dim, offsets,
        config.speed, config.dt, config.decision_steps, config.goal_radius,
        np.array(config.region, dtype=np.float64), config.max_steps,
        config.alpha / n_t, config.beta / n_t, config.gamma, config.gamma * config.lam,
        config.td_scale, config.sigma_rad, config.trace_cutoff,
        spec.rule == "eq2", spec.supervised, spec.stochastic, gain_mode,
        1.0, config.n_seed_trials if spec.seeded else 0, 1.0,
        config.k_increment, config.k_decay, config.k_max,
        time_s, success, returns, decisions, path,
    )  # fmt: skip
    return RunResult(time_s, success, returns, decisions, path[:m].copy(), theta, w, hist,
                     config.n_seed_trials if spec.seeded else 0)


# ---------------------------------------------------------- reference path
def run_reference(config: ShipConfig, case: str, run: int, n_trials: int, seed: int) -> RunResult:
    """The same run as :func:`run_case`, one Python step at a time.

    Built from :class:`~teleop.tiles.TileCoder`,
    :class:`~teleop.learner.SupervisedActorCritic` and the gain schedulers of
    :mod:`teleop.gain`; the loop is Figure 2 as a session would drive it.

    Args:
        config: Parameters.
        case: A key of :data:`CASES`.
        run: Run index.
        n_trials: RL trials.
        seed: Master seed, >= 0.

    Returns:
        The same fields as :func:`run_case`.
    """
    from teleop import gain as gain_mod
    from teleop.learner import LearnerConfig, SupervisedActorCritic
    from teleop.tiles import TileCoder

    spec = _check_run_args(case, n_trials, seed)
    rng, start_rng = _streams(seed, run)
    starts = _starts(config, spec, n_trials, start_rng)
    low, high, widths = _tile_coder_args(config)
    tiles = TileCoder(low, high, widths, n_tilings=config.n_tilings, offsets="uniform")
    learner = SupervisedActorCritic(
        tiles, tiles,
        LearnerConfig(alpha=config.alpha, beta=config.beta, gamma=config.gamma, lam=config.lam,
                      sigma=(config.sigma_rad,), td_scale=config.td_scale, rule=spec.rule,
                      critic_init=config.critic_init, actor_init=(config.actor_init,),
                      trace_cutoff=config.trace_cutoff, stochastic_k=spec.stochastic),
        rng,
    )  # fmt: skip
    n_seed = config.n_seed_trials if spec.seeded else 0
    scheduler: Any
    if spec.gain == "visitation":
        scheduler = gain_mod.VisitationGain(tiles, increment=config.k_increment, decay=config.k_decay,
                                            k_max=config.k_max)
    elif spec.gain == "constant":
        scheduler = gain_mod.ConstantGain(1.0)
    else:
        scheduler = gain_mod.TrialSchedule(n_seed, k_after=1.0)
    c, dt, r2 = config.speed, config.dt, config.goal_radius * config.goal_radius
    x_min, x_max, y_min, y_max = config.region
    n_total = starts.shape[0]
    time_s = np.empty(n_total)
    success = np.zeros(n_total, dtype=np.bool_)
    returns = np.empty(n_total)
    decisions = np.empty(n_total, dtype=np.int64)
    path: list[tuple[float, float]] = []
    for trial in range(n_total):
        learner.begin_trial()
        x, y = float(starts[trial, 0]), float(starts[trial, 1])
        path = [(x, y)]
        steps, total, n_dec, ok, terminal = 0, 0.0, 0, False, False
        while not terminal:
            s = np.array([x, y])
            a_actor = learner.act(s)
            a_explore = learner.explore()
            k = scheduler.k(s)
            scheduler.observe(s)
            a_super = (
                np.array([_wrap_near(supervisor_heading(x, y), float(a_actor[0]))]) if spec.supervised else None
            )
            a, k_used = learner.composite(a_actor, a_explore, a_super, k)
            ch, sh = math.cos(float(a[0])), math.sin(float(a[0]))
            n, penalty = 0, 0.0
            while n < config.decision_steps:
                x, y = x + dt * (c * (ch - y)), y + dt * (c * sh)
                n += 1
                steps += 1
                path.append((x, y))
                if x * x + y * y <= r2:
                    terminal = ok = True
                    break
                if x < x_min or x > x_max or y < y_min or y > y_max:
                    terminal = True
                    penalty = (config.max_steps - steps) * dt
                    break
                if steps >= config.max_steps:
                    terminal = True
                    break
            r = -(n * dt) - penalty
            total += r
            n_dec += 1
            learner.update(s, a_actor, a_explore, a_super, k_used, r, np.array([x, y]), terminal)
        scheduler.end_trial()
        time_s[trial] = steps * dt if ok else config.max_steps * dt
        success[trial] = ok
        returns[trial] = total
        decisions[trial] = n_dec
    hist = np.zeros(tiles.n_features)
    if spec.gain == "visitation":
        hist = np.asarray(scheduler.state_dict()["weights"], dtype=np.float64).copy()
    return RunResult(time_s, success, returns, decisions, np.array(path), learner.critic_weights.copy(),
                     learner.actor_weights[0].copy(), hist, n_seed)


def supervisory_error_deg(config: ShipConfig, case: str, n_trials: int, runs: int, seed: int) -> float:
    """Mean |a_S - a_A| [deg] along the supervisor's path after ``n_trials`` trials.

    The measure of section 2's argument: Eq. 1 descends the supervised error
    surface, Eq. 2 can ascend it while the critic is poor. Averaged over the
    decision states of the supervisor's path from the start and over runs.

    Args:
        config: Parameters.
        case: A key of :data:`CASES`.
        n_trials: Trials to learn before measuring.
        runs: Runs to average over.
        seed: Master seed.

    Returns:
        The mean absolute heading error of the actor against the supervisor [deg].
    """
    from teleop.tiles import TileCoder

    tiles = TileCoder(*_tile_coder_args(config), n_tilings=config.n_tilings)
    states = supervisor_rollout(config)[1][:: config.decision_steps]
    idx = tiles.active_batch(states)
    a_s = np.arctan2(-states[:, 1], -states[:, 0])
    errs = []
    for r in range(runs):
        a_a = run_case(config, case, r, n_trials, seed).w[idx].sum(axis=1)
        errs.append(np.abs(np.remainder(a_s - a_a + np.pi, 2 * np.pi) - np.pi).mean())
    return float(np.degrees(np.mean(errs)))


# -------------------------------------------------------------- experiment
def parse_cases(text: str) -> list[str]:
    """``"sac,two_phase"`` -> ``["sac", "two_phase"]``, validated.

    Raises:
        ConfigError: On an empty list, an unknown or a repeated case; the
            message lists the valid cases.
    """
    names = [t.strip() for t in text.split(",") if t.strip()]
    valid = ", ".join(CASES)
    if not names:
        raise ConfigError(f"ship: --cases is empty; valid cases: {valid}")
    for n in names:
        if n not in CASES:
            raise ConfigError(f"ship: unknown case {n!r} in --cases {text!r}; valid cases: {valid}")
    if len(set(names)) != len(names):
        raise ConfigError(f"ship: a case is repeated in --cases {text!r}; valid cases: {valid}")
    return names


def run_experiment(
    config: ShipConfig,
    cases: Sequence[str],
    runs: int,
    trials: int,
    seed: int,
    *,
    workers: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> ExperimentResult:
    """All runs of all cases (compiled kernel), in parallel threads.

    Each (case, run) job has its own random streams and weight tables, so the
    results are the same for any number of workers.

    Args:
        config: Parameters.
        cases: Case names (keys of :data:`CASES`).
        runs: Runs per case, >= 1.
        trials: RL trials per run, >= 1.
        seed: Master seed, >= 0.
        workers: Threads (default: min(2, cpu count)).
        progress: Called with the number of trials of each finished job.

    Returns:
        Every run's results plus the optimal and supervisor references.
    """
    if runs < 1:
        raise ConfigError(f"ship: runs must be >= 1, got {runs}")
    for c in cases:
        _check_run_args(c, trials, seed)
    check_total_trials(config, cases, runs, trials)
    jobs = [(c, r) for c in cases for r in range(runs)]
    n_workers = workers if workers is not None else min(2, os.cpu_count() or 1)

    def job(cr: tuple[str, int]) -> RunResult:
        res = run_case(config, cr[0], cr[1], trials, seed)
        if progress is not None:
            progress(int(res.time_s.size))
        return res

    if n_workers > 1 and len(jobs) > 1:
        with ThreadPoolExecutor(max_workers=n_workers) as pool:
            futures = [pool.submit(job, j) for j in jobs]
            try:
                results = [f.result() for f in futures]
            except BaseException:  # Ctrl-C: the jobs not started yet are dropped, not waited for
                for f in futures:
                    f.cancel()
                raise
    else:
        results = [job(j) for j in jobs]
    by_case: dict[str, list[RunResult]] = {c: [] for c in cases}
    for (c, _), res in zip(jobs, results):
        by_case[c].append(res)
    optimal = zermelo.solve(config.start, config.speed, config.goal_radius)
    sup_time, sup_path = supervisor_rollout(config)
    return ExperimentResult(config, runs, trials, seed, by_case, optimal, sup_time, sup_path)


def check_total_trials(config: ShipConfig, cases: Sequence[str], runs: int, trials: int) -> int:
    """The trials an experiment runs (seed trials included), or a ConfigError if above
    :data:`MAX_TOTAL_TRIALS`: refused before anything is allocated for them."""
    total = sum(runs * (trials + (config.n_seed_trials if CASES[c].seeded else 0)) for c in cases)
    if total > MAX_TOTAL_TRIALS:
        raise ConfigError(f"ship: {len(cases)} case{'s' if len(cases) != 1 else ''} x {runs} runs x {trials} "
                          f"trials (with seed trials) is {total} trials; at most {MAX_TOTAL_TRIALS} fit in "
                          "memory (about 200 bytes of results each): lower --runs or --trials")
    return total


def _summary(runs: list[RunResult], window: int = 100) -> dict[str, Any]:
    rl = np.array([r.time_s[r.n_seed:] for r in runs])  # (runs, trials)
    ok = np.array([r.success[r.n_seed:] for r in runs])
    w = min(window, rl.shape[1])
    out: dict[str, Any] = {
        "mean_time_first_trial_s": float(rl[:, 0].mean()),
        f"mean_time_first_{w}_s": float(rl[:, :w].mean()),
        f"mean_time_last_{w}_s": float(rl[:, -w:].mean()),
        "per_run_mean_time_last_s": [float(v) for v in rl[:, -w:].mean(axis=1)],
        "success_rate": float(ok.mean()),
        f"success_rate_first_{w}": float(ok[:, :w].mean()),
        f"success_rate_last_{w}": float(ok[:, -w:].mean()),
        "mean_cumulative_reward": float(np.mean([r.returns.sum() for r in runs])),
    }
    return out


def results_dict(res: ExperimentResult) -> dict[str, Any]:
    """The content of results.json (plain JSON types; deterministic for a seed)."""
    cfg = res.config
    cases: dict[str, Any] = {}
    for name, runs in res.cases.items():
        spec = CASES[name]
        entry: dict[str, Any] = {
            "description": spec.description.replace("1000 supervised", f"{cfg.n_seed_trials} supervised"),
            "gain": spec.gain,
            "rule": spec.rule,
            "supervised": spec.supervised,
            "time_to_goal_s": [[float(v) for v in r.time_s[r.n_seed:]] for r in runs],
            "success": [[bool(v) for v in r.success[r.n_seed:]] for r in runs],
            "cumulative_reward": [float(r.returns.sum()) for r in runs],
            "decisions": [int(r.decisions.sum()) for r in runs],
            "summary": _summary(runs),
        }
        if spec.seeded:
            entry["seed_time_to_goal_s"] = [[float(v) for v in r.time_s[: r.n_seed]] for r in runs]
            entry["seed_success"] = [[bool(v) for v in r.success[: r.n_seed]] for r in runs]
        cases[name] = entry
    checks: dict[str, Any] = {
        "supervisor_time_is_1111_s": res.supervisor_time_s == 1111.0,
        "optimal_within_0.5_percent_of_536.6_s": abs(res.optimal.time_s - 536.6) / 536.6 < 0.005,
    }
    w = min(100, res.trials)
    if "sac" in res.cases:
        checks[f"sac_mean_last_{w}_le_850_s"] = _summary(res.cases["sac"])[f"mean_time_last_{w}_s"] <= 850.0
    if "two_phase" in res.cases:
        checks[f"two_phase_mean_last_{w}_le_620_s"] = (
            _summary(res.cases["two_phase"])[f"mean_time_last_{w}_s"] <= 620.0
        )
    if "sac" in res.cases and "two_phase" in res.cases:
        checks["cumulative_reward_sac_better_than_two_phase"] = bool(
            np.mean(cases["sac"]["cumulative_reward"]) > np.mean(cases["two_phase"]["cumulative_reward"])
        )
    return {
        "experiment": "ship steering, Rosenstein & Barto (2002) section 3.1, Figure 3",
        "checks": checks,
        "optimal_time_s": res.optimal.time_s,
        "optimal_initial_heading_rad": res.optimal.phi0,
        "optimal_transversality_residual_rad": res.optimal.transversality_rad,
        "paper_optimal_time_s": 536.6,
        "supervisor_time_s": res.supervisor_time_s,
        "paper_supervisor_time_s": 1111.0,
        "runs": res.runs,
        "trials": res.trials,
        "seed": res.seed,
        "parameters": dataclasses.asdict(cfg) | {"sigma_rad": cfg.sigma_rad, "max_steps": cfg.max_steps,
                                                 "tile_offsets": "uniform"},
        "failure": {
            "region_km": list(cfg.region),
            "cap_s": cfg.max_steps * cfg.dt,
            "time_to_goal_of_a_failure_s": cfg.max_steps * cfg.dt,
            "return_of_a_failure": -cfg.max_steps * cfg.dt,
        },
        "interpretations": interpretations(cfg),
        "cases": cases,
    }


def plot_figure3(res: ExperimentResult, path: Path) -> None:
    """Figure 3: left, the learned path over the k map; right, time to goal per trial.

    Args:
        res: Experiment results; the left panel uses run 0 of ``sac`` (or the
            first case present).
        path: Output PNG.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    from teleop.tiles import TileCoder

    cfg = res.config
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12.5, 4.8), gridspec_kw={"width_ratios": [1.25, 1]})
    left_case = "sac" if "sac" in res.cases else next(iter(res.cases))
    run0 = res.cases[left_case][0]
    x0, x1, y0, y1 = cfg.region
    # k map: the visitation CMAC's output (capped at 1) on a fine grid.
    tiles = TileCoder(*_tile_coder_args(cfg), n_tilings=cfg.n_tilings)
    gx = np.linspace(x0, x1, 241)
    gy = np.linspace(y0, y1, 121)
    xx, yy = np.meshgrid(gx, gy)
    idx = tiles.active_batch(np.column_stack([xx.ravel(), yy.ravel()]))
    kmap = np.minimum(cfg.k_max, run0.hist[idx].sum(axis=1)).reshape(xx.shape)
    ax0.imshow(kmap, origin="lower", extent=(x0, x1, y0, y1), cmap="gray_r", vmin=0.0, vmax=1.0,
               aspect="equal", interpolation="nearest")
    ax0.plot(res.optimal.xy[:, 0], res.optimal.xy[:, 1], color="tab:blue", lw=2.2,
             label=f"optimal ({res.optimal.time_s:.1f} s)")
    ax0.plot(res.supervisor_path[:, 0], res.supervisor_path[:, 1], color="tab:orange", lw=1.6, ls="--",
             label=f"supervisor ({res.supervisor_time_s:.0f} s)")
    t_last = run0.time_s[-1]
    ok = bool(run0.success[-1])
    ax0.plot(run0.path[:, 0], run0.path[:, 1], color="tab:red", lw=1.6,
             label=f"{left_case} after {res.trials} trials ({t_last:.0f} s{'' if ok else ', failed'})")
    ax0.add_patch(Circle((0.0, 0.0), cfg.goal_radius, color="tab:green", zorder=5))
    ax0.plot(*cfg.start, "o", color="k", ms=5, zorder=6)
    # The current u = -C y [km/s], drawn as arrows of length 0.5 km per C.
    for yv in np.linspace(y0 + 0.5, y1 - 0.5, 6):
        ax0.annotate("", xy=(8.0 - 0.5 * yv, yv), xytext=(8.0, yv),
                     arrowprops={"arrowstyle": "->", "color": "tab:cyan", "lw": 1.2})
    ax0.text(8.0, y1 - 0.25, "current", color="tab:cyan", ha="center", fontsize=8)
    ax0.set_xlim(x0, x1)
    ax0.set_ylim(y0, y1)
    ax0.set_xlabel("x [km]")
    ax0.set_ylabel("y [km]")
    ax0.set_title(f"k map (white 0, black 1) and paths, run 0 of {left_case}")
    ax0.legend(loc="lower left", fontsize=8, framealpha=0.9)

    colors = {"sac": "tab:red", "two_phase": "tab:purple", "rl_alone": "tab:gray", "eq2": "tab:brown",
              "sac_stochastic": "tab:green"}
    labels = {"sac": "supervised actor-critic", "two_phase": f"two-phase (after {cfg.n_seed_trials} seed trials)",
              "rl_alone": "RL alone", "eq2": "Eq. 2", "sac_stochastic": "footnote 2: k as a probability"}
    for name in ("sac", "two_phase", "sac_stochastic"):
        if name not in res.cases:
            continue
        t = np.array([r.time_s[r.n_seed:] for r in res.cases[name]])
        trial = np.arange(1, t.shape[1] + 1)
        mean = t.mean(axis=0)
        lo, hi = np.percentile(t, 10, axis=0), np.percentile(t, 90, axis=0)
        ax1.fill_between(trial, lo, hi, color=colors[name], alpha=0.2, lw=0)
        ax1.plot(trial, mean, color=colors[name], lw=1.4, label=f"{labels[name]}, mean of {t.shape[0]} runs")
    ax1.axhline(res.supervisor_time_s, color="tab:orange", ls="--", lw=1.2,
                label=f"supervisor {res.supervisor_time_s:.0f} s")
    ax1.axhline(res.optimal.time_s, color="tab:blue", ls="-", lw=1.2, label=f"optimal {res.optimal.time_s:.1f} s")
    ax1.set_xlabel("trial (reinforcement-learning trials)")
    ax1.set_ylabel(f"time to goal [s] (a failure counts {cfg.max_steps * cfg.dt:.0f} s)")
    ax1.set_ylim(400, 1500)
    ax1.set_xlim(1, max(res.trials, 2))  # one trial: an axis of width 0 warns
    ax1.set_title("time to goal (line: mean; band: 10th-90th percentile over runs)")
    ax1.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def cli_main(args: argparse.Namespace) -> int:
    """``teleop ship``: runs the cases, writes results.json and fig3.png to ``--out``."""
    from tqdm import tqdm

    cases = parse_cases(args.cases)  # the seed is checked by the parser and by run_experiment
    td_scale = getattr(args, "td_scale", None)
    if td_scale is not None and not (math.isfinite(td_scale) and td_scale >= 0.0):
        raise ConfigError(f"ship: --td-scale must be a finite number >= 0, got {td_scale}")
    config = ShipConfig() if td_scale is None else ShipConfig(td_scale=td_scale)
    total = check_total_trials(config, cases, args.runs, args.trials)
    with tqdm(total=total, desc="ship", unit="trial", file=sys.stderr, leave=False) as bar:
        res = run_experiment(config, cases, args.runs, args.trials, args.seed, progress=bar.update)
    out = Path(args.out)
    payload = json.dumps(results_dict(res), indent=1) + "\n"
    write_together(out, {"results.json": lambda p: p.write_text(payload), "fig3.png": lambda p: plot_figure3(res, p)})
    print(f"optimal {res.optimal.time_s:.1f} s, supervisor {res.supervisor_time_s:.0f} s")
    for name, runs in res.cases.items():
        s = _summary(runs)
        w = min(100, args.trials)
        print(
            f"{name:10s} mean time last {w}: {s[f'mean_time_last_{w}_s']:7.1f} s, "
            f"first {w}: {s[f'mean_time_first_{w}_s']:7.1f} s, success {s['success_rate']:.3f}, "
            f"cumulative reward {s['mean_cumulative_reward']:.4g}"
        )
    print(f"wrote {out / 'results.json'} and {out / 'fig3.png'}")
    return 0
