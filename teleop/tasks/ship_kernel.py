"""Compiled hot loop of the ship-steering experiment (numba).

This is the same algorithm as the per-step reference in :mod:`teleop.tasks.ship`
(built from :class:`teleop.tiles.TileCoder`,
:class:`teleop.learner.SupervisedActorCritic` and :mod:`teleop.gain`), written
out for speed. Every floating-point operation is spelled in the same order as
there, so that the two agree bit for bit (a test checks it):

* tile index: the contract's uniform-offset formula,
  ``q_d = floor((clip(x_d) - low_d) / w_d + t / T)``,
  ``index = t * n_0 n_1 + q_0 n_1 + q_1``;
* a CMAC output is the sum of its 25 active weights in NumPy's pairwise order
  (eight partial sums, see :func:`teleop.kernels.np_sum`), which is what ``theta[idx].sum()``
  computes;
* Figure 2 with replacing traces and the learner's trace cutoff, Eq. 1 or
  Eq. 2 with ``td_scale`` on delta, step sizes divided by the number of tilings;
* exploration ``a_E = rng.normal(0, sigma)`` drawn from the run's own
  ``np.random.Generator`` (numba draws the same numbers as NumPy), one draw per
  decision, exactly as ``SupervisedActorCritic.explore`` (held over decisions
  when ``explore_corr`` > 0).

Gain modes: 0 = visitation histogram (section 3.1), 1 = constant k,
2 = trial schedule (k = 0 for the first ``n_sched`` trials, then ``k_after``),
3 = :class:`teleop.gain.TrustGain` (the histogram with an earned floor of trust).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from teleop.kernels import np_sum as _np_sum
from teleop.kernels import replace_traces

__all__ = ["GAIN_CONSTANT", "GAIN_SCHEDULE", "GAIN_TRUST", "GAIN_VISITATION", "run_trials"]

GAIN_VISITATION = 0
"""k from the state-visitation CMAC (section 3.1)."""
GAIN_CONSTANT = 1
"""k fixed (RL alone: k = 1)."""
GAIN_SCHEDULE = 2
"""k = 0 for the first trials, then k_after (the two-phase baseline)."""
GAIN_TRUST = 3
"""k = max(histogram k, trust); trust rises per success, falls per failure (beyond the paper)."""

_TWO_PI = 2.0 * math.pi


@njit(cache=True, nogil=True, inline="always")
def _active(
    x: float,
    y: float,
    low: np.ndarray,
    high: np.ndarray,
    widths: np.ndarray,
    n_dim: np.ndarray,
    offsets: np.ndarray,
    out: np.ndarray,
) -> None:
    """Contract tile indices of the 2-D state (x, y) into ``out``, shape (T,)."""
    zx = (min(max(x, low[0]), high[0]) - low[0]) / widths[0]
    zy = (min(max(y, low[1]), high[1]) - low[1]) / widths[1]
    per = n_dim[0] * n_dim[1]
    for t in range(out.shape[0]):
        qx = np.int64(math.floor(zx + offsets[t]))
        qy = np.int64(math.floor(zy + offsets[t]))
        out[t] = t * per + qx * n_dim[1] + qy


@njit(cache=True, nogil=True)
def run_trials(
    rng: np.random.Generator,
    starts: np.ndarray,
    theta: np.ndarray,
    w: np.ndarray,
    hist: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    widths: np.ndarray,
    n_dim: np.ndarray,
    offsets: np.ndarray,
    speed: float,
    dt: float,
    steps_per_decision: int,
    goal_radius: float,
    region: np.ndarray,
    max_steps: int,
    alpha_n: float,
    beta_n: float,
    gamma: float,
    gamma_lambda: float,
    td_scale: float,
    sigma: float,
    trace_cutoff: float,
    rule_eq2: bool,
    has_super: bool,
    stochastic: bool,
    gain_mode: int,
    k_const: float,
    n_sched: int,
    k_after: float,
    increment: float,
    decay: float,
    k_max: float,
    trust_rise: float,
    trust_fall: float,
    trust_hist: bool,
    explore_corr: float,
    explore_c: float,
    time_out: np.ndarray,
    success_out: np.ndarray,
    return_out: np.ndarray,
    decisions_out: np.ndarray,
    path_out: np.ndarray,
) -> int:
    """Runs ``len(starts)`` trials of ship steering with the supervised actor-critic.

    Weight tables are updated in place. Units: positions [km], time [s],
    headings [rad].

    Args:
        rng: The run's generator; one ``normal(0, sigma)`` per decision.
        starts: Start position of every trial [km], shape (n_trials, 2).
        theta: Critic weights, shape (n_features,), updated in place.
        w: Actor weights (heading), shape (n_features,), updated in place.
        hist: Visitation-histogram weights, shape (n_features,), in place.
        low: Tile-coder lower bounds [km], shape (2,).
        high: Tile-coder upper bounds [km], shape (2,).
        widths: Tile widths [km], shape (2,).
        n_dim: Tiles per dimension, int64, shape (2,).
        offsets: ``t / T`` per tiling, shape (T,).
        speed: Ship speed C [km/s].
        dt: Euler step [s].
        steps_per_decision: Euler steps between decisions.
        goal_radius: Goal disc radius [km].
        region: (x_min, x_max, y_min, y_max) [km]; leaving it fails the trial.
        max_steps: Trial cap in Euler steps; reaching it fails the trial.
        alpha_n: alpha / T.
        beta_n: beta / T.
        gamma: Discount factor.
        gamma_lambda: gamma * lambda.
        td_scale: Footnote 3's scale on delta in the actor update.
        sigma: Exploration std [rad].
        trace_cutoff: Traces below it are zeroed (learner's cutoff; 0 = exact).
        rule_eq2: Eq. 2 instead of Eq. 1.
        has_super: Whether a supervisor exists (False: k_used = 1, no a_S term).
        stochastic: Footnote 2: k_used is 1 with probability k, else 0 (one ``rng.random()``
            per decision, after the exploration draw, as ``SupervisedActorCritic.composite``).
        gain_mode: GAIN_VISITATION, GAIN_CONSTANT or GAIN_SCHEDULE.
        k_const: k of GAIN_CONSTANT.
        n_sched: Supervised trials of GAIN_SCHEDULE.
        k_after: k after them.
        increment: Histogram increment per visited tile per trial.
        decay: Histogram decay per trial.
        k_max: Cap on k.
        trust_rise: GAIN_TRUST: trust gained per successful trial.
        trust_fall: GAIN_TRUST: fraction of trust lost per failed trial.
        trust_hist: GAIN_TRUST: k = max(histogram k, trust); False: k = trust.
        explore_corr: rho of the held exploration (``LearnerConfig.explore_corr``; 0 = independent draws).
        explore_c: sqrt(1 - rho^2).
        time_out: Time to goal per trial [s] (max_steps * dt on failure), out.
        success_out: Goal reached per trial, out.
        return_out: Sum of rewards per trial, out.
        decisions_out: Decisions per trial, out.
        path_out: Positions of the last trial, shape (max_steps + 1, 2), out.

    Returns:
        Number of valid rows in ``path_out``.
    """
    n_trials = starts.shape[0]
    n_tilings = offsets.shape[0]
    n_feat = theta.shape[0]
    idx = np.empty(n_tilings, dtype=np.int64)
    idx_next = np.empty(n_tilings, dtype=np.int64)
    e = np.zeros(n_feat)
    live = np.empty(n_feat, dtype=np.int64)
    visited = np.zeros(hist.shape[0], dtype=np.bool_)
    vis_list = np.empty(hist.shape[0], dtype=np.int64)
    r2 = goal_radius * goal_radius
    path_len = 0
    trust = 0.0
    uses_hist = gain_mode == 0 or gain_mode == 3
    for trial in range(n_trials):
        # begin_trial: e <- 0.
        n_live = 0
        n_vis = 0
        x = starts[trial, 0]
        y = starts[trial, 1]
        steps = 0
        done = False
        ok = False
        total = 0.0
        n_dec = 0
        noise = 0.0
        last = trial == n_trials - 1
        if last:
            path_out[0, 0] = x
            path_out[0, 1] = y
            path_len = 1
        while not done:
            _active(x, y, low, high, widths, n_dim, offsets, idx)
            a_actor = _np_sum(w, idx)
            a_explore = rng.normal(0.0, sigma)
            if explore_corr != 0.0:  # as SupervisedActorCritic.explore: the draw held over decisions
                noise = explore_corr * noise + explore_c * a_explore
                a_explore = noise
            # Gain scheduler: k(s), then observe(s).
            if gain_mode == 0:
                k = min(k_max, _np_sum(hist, idx))
            elif gain_mode == 3:
                k = max(min(k_max, _np_sum(hist, idx)), trust) if trust_hist else trust
            elif gain_mode == 1:
                k = k_const
            else:
                k = 0.0 if trial < n_sched else k_after
            if uses_hist:
                for j in range(n_tilings):
                    i = idx[j]
                    if not visited[i]:
                        visited[i] = True
                        vis_list[n_vis] = i
                        n_vis += 1
            mine = a_actor + a_explore
            a_super = 0.0
            if has_super:
                # Supervisor: straight at the origin, on the branch nearest a_A.
                d = math.atan2(-y, -x) - a_actor
                d = d - _TWO_PI * math.floor((d + math.pi) / _TWO_PI)
                a_super = a_actor + d
                if stochastic:
                    k_used = 1.0 if rng.random() < k else 0.0
                else:
                    k_used = k
                heading = k_used * mine + (1.0 - k_used) * a_super
            else:
                k_used = 1.0
                heading = mine
            # Eq. 3 by Euler steps until the next decision, the goal or a failure.
            ch = math.cos(heading)
            sh = math.sin(heading)
            n = 0
            terminal = False
            penalty = 0.0
            while n < steps_per_decision:
                x, y = x + dt * (speed * (ch - y)), y + dt * (speed * sh)
                n += 1
                steps += 1
                if last:
                    path_out[path_len, 0] = x
                    path_out[path_len, 1] = y
                    path_len += 1
                if x * x + y * y <= r2:
                    terminal = True
                    ok = True
                    break
                if x < region[0] or x > region[1] or y < region[2] or y > region[3]:
                    # Leaving the region costs what drifting until the cap would.
                    terminal = True
                    penalty = (max_steps - steps) * dt
                    break
                if steps >= max_steps:
                    terminal = True
                    break
            r = -(n * dt) - penalty
            total += r
            n_dec += 1
            # ---- learner.update (Figure 2) ----
            if terminal:
                v_next = 0.0
            else:
                _active(x, y, low, high, widths, n_dim, offsets, idx_next)
                v_next = _np_sum(theta, idx_next)
            delta = r + gamma * v_next - _np_sum(theta, idx)
            # Replacing traces and the critic's step.
            n_live = replace_traces(theta, e, live, n_live, idx, gamma_lambda, trace_cutoff, beta_n * delta)
            # Actor: Eq. 1 (or Eq. 2) on the tiles active at s.
            grad = (k_used * td_scale * delta) * a_explore
            if has_super and k_used != 1.0:
                err = a_super - a_actor
                if rule_eq2:
                    grad = grad + ((1.0 - k_used) * td_scale * delta) * err
                else:
                    grad = grad + (1.0 - k_used) * err
            step_a = alpha_n * grad
            for j in range(n_tilings):
                w[idx[j]] += step_a
            if terminal:
                done = True
        # end_trial: clear traces, update the histogram (decay all, +increment per visited tile).
        for j in range(n_live):
            i = live[j]
            e[i] = 0.0
        if uses_hist:
            for i in range(hist.shape[0]):
                hist[i] *= decay
            for j in range(n_vis):
                i = vis_list[j]
                hist[i] += increment
                visited[i] = False
        if gain_mode == 3:
            if ok:
                trust = min(k_max, trust + trust_rise)
            else:
                trust = trust * (1.0 - trust_fall)
        time_out[trial] = steps * dt if ok else max_steps * dt
        success_out[trial] = ok
        return_out[trial] = total
        decisions_out[trial] = n_dec
    return path_len
