"""Supervised actor-critic learner: Figure 2 of the paper in one plain NumPy reading.

Critic: ``V(s) = sum(theta[active(s)])`` over a CMAC, trained by TD(lambda)
with replacing eligibility traces (section 3: "each tile acts as a binary
feature, and so we easily modified the algorithm in Figure 2 to take advantage
of replacing eligibility traces"). Actor: one CMAC weight table per action
dimension, ``pi_A(s)_j = sum(w[active(s), j])``, trained by Eq. 1 (default) or
Eq. 2 (Benbrahim & Franklin). All step sizes are divided by the number of
tilings, so ``alpha`` and ``beta`` are the step sizes of the CMAC output.

One step of Figure 2, as the session drives it::

    a_A = learner.act(s)
    a_E = learner.explore()
    a, k_used = learner.composite(a_A, a_E, a_S, scheduler.k(s))
    ...apply a, observe r, s_next...
    delta = learner.update(s, a_A, a_E, a_S, k_used, r, s_next, terminal)

:meth:`SupervisedActorCritic._figure2` is the update as the paper prints it.
On unhashed tiles the same operations run compiled (``teleop.kernels``), which
keeps the list of nonzero traces so a step touches only those; tests hold the
two bit-identical. Traces that decay below ``trace_cutoff`` (default 1e-4) are
set to exactly 0; with gamma*lambda = 0.7 that is about 26 steps after a tile
was last active. The cut is deterministic; ``trace_cutoff = 0`` is exact TD(lambda).
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from teleop.errors import ConfigError
from teleop.npzfile import _npz_arrays, _open_npz, check_replaceable
from teleop.paths import write_together
from teleop.tiles import TileCoder, TileSpec

# teleop.kernels (numba, ~90 MB and a third of a second to import) is loaded by the
# first learner that runs compiled, so that commands which never learn (inspect,
# --help, a refused flag) start light; tests may replace these names.
td_update: Any = None
np_rows_sum: Any = None


def _load_kernels() -> None:
    global td_update, np_rows_sum
    if td_update is None or np_rows_sum is None:
        from teleop import kernels

        td_update = td_update or kernels.td_update
        np_rows_sum = np_rows_sum or kernels.np_rows_sum


__all__ = ["LearnerConfig", "SupervisedActorCritic"]

_FORMAT = "teleop-learner-1"
_RULES = ("eq1", "eq2")

# Limits on what a learner file may claim, so that a damaged or hostile one is refused
# before anything is allocated for it; a learner of this project is about 1 MB.
MAX_META_BYTES = 1 << 20
"""Largest header (``meta``: config, tile specs, rng state) [bytes]."""
MAX_TILINGS = 1024
"""Most tilings a saved tile coder may have (the paper uses 25)."""
MAX_WEIGHT = 1e9
"""Largest magnitude of a saved weight: far beyond any return or action of the tasks
(the ship's critic starts at -1000); beyond it the sums over tilings lose all meaning."""
BIT_GENERATORS = ("MT19937", "PCG64", "PCG64DXSM", "Philox", "SFC64")
"""numpy's concrete bit generators, the ones a learner file may name."""


@dataclass(frozen=True)
class LearnerConfig:
    """Parameters of Figure 2 (defaults: section 3 of the paper)."""

    alpha: float = 0.1
    """Actor step size alpha (section 3: 0.1); divided by the actor's n_tilings."""
    beta: float = 0.3
    """Critic step size beta (section 3: 0.3); divided by the critic's n_tilings."""
    gamma: float = 1.0
    """Discount factor gamma in [0, 1]."""
    lam: float = 0.7
    """Eligibility-trace decay lambda in [0, 1] (section 3: 0.7)."""
    sigma: tuple[float, ...] = (0.1,)
    """Exploration std per action dim, in the units of the action; its length is n_actions."""
    td_scale: float = 1.0
    """Footnote 3: scale on the TD error delta in the actor update."""
    rule: Literal["eq1", "eq2"] = "eq1"
    """Actor update: "eq1" (the paper's) or "eq2" (Benbrahim & Franklin, delta modulates a_S - a_A)."""
    stochastic_k: bool = False
    """Footnote 2: k is the probability of choosing actor + exploration over the supervisor."""
    critic_init: float = 0.0
    """Initial V(s) for every s (spread as critic_init / n_tilings over the tilings)."""
    actor_init: tuple[float, ...] = (0.0,)
    """Initial pi_A(s) per action dim (length n_actions, or 1 to broadcast)."""
    action_low: tuple[float, ...] | None = None
    """Optional lower clip of a_A per action dim (length n_actions or 1), or None."""
    action_high: tuple[float, ...] | None = None
    """Optional upper clip of a_A per action dim (length n_actions or 1), or None."""
    trace_cutoff: float = 1e-4
    """Traces below this are set to 0 and no longer visited; 0 keeps them (exact TD(lambda))."""
    actor_delta_clip: float = 0.0
    """Beyond the paper: the actor's update uses clip(delta, -c, c) (the critic the real
    delta), so one large TD error (a failure's charge) cannot throw the actor far; 0 = off."""
    explore_corr: float = 0.0
    """Beyond the paper: exploration held over decisions, the correlation rho in [0, 1) of successive draws.
    a_E,t = rho a_E,t-1 + sqrt(1 - rho^2) N(0, sigma) within a trial (0 at its start): a deviation
    lasts about (1 + rho) / (1 - rho) decisions with the same spread sigma; 0 = the paper's
    independent draws."""
    td_anneal: tuple[float, float, float] | None = None
    """Beyond the paper: td_scale falls linearly to FACTOR times itself from START to END trials learnt from.
    (start, end, factor), a trial counted once the learner has updated in it; the late steps of the
    reinforcement term are then small. None (or ()) = constant, the paper's."""

    def __post_init__(self) -> None:
        # Accept lists/arrays for the tuple fields but store tuples of floats (hashable, frozen).
        for name in ("sigma", "actor_init", "action_low", "action_high"):
            value = getattr(self, name)
            if value is None and name.startswith("action_"):
                continue
            object.__setattr__(self, name, _float_tuple(name, value))
        for name in ("alpha", "beta", "td_scale", "critic_init", "trace_cutoff", "gamma", "lam",
                     "actor_delta_clip", "explore_corr"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise ConfigError(f"learner: {name} must be a number, got {value!r}")
            if not np.isfinite(value):
                raise ConfigError(f"learner: {name} must be finite, got {value!r}")
            object.__setattr__(self, name, float(value))
        for name in ("alpha", "beta", "td_scale"):
            if getattr(self, name) < 0:
                raise ConfigError(f"learner: {name} must be >= 0, got {getattr(self, name)}")
        for name in ("gamma", "lam"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"learner: {name} must be in [0, 1], got {getattr(self, name)}")
        if self.actor_delta_clip < 0:
            raise ConfigError(f"learner: actor_delta_clip must be >= 0 (0 = off), got {self.actor_delta_clip}")
        if not 0.0 <= self.explore_corr < 1.0:
            raise ConfigError(f"learner: explore_corr must be in [0, 1), got {self.explore_corr}")
        if not 0.0 <= self.trace_cutoff < 1.0:
            raise ConfigError(f"learner: trace_cutoff must be in [0, 1), got {self.trace_cutoff}")
        if self.rule not in _RULES:
            raise ConfigError(f"learner: unknown rule {self.rule!r}; allowed: {', '.join(_RULES)}")
        if not isinstance(self.stochastic_k, (bool, np.bool_)):
            raise ConfigError(f"learner: stochastic_k must be True or False, got {self.stochastic_k!r}")
        object.__setattr__(self, "stochastic_k", bool(self.stochastic_k))
        n = len(self.sigma)
        if n == 0:
            raise ConfigError("learner: sigma must have one entry per action dimension, got ()")
        if any(s < 0 for s in self.sigma):
            raise ConfigError(f"learner: sigma must be >= 0, got {self.sigma}")
        for name in ("actor_init", "action_low", "action_high"):
            value = getattr(self, name)
            if value is not None and len(value) not in (1, n):
                raise ConfigError(
                    f"learner: {name} must have 1 or {n} entries (len(sigma)), got {len(value)}: {value}"
                )
        if self.td_anneal is not None and len(self.td_anneal) == 0:
            object.__setattr__(self, "td_anneal", None)
        if self.td_anneal is not None:
            anneal = _float_tuple("td_anneal", self.td_anneal)
            if len(anneal) != 3 or not (0.0 <= anneal[0] < anneal[1]) or not 0.0 <= anneal[2] <= 1.0:
                raise ConfigError(f"learner: td_anneal must be (start, end, factor) with 0 <= start < end "
                                  f"and factor in [0, 1], got {self.td_anneal}")
            object.__setattr__(self, "td_anneal", anneal)
        if self.action_low is not None and self.action_high is not None:
            lo, hi = np.broadcast_arrays(np.array(self.action_low), np.array(self.action_high))
            if np.any(lo >= hi):
                raise ConfigError(
                    f"learner: need action_low < action_high, got {self.action_low} and {self.action_high}"
                )

    @property
    def n_actions(self) -> int:
        """Number of action dimensions (``len(sigma)``)."""
        return len(self.sigma)




class SupervisedActorCritic:
    """Figure 2 for deterministic policies and real-valued actions.

    Attributes:
        critic_tiles: CMAC of the critic V(s).
        actor_tiles: CMAC of the actor pi_A(s) (may be the same object).
        config: The frozen parameters.
        rng: The only source of randomness (exploration, footnote 2's k draw).
        n_actions: Number of action dimensions.
    """

    def __init__(
        self,
        critic_tiles: TileCoder,
        actor_tiles: TileCoder,
        config: LearnerConfig,
        rng: np.random.Generator,
    ) -> None:
        """Allocates the weight tables, initialised as ``config`` asks.

        Args:
            critic_tiles: Tile coder over the state for V(s).
            actor_tiles: Tile coder over the state for pi_A(s).
            config: Learner parameters.
            rng: Random generator for exploration and footnote 2's draw.
        """
        if not isinstance(critic_tiles, TileCoder) or not isinstance(actor_tiles, TileCoder):
            raise TypeError("critic_tiles and actor_tiles must be TileCoder instances")
        if not isinstance(config, LearnerConfig):
            raise TypeError(f"config must be a LearnerConfig, got {type(config).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        if critic_tiles.n_dims != actor_tiles.n_dims:
            raise ConfigError(
                f"learner: critic and actor tile coders must see the same state, got "
                f"{critic_tiles.n_dims} and {actor_tiles.n_dims} dimensions"
            )
        self.critic_tiles = critic_tiles
        self.actor_tiles = actor_tiles
        self.config = config
        self.rng = rng
        self.n_actions: int = config.n_actions
        n = self.n_actions

        # Spread the initial outputs over the tilings so that V(s) = critic_init and
        # pi_A(s) = actor_init at every s (each input activates n_tilings tiles).
        self._theta = np.full(critic_tiles.n_features, config.critic_init / critic_tiles.n_tilings)
        init = np.broadcast_to(np.array(config.actor_init, dtype=np.float64), (n,))
        # Rows are features so that w[active(s)] gathers contiguous (n_tilings, n_actions) rows.
        self._w = np.tile(init / actor_tiles.n_tilings, (actor_tiles.n_features, 1))
        self._sigma = np.array(config.sigma, dtype=np.float64)
        self._rho = config.explore_corr
        self._rho_c = math.sqrt(1.0 - config.explore_corr * config.explore_corr)
        self._noise = np.zeros(self.n_actions)  # the held exploration (explore_corr > 0)
        self._low = (
            None
            if config.action_low is None
            else np.broadcast_to(np.array(config.action_low, dtype=np.float64), (n,)).copy()
        )
        self._high = (
            None
            if config.action_high is None
            else np.broadcast_to(np.array(config.action_high, dtype=np.float64), (n,)).copy()
        )
        self._beta_n = config.beta / critic_tiles.n_tilings
        self._alpha_n = config.alpha / actor_tiles.n_tilings
        self._gl = config.gamma * config.lam
        # Hash collisions can repeat an index within one active set; only then do
        # the updates need the slower unbuffered np.add.at / np.unique.
        self._critic_hashed = critic_tiles.memory_size is not None
        self._actor_hashed = actor_tiles.memory_size is not None

        self._e = np.zeros(critic_tiles.n_features)
        # The indices with e != 0, in order of arrival: _live_buf[:_n_live] (see _live).
        self._live_buf = np.zeros(critic_tiles.n_features, dtype=np.int64)
        self._n_live = 0
        # Unhashed tiles never repeat an index within an active set: the update then
        # runs compiled (teleop.kernels.td_update, the same operations; its sums
        # follow NumPy's order up to 128 terms, where NumPy starts to split them).
        self._compiled = not (self._critic_hashed or self._actor_hashed) and max(
            critic_tiles.n_tilings, actor_tiles.n_tilings) <= 128
        if self._compiled:
            _load_kernels()
        self._no_action = np.zeros(self.n_actions)
        # Trials learnt from before this one, and whether this one has updated yet: what
        # td_anneal counts (a trial without an update, an evaluation's, does not count).
        self._trials = 0
        self._updated = False

    def fresh(self, rng: np.random.Generator) -> SupervisedActorCritic:
        """A learner with these tile coders and parameters, as it was before any learning."""
        return SupervisedActorCritic(self.critic_tiles, self.actor_tiles, self.config, rng)

    # -------------------------------------------------------------- access
    @property
    def _live(self) -> np.ndarray:
        """The indices with nonzero traces, in order of arrival (a view)."""
        return self._live_buf[: self._n_live]

    @_live.setter
    def _live(self, live: np.ndarray) -> None:
        n = live.size
        self._live_buf[:n] = live
        self._n_live = n

    @property
    def critic_weights(self) -> np.ndarray:
        """Critic weights theta, shape ``(critic_tiles.n_features,)`` (a view)."""
        return self._theta

    @property
    def actor_weights(self) -> np.ndarray:
        """Actor weights w, one table per action dim, shape ``(n_actions, actor_tiles.n_features)`` (a view)."""
        return self._w.T

    @property
    def traces(self) -> np.ndarray:
        """Eligibility traces e, shape ``(critic_tiles.n_features,)`` (a read-only view)."""
        view = self._e.view()
        view.flags.writeable = False
        return view

    @property
    def n_live_traces(self) -> int:
        """Number of nonzero traces (the entries one update touches)."""
        return self._n_live

    # ---------------------------------------------------------- Figure 2
    @property
    def trials_learnt(self) -> int:
        """Trials in which the learner updated at least once (the current one included)."""
        return self._trials + self._updated

    def td_scale_now(self) -> float:
        """Footnote 3's scale for the current trial: ``td_scale``, annealed by ``td_anneal``."""
        cfg = self.config
        if cfg.td_anneal is None:
            return cfg.td_scale
        start, end, factor = cfg.td_anneal
        done = min(max(self._trials - start, 0.0) / (end - start), 1.0)
        return cfg.td_scale * (1.0 + (factor - 1.0) * done)

    def begin_trial(self) -> None:
        """Clears the eligibility traces, ``e <- 0`` (start of each trial in Figure 2)."""
        if self._updated:
            self._trials += 1
            self._updated = False
        self._e[self._live] = 0.0
        self._n_live = 0
        self._noise[:] = 0.0

    def value(self, s: ArrayLike) -> float:
        """Critic value ``V(s)``.

        Args:
            s: State, shape ``(D,)``.

        Returns:
            V(s), in the units of the return.
        """
        return float(self._theta[self.critic_tiles.active(s)].sum())

    def value_batch(self, states: ArrayLike) -> np.ndarray:
        """``V`` of a batch of states, shape ``(n,)``, from states ``(n, D)``."""
        return self._theta[self.critic_tiles.active_batch(states)].sum(axis=1)

    def act(self, s: ArrayLike) -> np.ndarray:
        """Actor action ``a_A = pi_A(s)``, clipped to the configured bounds.

        Args:
            s: State, shape ``(D,)``.

        Returns:
            a_A, shape ``(n_actions,)``, in the units of the action.
        """
        # take() is w[idx] (the same rows, in order) without fancy indexing's overhead.
        idx = self.actor_tiles.active(s)
        if self._compiled:
            return self._clip(np_rows_sum(self._w, idx))  # the same sum, compiled
        a = np.add.reduce(self._w.take(idx, axis=0), axis=0)
        return self._clip(a)

    def act_batch(self, states: ArrayLike) -> np.ndarray:
        """``pi_A`` of a batch of states, shape ``(n, n_actions)``, from states ``(n, D)``."""
        a = self._w[self.actor_tiles.active_batch(states)].sum(axis=1)
        return self._clip(a)

    def explore(self) -> np.ndarray:
        """Exploratory action ``a_E ~ N(0, sigma)``, shape ``(n_actions,)``; with ``explore_corr``
        rho > 0, the held draw ``rho a_E,prev + sqrt(1 - rho^2) N(0, sigma)`` (0 at each trial's start)."""
        # Bit-identical to rng.normal(0.0, sigma) (loc + scale * z) at a fifth of the cost.
        draw = self.rng.standard_normal(self.n_actions) * self._sigma
        if self._rho == 0.0:
            return draw
        self._noise = self._rho * self._noise + self._rho_c * draw
        return self._noise.copy()

    def composite(
        self,
        a_actor: ArrayLike,
        a_explore: ArrayLike,
        a_super: ArrayLike | None,
        k: float,
        *,
        stochastic: bool | None = None,
    ) -> tuple[np.ndarray, float]:
        """The gain scheduler's blend ``a = k (a_A + a_E) + (1 - k) a_S`` (Figure 2).

        Args:
            a_actor: a_A, shape ``(n_actions,)``.
            a_explore: a_E, shape ``(n_actions,)``.
            a_super: a_S, shape ``(n_actions,)``, or None when nobody supervises
                (then the actor is in full control and ``k_used = 1``).
            k: Interpolation parameter in [0, 1].
            stochastic: Footnote 2's draw for this call; None: ``config.stochastic_k``.

        Returns:
            ``(a, k_used)``: the composite action, shape ``(n_actions,)``, and the
            k to pass to :meth:`update`. With ``stochastic_k`` (footnote 2),
            ``k_used`` is 1 with probability k and 0 otherwise, drawn from ``rng``.

        Raises:
            ConfigError: If k is outside [0, 1].
        """
        if not 0.0 <= k <= 1.0:
            raise ConfigError(f"learner: k must be in [0, 1], got {k!r}")
        mine = np.asarray(a_actor, dtype=np.float64) + np.asarray(a_explore, dtype=np.float64)
        if a_super is None:
            return mine, 1.0
        if self.config.stochastic_k if stochastic is None else stochastic:
            k_used = 1.0 if self.rng.random() < k else 0.0
        else:
            k_used = float(k)
        # Elementwise on plain floats: the same operations as k * mine + (1 - k) * a_S,
        # cheaper than three numpy calls for a few numbers.
        k_super = 1.0 - k_used
        a_s = np.asarray(a_super, dtype=np.float64).tolist()
        return np.array([k_used * m + k_super * s for m, s in zip(mine.tolist(), a_s)]), k_used

    def update(
        self,
        s: ArrayLike,
        a_actor: ArrayLike,
        a_explore: ArrayLike,
        a_super: ArrayLike | None,
        k_used: float,
        r: float,
        s_next: ArrayLike,
        terminal: bool,
    ) -> float:
        """One learning step of Figure 2 after the transition ``s -> s_next``.

        Critic (TD(lambda), replacing traces)::

            e <- gamma lambda e;  e[active(s)] = 1
            delta = r + gamma V(s_next) - V(s)      (V(s_next) = 0 if terminal)
            theta <- theta + (beta / n_tilings) delta e

        Actor, on the tiles active at s (Eq. 1, or Eq. 2 if ``rule == "eq2"``)::

            Eq. 1: w += (alpha / n) [k td_scale delta a_E + (1 - k)(a_S - a_A)]
            Eq. 2: w += (alpha / n) [k td_scale delta a_E + (1 - k) td_scale delta (a_S - a_A)]

        With ``actor_delta_clip`` c > 0 (beyond the paper) the actor's delta is
        clip(delta, -c, c); the critic always learns from the real delta.

        Args:
            s: State the action was taken in, shape ``(D,)``.
            a_actor: a_A that was used, shape ``(n_actions,)``.
            a_explore: a_E that was used, shape ``(n_actions,)``.
            a_super: a_S, shape ``(n_actions,)``, or None (supervisory term 0).
            k_used: The k returned by :meth:`composite`.
            r: Reward received on the transition.
            s_next: Next state, shape ``(D,)``.
            terminal: Whether s_next ends the trial.

        Returns:
            The TD error delta.

        Raises:
            ConfigError: An action of the wrong length, or ``k_used`` outside [0, 1]
                (the compiled update trusts both: a wrong length wrote past the row).
        """
        n = self.n_actions
        if np.shape(a_actor) != (n,) or np.shape(a_explore) != (n,) or (
                a_super is not None and np.shape(a_super) != (n,)):
            raise ConfigError(f"learner update: actions must have {n} entries, got a_A {np.shape(a_actor)}, "
                              f"a_E {np.shape(a_explore)}, a_S {None if a_super is None else np.shape(a_super)}")
        if not 0.0 <= k_used <= 1.0:
            raise ConfigError(f"learner update: k_used must be in [0, 1], got {k_used!r}")
        # act() encoded s already, and s_next is the next step's s: TileCoder.active
        # remembers its last two inputs, so a control step encodes each state once.
        phi = self.critic_tiles.active(s)
        self._updated = True
        phi_actor = phi if self.actor_tiles is self.critic_tiles else self.actor_tiles.active(s)
        if self._compiled:
            return self._update_compiled(phi, phi_actor, a_actor, a_explore, a_super, k_used, r, s_next, terminal)
        return self._figure2(phi, phi_actor, a_actor, a_explore, a_super, k_used, r, s_next, terminal)

    def _figure2(self, phi: np.ndarray, phi_actor: np.ndarray, a_actor: ArrayLike, a_explore: ArrayLike,
                 a_super: ArrayLike | None, k: float, r: float, s_next: ArrayLike, terminal: bool) -> float:
        """Figure 2, line by line, on the tiles ``phi`` active at s (the feature vector of a CMAC).

        This is the definition; the compiled update (:func:`teleop.kernels.td_update`)
        is an accelerator tested bit-identical against it.
        """
        cfg, theta, e, w = self.config, self._theta, self._e, self._w
        td_scale = self.td_scale_now()
        # TD error: delta = r + gamma V(s') - V(s), with V(s') = 0 at a terminal s'.
        v_next = 0.0 if terminal else float(theta[self.critic_tiles.active(s_next)].sum())
        delta = float(r) + cfg.gamma * v_next - float(theta[phi].sum())
        # Eligibility: e <- gamma lambda e, replacing traces on the active tiles (section 3),
        # traces below trace_cutoff dropped to exactly 0.
        e *= self._gl
        if cfg.trace_cutoff > 0.0:
            e[e < cfg.trace_cutoff] = 0.0
        e[phi] = 1.0
        # Critic: theta <- theta + beta delta e (beta divided by the number of tilings).
        theta += (self._beta_n * delta) * e
        # Actor, Eq. 1: w <- w + alpha [k delta aE + (1 - k)(aS - aA)] grad piA(s), with footnote 3's
        # scale on delta; Eq. 2 scales the supervised term by delta too. A CMAC's gradient is 1 on
        # its active tiles. Beyond the paper, actor_delta_clip > 0 clips the actor's delta.
        d = delta if cfg.actor_delta_clip <= 0.0 else min(max(delta, -cfg.actor_delta_clip), cfg.actor_delta_clip)
        grad = (k * td_scale * d) * np.asarray(a_explore, dtype=np.float64)
        if a_super is not None and k != 1.0:
            c_super = 1.0 - k if cfg.rule == "eq1" else (1.0 - k) * td_scale * d
            grad = grad + c_super * (np.asarray(a_super, dtype=np.float64) - np.asarray(a_actor, dtype=np.float64))
        np.add.at(w, phi_actor, self._alpha_n * grad)  # a hashed tile may repeat within phi
        self._live = np.flatnonzero(e)
        return delta

    def _update_compiled(self, idx: np.ndarray, a_idx: np.ndarray, a_actor: ArrayLike, a_explore: ArrayLike,
                         a_super: ArrayLike | None, k_used: float, r: float, s_next: ArrayLike,
                         terminal: bool) -> float:
        """:meth:`update` on unhashed tiles, in one compiled call (the same operations)."""
        cfg = self.config
        idx_next = idx if terminal else self.critic_tiles.active(s_next)  # not read when terminal
        f64 = np.float64
        delta, self._n_live = td_update(
            self._theta, self._e, self._live_buf, self._n_live, idx, idx_next, bool(terminal), float(r),
            cfg.gamma, self._gl, cfg.trace_cutoff, self._beta_n, self._w, a_idx,
            np.asarray(a_explore, dtype=f64), a_super is not None,
            self._no_action if a_super is None else np.asarray(a_super, dtype=f64),
            np.asarray(a_actor, dtype=f64), float(k_used), self.td_scale_now(), cfg.actor_delta_clip,
            cfg.rule != "eq1", self._alpha_n,
        )
        return delta

    # ------------------------------------------------------------ storage
    def save(self, path: str | Path, extra: dict[str, np.ndarray] | None = None) -> None:
        """Writes weights, traces, config, tile coders and rng state to ``.npz``.

        Args:
            path: Output file (written as given, no suffix added).
            extra: More arrays to store beside the learner's (e.g. the session's
                gain schedule, under names starting ``gain_``); :meth:`load` ignores
                them and :func:`load_extra` reads them back.

        Raises:
            ConfigError: If the file cannot be written, or exists and is not a
                learner file (:func:`check_replaceable`).
        """
        meta = {
            "format": _FORMAT,
            "config": dataclasses.asdict(self.config),
            "critic_tiles": dataclasses.asdict(self.critic_tiles.spec),
            "actor_tiles": dataclasses.asdict(self.actor_tiles.spec),
            "same_tiles": self.critic_tiles is self.actor_tiles,
            "rng": _rng_state(self.rng),
            "trials": self._trials,  # td_anneal's count, restored exactly (a snapshot may be mid-trial)
            "updated": self._updated,
        }
        buf = io.BytesIO()
        np.savez(
            buf,
            meta=np.array(json.dumps(meta)),
            critic_weights=self._theta,
            actor_weights=self._w,
            traces=self._e,
            live=self._live,
            **{f"extra_{k}": np.asarray(v) for k, v in (extra or {}).items()},
        )
        path = Path(path)
        check_replaceable(path)
        data = buf.getvalue()
        try:  # through a temporary file: a crash or Ctrl-C never leaves half a learner
            write_together(path.parent, {path.name: lambda p: p.write_bytes(data)})
        except OSError as exc:
            raise ConfigError(f"cannot write learner file {str(path)!r}: {exc.strerror or exc}") from None

    @classmethod
    def load(cls, path: str | Path, rng: np.random.Generator | None = None) -> SupervisedActorCritic:
        """Reads a learner written by :meth:`save`.

        Args:
            path: The ``.npz`` file.
            rng: Generator to use from now on; None restores the saved rng
                state, so the loaded learner continues bit-identically.

        Returns:
            The learner, with weights, traces and config as saved.

        Raises:
            ConfigError: If the file is missing, not a learner file or inconsistent.
        """
        where = f"learner file {str(path)!r}"
        names = ("meta", "critic_weights", "actor_weights", "traces", "live")
        with _open_npz(path, where) as z:
            missing = [k for k in names if f"{k}.npy" not in z.namelist()]
            if missing:
                raise ConfigError(f"{where} is an .npz archive but not a teleop learner file "
                                  f"(no {', '.join(missing)})")
            arrays = _npz_arrays(z, names, where, {"meta": MAX_META_BYTES})
        try:
            meta = json.loads(str(arrays["meta"]))
            if meta.get("format") != _FORMAT:
                raise ConfigError(f"{where} has format {meta.get('format')!r}, expected {_FORMAT!r}")
            config = LearnerConfig(**meta["config"])
            # The tile coders are built, and the learner's tables allocated, only once
            # their sizes match the arrays the file really holds.
            critic = _tile_coder(meta["critic_tiles"], arrays["critic_weights"].shape[:1], where)
            actor = critic if meta["same_tiles"] else _tile_coder(meta["actor_tiles"],
                                                                  arrays["actor_weights"].shape[:1], where)
            gen = rng if rng is not None else _rng_from_state(meta["rng"], where)
        except ConfigError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
            raise ConfigError(f"{where} has a malformed header: {exc}") from None
        expected = {
            "critic_weights": (critic.n_features,),
            "actor_weights": (actor.n_features, config.n_actions),
            "traces": (critic.n_features,),
        }
        for key, shape in expected.items():
            if arrays[key].shape != shape or arrays[key].dtype != np.float64:
                raise ConfigError(
                    f"{where}: {key} has shape {arrays[key].shape} {arrays[key].dtype}, expected {shape} float64"
                )
        for key in ("critic_weights", "actor_weights"):
            _check_weights(arrays[key], key, where)
        traces = arrays["traces"]
        if not np.all((traces >= 0.0) & (traces <= 1.0)):  # also refuses NaN
            raise ConfigError(f"{where}: traces must be in [0, 1] (replacing traces); the file holds others")
        if arrays["live"].dtype.kind not in "iu" or arrays["live"].ndim != 1:
            raise ConfigError(f"{where}: live has {arrays['live'].ndim} dimensions of {arrays['live'].dtype}, "
                              "expected one of integers")
        learner = cls(critic, actor, config, gen)
        live = arrays["live"].astype(np.int64)
        if live.size and (live.min() < 0 or live.max() >= critic.n_features):
            raise ConfigError(f"{where}: trace indices out of range")
        if np.count_nonzero(traces) != live.size or not np.all(traces[live] != 0.0):
            # update() relies on it: a trace is nonzero exactly while it is in the live list.
            raise ConfigError(f"{where}: the nonzero traces and the live trace indices disagree")
        learner._theta[:] = arrays["critic_weights"]
        learner._w[:] = arrays["actor_weights"]
        learner._e[:] = traces
        learner._live = live
        trials, updated = meta.get("trials", 0), meta.get("updated", False)
        if isinstance(trials, bool) or not isinstance(trials, int) or trials < 0 or not isinstance(updated, bool):
            raise ConfigError(f"{where}: trials must be a count >= 0 and updated true or false, "
                              f"got {trials!r} and {updated!r}")
        learner._trials, learner._updated = trials, updated
        return learner

    # ------------------------------------------------------------ helpers
    def _clip(self, a: np.ndarray) -> np.ndarray:
        if self._low is not None:
            a = np.maximum(a, self._low)
        if self._high is not None:
            a = np.minimum(a, self._high)
        return a


def _float_tuple(name: str, value: Any) -> tuple[float, ...]:
    """``value`` as a tuple of finite floats, or a ConfigError naming ``name``."""
    try:
        arr = np.array(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f"learner: {name} must be a sequence of numbers, got {value!r}") from None
    if np.ndim(value) > 1:
        raise ConfigError(f"learner: {name} must be one-dimensional, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"learner: {name} must be finite, got {value!r}")
    return tuple(float(v) for v in arr)


def _tile_coder(spec: Any, n_weights: tuple[int, ...], where: str) -> TileCoder:
    """A saved tile coder, its size checked against the weights saved with it before it is built."""
    spec = TileSpec(**spec)
    n_tilings, memory_size = spec.n_tilings, spec.memory_size
    if isinstance(n_tilings, bool) or not isinstance(n_tilings, int) or not 1 <= n_tilings <= MAX_TILINGS:
        raise ConfigError(f"{where}: a tile coder with n_tilings {n_tilings!r}; allowed: an integer "
                          f"in [1, {MAX_TILINGS}]")
    if memory_size is not None and (isinstance(memory_size, bool) or not isinstance(memory_size, int)
                                    or (memory_size,) != n_weights):
        raise ConfigError(f"{where}: a tile coder with memory_size {memory_size!r}, but "
                          f"{n_weights[0] if n_weights else 0} weights")
    coder = TileCoder.from_spec(spec)
    if (coder.n_features,) != n_weights:
        raise ConfigError(f"{where}: its tile coder has {coder.n_features} features, but "
                          f"{n_weights[0] if n_weights else 0} weights are saved")
    return coder


def _check_weights(w: np.ndarray, key: str, where: str) -> None:
    """Refuse NaN, inf and absurd magnitudes (:data:`MAX_WEIGHT`): such an actor never succeeds."""
    if not np.all(np.isfinite(w)):
        bad = int(np.count_nonzero(~np.isfinite(w)))
        raise ConfigError(f"{where}: {key} holds {bad} NaN or infinite values; a learner's weights must be finite")
    top = float(np.abs(w).max()) if w.size else 0.0
    if top > MAX_WEIGHT:
        raise ConfigError(f"{where}: {key} holds a weight of magnitude {top:.3g}; allowed: at most {MAX_WEIGHT:g}")


def _rng_state(rng: np.random.Generator) -> dict[str, Any]:
    """The bit generator's state (JSON-safe: Python ints are unbounded)."""
    return rng.bit_generator.state


def _rng_from_state(state: dict[str, Any], where: str) -> np.random.Generator:
    """A Generator whose bit generator continues from ``state``."""
    name = state["bit_generator"]
    if name not in BIT_GENERATORS:  # the abstract BitGenerator, or anything else numpy exports, is refused
        raise ConfigError(f"{where} names an unknown bit generator {name!r}; allowed: {', '.join(BIT_GENERATORS)}")
    bit = getattr(np.random, name)()
    bit.state = state
    return np.random.Generator(bit)
