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
(as ``sac`` but Eq. 2, Benbrahim & Franklin); beyond the paper, ``sac_trust`` and
``sac_recipe`` with their ablations (docs/scheduler.md).
"""

from __future__ import annotations

import dataclasses
import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Callable, Literal, Sequence

import numpy as np

from teleop.errors import ConfigError, check_count, check_number
from teleop.gain import ConstantGain, HistogramConfig, TrialSchedule, TrustConfig
from teleop.learner import LearnerConfig, SupervisedActorCritic
from teleop.session import Session, SessionConfig
from teleop.supervisors.base import Supervisor
from teleop.tasks import zermelo
from teleop.tasks.base import Task, Transition
from teleop.tiles import MAX_FEATURES, TileCoder

__all__ = [
    "CASES",
    "ExperimentResult",
    "RunResult",
    "ShipCase",
    "ShipConfig",
    "parse_cases",
    "run_case",
    "run_experiment",
    "run_reference",
    "supervisor_heading",
    "supervisory_error_deg",
    "supervisor_rollout",
]


SHIP_LEARNER = LearnerConfig(alpha=0.1, beta=0.3, gamma=1.0, lam=0.7, sigma=(math.radians(10.0),), td_scale=0.04,
                             critic_init=-1000.0, actor_init=(math.pi,), trace_cutoff=1e-4)
"""Figure 2's parameters for ship steering (section 3.1): exploration 10 deg on the heading;
footnote 3's scale 1/25 (delta in seconds, a decision lasts 25 s; 1.0 diverges, see
docs/ship.md); the critic at -1000 s everywhere; the actor steering left (pi)."""

SHIP_RECIPE: tuple[tuple[str, Any], ...] = (
    ("explore_corr", 0.8), ("sigma", (math.radians(15.0),)), ("beta", 1.0), ("lam", 0.9), ("critic_init", -500.0))
"""Beyond the paper: the learner changes of the ``sac_recipe`` case (docs/scheduler.md): exploration
held over about nine decisions and wider, a critic that learns three times faster, with longer
traces and a start nearer the achievable times. The gain stays the paper's histogram."""

_RECIPE_ABLATIONS = (
    ("recipe_no_hold", "explore_corr", "independent exploration draws (explore_corr 0)"),
    ("recipe_paper_sigma", "sigma", "the paper's exploration spread (10 deg)"),
    ("recipe_paper_beta", "beta", "the paper's critic step (beta 0.3)"),
    ("recipe_paper_lam", "lam", "the paper's traces (lambda 0.7)"),
    ("recipe_paper_init", "critic_init", "the paper's critic start (-1000 s)"),
)
"""(case, learner field put back to SHIP_LEARNER's value, what that removes)."""


def _recipe_without(field: str) -> tuple[tuple[str, Any], ...]:
    return tuple((f, v) for f, v in SHIP_RECIPE if f != field)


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
    learner: LearnerConfig = SHIP_LEARNER
    """Figure 2's parameters (the heading is the one action dimension)."""
    histogram: HistogramConfig = HistogramConfig()
    """The visitation histogram (section 3.1: +0.0008 per visited tile, decay 0.999, k <= 1)."""
    trust: TrustConfig = TrustConfig()
    """Beyond the paper: the trust floor of the ``sac_trust`` case (docs/scheduler.md)."""
    n_seed_trials: int = 1000
    """Two-phase baseline: supervised seed trials (k = 0) before k = 1."""
    seed_region: tuple[float, float, float, float] = (0.0, 6.0, -2.0, 2.0)
    """(x_min, x_max, y_min, y_max) [km] of the seed trials' random starts."""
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
        check_number("max_time_s", self.max_time_s, lo=0, where=w)
        if self.learner.n_actions != 1:
            raise ConfigError(f"ship: the learner has one action (the heading), got sigma {self.learner.sigma}")
        if self.learner.td_anneal is not None:  # the kernel's footnote-3 scale is one number per run
            raise ConfigError(f"ship: td_anneal is not supported by the ship's runs, got {self.learner.td_anneal}")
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
        return self.learner.sigma[0]

    @property
    def sigma_deg(self) -> float:
        """Exploration std [deg]."""
        return math.degrees(self.learner.sigma[0])


@dataclass(frozen=True)
class ShipCase:
    """One line of Figure 3 (or of the extra comparisons)."""

    name: str
    """Key in results.json."""
    description: str
    """One sentence for the README and results.json."""
    gain: Literal["visitation", "constant", "schedule", "trust"]
    """How k is set: visitation histogram, constant, k = 0 then 1 by trial, or the histogram
    with a trust floor (:class:`teleop.gain.TrustGain`)."""
    rule: Literal["eq1", "eq2"]
    """Actor update rule."""
    supervised: bool
    """Whether a supervisor exists (False: a_S is None, k_used = 1)."""
    seeded: bool
    """Whether the run starts with config.n_seed_trials supervised seed trials."""
    stochastic: bool = False
    """Footnote 2: k is the probability of the actor's heading instead of a blend."""
    trust_changes: tuple[tuple[str, Any], ...] = ()
    """Fields of ``ShipConfig.trust`` this case changes (the ablations of the trust gain)."""
    learner_changes: tuple[tuple[str, Any], ...] = ()
    """Fields of ``ShipConfig.learner`` this case changes (the recipe and its ablations)."""

    def learner_config(self, config: ShipConfig) -> LearnerConfig:
        """The learner parameters of this case under ``config``."""
        return dataclasses.replace(config.learner, **dict(self.learner_changes))

    def trust_config(self, config: ShipConfig) -> TrustConfig:
        """The trust parameters of this case under ``config``."""
        return dataclasses.replace(config.trust, **dict(self.trust_changes))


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
        ShipCase("sac_trust", "beyond the paper: as sac but k = max(histogram k, trust), trust rising per "
                 "successful trial and falling per failed one (teleop.gain.TrustGain)",
                 "trust", "eq1", True, False),
        ShipCase("trust_only", "ablation of sac_trust: k = trust everywhere, the histogram unused",
                 "trust", "eq1", True, False, trust_changes=(("histogram", False),)),
        ShipCase("trust_no_fall", "ablation of sac_trust: a failure leaves the trust as it is (fall = 0)",
                 "trust", "eq1", True, False, trust_changes=(("fall", 0.0),)),
        ShipCase("sac_recipe", "beyond the paper: as sac (the histogram k) with exploration held over "
                 "decisions (explore_corr 0.8, sigma 15 deg) and a faster critic (beta 1, lambda 0.9, "
                 "starting at -500 s)", "visitation", "eq1", True, False, learner_changes=SHIP_RECIPE),
        *(ShipCase(name, f"ablation of sac_recipe: {what}", "visitation", "eq1", True, False,
                   learner_changes=_recipe_without(field))
          for name, field, what in _RECIPE_ABLATIONS),
        ShipCase("recipe_trust", "ablation of sac_recipe: the trust gain (sac_trust's) instead of the histogram",
                 "trust", "eq1", True, False, learner_changes=SHIP_RECIPE),
        ShipCase("recipe_no_super", "ablation of sac_recipe: no supervisor (k = 1 from the first trial)",
                 "constant", "eq1", False, False, learner_changes=SHIP_RECIPE),
    )
}
"""The experiment's cases, by name."""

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
    lc, hc = spec.learner_config(config), config.histogram
    theta = np.full(n_feat, lc.critic_init / n_t)
    w = np.full(n_feat, lc.actor_init[0] / n_t)
    hist = np.zeros(n_feat)
    time_s = np.empty(n_total)
    success = np.zeros(n_total, dtype=np.bool_)
    returns = np.empty(n_total)
    decisions = np.empty(n_total, dtype=np.int64)
    path = np.empty((config.max_steps + 1, 2))
    from teleop.tasks import ship_kernel  # numba: imported by the runs, not by --help

    gain_mode = {"visitation": ship_kernel.GAIN_VISITATION, "constant": ship_kernel.GAIN_CONSTANT,
                 "schedule": ship_kernel.GAIN_SCHEDULE, "trust": ship_kernel.GAIN_TRUST}[spec.gain]
    tc = spec.trust_config(config)
    m = ship_kernel.run_trials(
        rng, starts, theta, w, hist, low, high, widths, n_dim, offsets,
        config.speed, config.dt, config.decision_steps, config.goal_radius,
        np.array(config.region, dtype=np.float64), config.max_steps,
        lc.alpha / n_t, lc.beta / n_t, lc.gamma, lc.gamma * lc.lam,
        lc.td_scale, lc.sigma[0], lc.trace_cutoff,
        spec.rule == "eq2", spec.supervised, spec.stochastic, gain_mode,
        1.0, config.n_seed_trials if spec.seeded else 0, 1.0,
        hc.increment, hc.decay, hc.k_max, tc.rise, tc.fall, tc.histogram,
        lc.explore_corr, math.sqrt(1.0 - lc.explore_corr * lc.explore_corr),
        time_s, success, returns, decisions, path,
    )  # fmt: skip
    return RunResult(time_s, success, returns, decisions, path[:m].copy(), theta, w, hist,
                     config.n_seed_trials if spec.seeded else 0)


# ---------------------------------------------------------- reference path
@dataclass(frozen=True, eq=False)
class ShipObservation:
    """What the ship's learner and supervisor see after a decision."""

    s: np.ndarray
    """Position (x, y) [km], the learner's state."""
    time: float
    """Time since the trial started [s]."""


class ShipTask(Task):
    """Ship steering (Eq. 3): one decision per control step, the trials' starts given in advance.

    A decision integrates ``decision_steps`` Euler steps of Eq. 3 at the chosen
    heading, stopping at the step that enters the goal disc; the reward is
    -(seconds elapsed). Leaving the region fails the trial and is charged the
    rest of the cap; reaching the cap fails it too. Every ending is terminal.

    Args:
        config: Task parameters.
        starts: The start of every trial in order [km], (n, 2); trials past the end reuse the last.
    """

    def __init__(self, config: ShipConfig, starts: np.ndarray) -> None:
        self.config = config
        self._starts = np.asarray(starts, dtype=np.float64)
        self._trial = -1
        self.action_low = np.array([-math.inf])
        self.action_high = np.array([math.inf])
        self.control_dt = config.decision_steps * config.dt
        self.x = self.y = 0.0
        self.steps = 0
        self.path: list[tuple[float, float]] = []
        """The current trial's positions after every Euler step, its start first [km]."""
        self.reached = False

    def reset(self, rng: np.random.Generator | None = None, *, target: str | None = None) -> ShipObservation:
        self._trial = min(self._trial + 1, len(self._starts) - 1)
        self.x, self.y = float(self._starts[self._trial, 0]), float(self._starts[self._trial, 1])
        self.steps = 0
        self.reached = False
        self.path = [(self.x, self.y)]
        return self.observe()

    def observe(self) -> ShipObservation:
        return ShipObservation(np.array([self.x, self.y]), self.steps * self.config.dt)

    def step(self, action: np.ndarray) -> Transition:
        cfg = self.config
        c, dt, r2 = cfg.speed, cfg.dt, cfg.goal_radius * cfg.goal_radius
        x_min, x_max, y_min, y_max = cfg.region
        ch, sh = math.cos(float(action[0])), math.sin(float(action[0]))
        x, y = self.x, self.y
        n, penalty, outcome = 0, 0.0, None
        while n < cfg.decision_steps:
            x, y = x + dt * (c * (ch - y)), y + dt * (c * sh)
            n += 1
            self.steps += 1
            self.path.append((x, y))
            if x * x + y * y <= r2:
                outcome = "success"
                break
            if x < x_min or x > x_max or y < y_min or y > y_max:
                outcome, penalty = "left_region", (cfg.max_steps - self.steps) * dt
                break
            if self.steps >= cfg.max_steps:
                outcome = "timeout"
                break
        self.x, self.y, self.reached = x, y, outcome == "success"
        return Transition(self.observe(), -(n * dt) - penalty, outcome, outcome is not None)

    def express(self, a_super: np.ndarray, a_actor: np.ndarray) -> np.ndarray:
        """The supervisor's heading on the branch nearest the actor's (angles on the circle)."""
        return np.array([_wrap_near(float(a_super[0]), float(a_actor[0]))])

    def parameters(self) -> dict[str, Any]:
        return {"ship": dataclasses.asdict(self.config)}


class SteerToOrigin(Supervisor):
    """The ship's hand-crafted supervisor: steer straight at the origin (section 3.1)."""

    def act(self, observation: ShipObservation) -> np.ndarray:
        return np.array([supervisor_heading(float(observation.s[0]), float(observation.s[1]))])


def run_reference(config: ShipConfig, case: str, run: int, n_trials: int, seed: int) -> RunResult:
    """The same run as :func:`run_case`, one step of Figure 2 at a time: a :class:`~teleop.session.Session`
    over :class:`ShipTask` with the learner and the gain schedulers of :mod:`teleop.gain`.

    Args:
        config: Parameters.
        case: A key of :data:`CASES`.
        run: Run index.
        n_trials: RL trials.
        seed: Master seed, >= 0.

    Returns:
        The same fields as :func:`run_case`.
    """
    spec = _check_run_args(case, n_trials, seed)
    rng, start_rng = _streams(seed, run)
    starts = _starts(config, spec, n_trials, start_rng)
    low, high, widths = _tile_coder_args(config)
    tiles = TileCoder(low, high, widths, n_tilings=config.n_tilings, offsets="uniform")
    learner = SupervisedActorCritic(tiles, tiles, dataclasses.replace(spec.learner_config(config), rule=spec.rule), rng)
    n_seed = config.n_seed_trials if spec.seeded else 0
    scheduler: Any
    if spec.gain == "visitation":
        scheduler = config.histogram.build(tiles)
    elif spec.gain == "trust":
        scheduler = spec.trust_config(config).build(config.histogram.build(tiles))
    elif spec.gain == "constant":
        scheduler = ConstantGain(1.0)
    else:
        scheduler = TrialSchedule(n_seed, k_after=1.0)
    task = ShipTask(config, starts)
    session = Session(task, learner, scheduler, SessionConfig(stochastic_k=spec.stochastic),
                      supervisor=SteerToOrigin() if spec.supervised else None)
    n_total = starts.shape[0]
    time_s = np.empty(n_total)
    success = np.zeros(n_total, dtype=np.bool_)
    returns = np.empty(n_total)
    decisions = np.empty(n_total, dtype=np.int64)
    path: list[tuple[float, float]] = []
    for trial in range(n_total):
        path = task.path  # this trial's: the reset after its last step starts a new list
        result = session.run_trial()
        ok = result.outcome == "success"
        time_s[trial] = (len(path) - 1) * config.dt if ok else config.max_steps * config.dt
        success[trial] = ok
        returns[trial] = result.return_
        decisions[trial] = result.steps
    hist = np.zeros(tiles.n_features)
    if spec.gain in ("visitation", "trust"):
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
