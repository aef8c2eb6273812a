"""Compiled pieces of the learner's step (numba), in NumPy's order of operations.

Each function here computes what a few NumPy calls in :mod:`teleop.learner`
compute, with every floating-point operation in the same order, so the results
are the same bit for bit (tests check it against the NumPy expressions); they
exist because for 25 tiles and 3 actions the calls' overhead, not the
arithmetic, is the cost. The ship's compiled loop (:mod:`teleop.tasks.ship_kernel`)
uses :func:`np_sum` and :func:`replace_traces` too. Numba keys a cached function
on its own file only: after a change to either, delete
``teleop/tasks/__pycache__/ship_kernel*.nb*`` (a stale cache fails
``tests/test_ship.py``'s bit-identity test, whose reference uses this file).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["np_rows_sum", "np_sum", "replace_traces", "td_update", "tile_indices"]


@njit(cache=True, nogil=True, inline="always")
def np_sum(w: np.ndarray, idx: np.ndarray) -> float:
    """``w[idx].sum()`` in NumPy's pairwise order (8 partial sums for 8 <= n <= 128; not beyond)."""
    n = idx.shape[0]
    if n < 8:
        res = 0.0
        for i in range(n):
            res += w[idx[i]]
        return res
    r0 = w[idx[0]]
    r1 = w[idx[1]]
    r2 = w[idx[2]]
    r3 = w[idx[3]]
    r4 = w[idx[4]]
    r5 = w[idx[5]]
    r6 = w[idx[6]]
    r7 = w[idx[7]]
    i = 8
    stop = n - (n % 8)
    while i < stop:
        r0 += w[idx[i]]
        r1 += w[idx[i + 1]]
        r2 += w[idx[i + 2]]
        r3 += w[idx[i + 3]]
        r4 += w[idx[i + 4]]
        r5 += w[idx[i + 5]]
        r6 += w[idx[i + 6]]
        r7 += w[idx[i + 7]]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += w[idx[i]]
        i += 1
    return res


@njit(cache=True, nogil=True)
def np_rows_sum(w: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``np.add.reduce(w.take(idx, axis=0), axis=0)`` for a C-ordered ``w`` (n_features, m).

    NumPy reduces the gathered (n, m) rows over axis 0 one row after another when
    m > 1, but a single column is one contiguous run, which it sums pairwise.
    """
    m = w.shape[1]
    out = np.empty(m)
    if m == 1:
        out[0] = np_sum(w[:, 0], idx)
        return out
    for j in range(m):
        out[j] = w[idx[0], j]
    for t in range(1, idx.shape[0]):
        i = idx[t]
        for j in range(m):
            out[j] += w[i, j]
    return out


@njit(cache=True, nogil=True, inline="always")
def replace_traces(theta: np.ndarray, e: np.ndarray, live: np.ndarray, n_live: int, idx: np.ndarray,
                   gl: float, cutoff: float, c: float) -> int:
    """Replacing traces, then the critic's step: the new number of live traces.

    ``e <- gamma lambda e`` on the live traces (those below ``cutoff``, or exactly 0
    when it is 0, are dropped), ``e[idx] = 1`` (new ones join ``live`` in order),
    then ``theta += c e`` on the live ones. A trace is nonzero exactly while its
    index is in ``live[:n_live]``.
    """
    m = 0
    for j in range(n_live):
        i = live[j]
        dec = e[i] * gl
        keep = dec >= cutoff if cutoff > 0.0 else dec != 0.0
        if keep:
            e[i] = dec
            live[m] = i
            m += 1
        else:
            e[i] = 0.0
    n_live = m
    for j in range(idx.shape[0]):
        i = idx[j]
        if e[i] == 0.0:
            live[n_live] = i
            n_live += 1
        e[i] = 1.0
    for j in range(n_live):
        i = live[j]
        theta[i] += c * e[i]
    return n_live


@njit(cache=True, nogil=True)
def td_update(theta: np.ndarray, e: np.ndarray, live: np.ndarray, n_live: int, idx: np.ndarray,
              idx_next: np.ndarray, terminal: bool, r: float, gamma: float, gl: float, cutoff: float,
              beta_n: float, w: np.ndarray, a_idx: np.ndarray, a_explore: np.ndarray, has_super: bool,
              a_super: np.ndarray, a_actor: np.ndarray, k: float, td_scale: float, delta_clip: float,
              eq2: bool, alpha_n: float) -> tuple[float, int]:
    """One update of Figure 2 (critic by TD(lambda) with replacing traces, actor by Eq. 1 or 2).

    The same operations as ``SupervisedActorCritic.update`` on unhashed tiles
    (no index repeats within an active set). ``live[:n_live]`` lists the nonzero
    traces in order of arrival; it is updated in place and the new count returned.

    Returns:
        ``(delta, n_live)``.
    """
    v_next = 0.0 if terminal else np_sum(theta, idx_next)
    delta = r + gamma * v_next - np_sum(theta, idx)
    n_live = replace_traces(theta, e, live, n_live, idx, gl, cutoff, beta_n * delta)
    # Actor on the tiles active at s; its delta clipped when delta_clip > 0 (as
    # min(max(delta, -c), c) does it).
    d = delta
    if delta_clip > 0.0:
        if -delta_clip > d:
            d = -delta_clip
        if delta_clip < d:
            d = delta_clip
    n = a_explore.shape[0]
    step = np.empty(n)
    c_explore = k * td_scale * d
    supervised = has_super and k != 1.0
    c_super = 0.0
    if supervised:
        c_super = (1.0 - k) * td_scale * d if eq2 else 1.0 - k
    for j in range(n):
        g = c_explore * a_explore[j]
        if supervised:
            g = g + c_super * (a_super[j] - a_actor[j])
        step[j] = alpha_n * g
    for t in range(a_idx.shape[0]):
        i = a_idx[t]
        for j in range(n):
            w[i, j] += step[j]
    return delta, n_live


@njit(cache=True, nogil=True)
def tile_indices(x: np.ndarray, low: np.ndarray, high: np.ndarray, widths: np.ndarray, offsets: np.ndarray,
                 strides: np.ndarray, base: np.ndarray) -> np.ndarray:
    """``TileCoder``'s unhashed active tiles of one input (T,), or an empty array if it is not finite.

    z_d = (min(max(x_d, low_d), high_d) - low_d) / w_d as Python's ``min``/``max``
    pick (the first argument on ties), then ``floor(offsets + z) . strides + base``:
    whole numbers below 2**53, so every order of that sum is exact.
    """
    n_dims = x.shape[0]
    z = np.empty(n_dims)
    for d in range(n_dims):
        c = x[d]
        if low[d] > c:
            c = low[d]
        if high[d] < c:
            c = high[d]
        z[d] = (c - low[d]) / widths[d]
        if not math.isfinite(z[d]):
            return np.empty(0, dtype=np.int64)
    out = np.empty(offsets.shape[0], dtype=np.int64)
    for t in range(offsets.shape[0]):
        acc = 0.0
        for d in range(n_dims):
            acc += math.floor(offsets[t, d] + z[d]) * strides[d]
        out[t] = np.int64(acc + base[t])
    return out
