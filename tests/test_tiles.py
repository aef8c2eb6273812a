"""Tests for teleop.tiles: the contract's index formula and CMAC invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from teleop.errors import ConfigError
from teleop.tiles import TileCoder, hash_coords

# ---------------------------------------------------------------- strategies


@st.composite
def coders(draw: st.DrawFn, *, hashed: bool | None = None, offsets: str | None = None) -> TileCoder:
    """A random TileCoder with 1..3 dimensions."""
    n_dims = draw(st.integers(1, 3))
    low = [draw(st.floats(-10, 10)) for _ in range(n_dims)]
    span = [draw(st.floats(0.1, 10)) for _ in range(n_dims)]
    widths = [s / draw(st.floats(0.5, 12)) for s in span]
    n_tilings = draw(st.integers(1, 30))
    kind = offsets or draw(st.sampled_from(["uniform", "asymmetric"]))
    use_hash = draw(st.booleans()) if hashed is None else hashed
    memory = draw(st.integers(1, 5000)) if use_hash else None
    return TileCoder(
        low,
        [lo + s for lo, s in zip(low, span)],
        widths,
        n_tilings=n_tilings,
        offsets=kind,  # type: ignore[arg-type]
        memory_size=memory,
    )


def _inside(draw: st.DrawFn, tc: TileCoder, margin: float = 0.0) -> np.ndarray:
    """A point of the box, optionally ``margin`` (a fraction of the span) outside it."""
    lo, hi = tc.low, tc.high
    u = np.array([draw(st.floats(-margin, 1 + margin)) for _ in range(tc.n_dims)])
    return lo + u * (hi - lo)


def _reference_index(tc: TileCoder, x: np.ndarray) -> np.ndarray:
    """The contract's formula, written out with Python loops (no shared code)."""
    lo, hi, w = tc.low, tc.high, tc.widths
    n = [math.floor((hi[d] - lo[d]) / w[d]) + 2 for d in range(tc.n_dims)]
    xc = np.minimum(np.maximum(x, lo), hi)
    out = []
    for t in range(tc.n_tilings):
        q = []
        for d in range(tc.n_dims):
            if tc.offsets == "uniform":
                off = t / tc.n_tilings
            else:
                off = ((2 * d + 1) * t % tc.n_tilings) / tc.n_tilings
            q.append(math.floor((xc[d] - lo[d]) / w[d] + off))
        if tc.memory_size is None:
            out.append(t * math.prod(n) + int(np.ravel_multi_index(q, n)))
        else:
            out.append(_py_fnv([t, *q]) % tc.memory_size)
    return np.array(out, dtype=np.int64)


def _py_fnv(values: list[int]) -> int:
    """FNV-1a 64 with the final xor-fold, in plain Python integers."""
    mask = (1 << 64) - 1
    h = 0xCBF29CE484222325
    for v in values:
        h = ((h ^ v) * 0x100000001B3) & mask
    return h ^ (h >> 32)


# ------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"low": [0, 0], "high": [1, 1], "widths": [0.1, 0.0]}, "widths must be > 0"),
        ({"low": [0], "high": [1], "widths": [-0.5]}, "widths must be > 0"),
        ({"low": [0, 1], "high": [1, 1], "widths": [0.1, 0.1]}, "low < high"),
        ({"low": [2], "high": [1], "widths": [0.1]}, "low < high"),
        ({"low": [0, 0], "high": [1], "widths": [0.1, 0.1]}, "same length"),
        ({"low": [0], "high": [1], "widths": [0.1], "n_tilings": 0}, "n_tilings"),
        ({"low": [0], "high": [1], "widths": [0.1], "n_tilings": 2.5}, "n_tilings"),
        ({"low": [0], "high": [1], "widths": [0.1], "offsets": "random"}, "allowed: uniform, asymmetric"),
        ({"low": [0], "high": [1], "widths": [0.1], "memory_size": 0}, "memory_size"),
        ({"low": [], "high": [], "widths": []}, "at least one"),
        ({"low": [0], "high": [np.inf], "widths": [0.1]}, "finite"),
        ({"low": [0, 0, 0], "high": [1, 1, 1], "widths": [1e-4, 1e-4, 1e-4]}, "memory_size"),
    ],
)
def test_constructor_validation(kwargs: dict, match: str) -> None:
    low, high, widths = kwargs.pop("low"), kwargs.pop("high"), kwargs.pop("widths")
    with pytest.raises(ConfigError, match=match):
        TileCoder(low, high, widths, **kwargs)


def test_error_message_names_given_values() -> None:
    with pytest.raises(ConfigError, match=r"\[0\.5, -1\.0\]"):
        TileCoder([0, 0], [1, 1], [0.5, -1.0])


def test_wrong_input_shape_and_nan_are_refused() -> None:
    tc = TileCoder([0, 0], [1, 1], [0.5, 0.5])
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        tc.active([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="finite"):
        tc.active([np.nan, 0.2])
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        tc.active_batch([0.1, 0.2])


# ------------------------------------------------------------ the formula


def test_sizes_and_defaults() -> None:
    tc = TileCoder([0.0, -2.0], [6.0, 2.0], [0.5, 0.5])  # the ship task's grid
    assert tc.n_tilings == 25
    assert tc.tiles_per_dim.tolist() == [14, 10]
    assert tc.n_features == 25 * 14 * 10
    assert TileCoder([0], [1], [0.1], memory_size=777).n_features == 777


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_matches_contract_formula(data: st.DataObject) -> None:
    tc = data.draw(coders())
    x = _inside(data.draw, tc, margin=0.3)
    np.testing.assert_array_equal(tc.active(x), _reference_index(tc, x))


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_compiled_indices_are_the_numpy_indices(data: st.DataObject) -> None:
    # Unhashed coders compute active tiles in teleop.kernels; the NumPy path must agree
    # everywhere, on tile edges and outside the box too.
    tc = data.draw(coders(hashed=False))
    x = _inside(data.draw, tc, margin=0.3)
    if data.draw(st.booleans()):  # snap to a tile edge of some tiling
        d, t = data.draw(st.integers(0, tc.n_dims - 1)), data.draw(st.integers(0, tc.n_tilings - 1))
        q = math.floor((x[d] - tc.low[d]) / tc.widths[d])
        x[d] = tc.low[d] + (q - tc._offsets[t, d]) * tc.widths[d]
    compiled = tc._active(x)
    tc._compiled = False
    np.testing.assert_array_equal(compiled, tc._active(x))
    assert compiled.dtype == np.int64


@pytest.mark.parametrize("memory_size", [None, 997])
def test_active_remembers_the_last_two_inputs(memory_size: int | None) -> None:
    tc = TileCoder([0, 0], [1, 1], [0.1, 0.1], n_tilings=8, memory_size=memory_size)
    xs = np.random.default_rng(0).random((4, 2))
    for i in [0, 1, 0, 1, 2, 0, 2, 3, 1, 1, 3, 0]:  # hits, swaps and evictions
        idx = tc.active(xs[i])
        np.testing.assert_array_equal(idx, _reference_index(tc, xs[i]))
        assert not idx.flags.writeable  # shared with later hits
    assert tc.active(xs[0]) is tc.active(list(xs[0]))  # keyed by the values, not the object
    with pytest.raises(ValueError, match="shape"):
        tc.active(xs[0][None, :])  # same bytes, wrong shape: still refused


def test_hash_golden_values() -> None:
    # Fixed numbers so another implementation (the numba kernel) can check itself.
    coords = np.array([[0, 0, 0], [3, 7, 11], [24, 13, 9]])
    expected = [_py_fnv(list(map(int, c))) for c in coords]
    np.testing.assert_array_equal(hash_coords(coords, 1 << 62), [e % (1 << 62) for e in expected])
    np.testing.assert_array_equal(hash_coords(coords, 4096), [e % 4096 for e in expected])
    assert hash_coords(np.array([[3, 7, 11]]), 4096)[0] == _py_fnv([3, 7, 11]) % 4096


@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_batch_equals_single(data: st.DataObject) -> None:
    tc = data.draw(coders())
    n = data.draw(st.integers(1, 8))
    xs = np.stack([_inside(data.draw, tc, margin=0.2) for _ in range(n)])
    batch = tc.active_batch(xs)
    assert batch.shape == (n, tc.n_tilings)
    assert batch.dtype == np.int64
    for i in range(n):
        np.testing.assert_array_equal(batch[i], tc.active(xs[i]))


def test_asymmetric_offsets_are_odd_multiples() -> None:
    tc = TileCoder([0, 0, 0], [1, 1, 1], [0.25, 0.25, 0.25], n_tilings=8, offsets="asymmetric")
    t = np.arange(8)[:, None]
    expected = (t * np.array([1, 3, 5]) % 8) / 8
    np.testing.assert_array_equal(tc._offsets, expected)
    uniform = TileCoder([0, 0], [1, 1], [0.25, 0.25], n_tilings=8)
    np.testing.assert_array_equal(uniform._offsets, np.repeat(np.arange(8)[:, None] / 8, 2, axis=1))


# ------------------------------------------------------------- invariants


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_one_tile_per_tiling(data: st.DataObject) -> None:
    tc = data.draw(coders())
    x = _inside(data.draw, tc, margin=0.5)  # outside points are clipped, still one tile each
    idx = tc.active(x)
    assert idx.shape == (tc.n_tilings,)
    assert np.all(idx >= 0) and np.all(idx < tc.n_features)
    if tc.memory_size is None:
        per = tc.n_features // tc.n_tilings
        np.testing.assert_array_equal(idx // per, np.arange(tc.n_tilings))
        assert len(np.unique(idx)) == tc.n_tilings


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_far_apart_inputs_share_no_tile(data: st.DataObject) -> None:
    tc = data.draw(coders(hashed=False))
    x = _inside(data.draw, tc)
    y = _inside(data.draw, tc)
    assume(np.any(np.abs(x - y) > tc.widths * (1 + 1e-9)))
    assert not np.any(tc.active(x) == tc.active(y))


@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_sharing_non_increasing_with_distance(data: st.DataObject) -> None:
    tc = data.draw(coders(hashed=False))
    x = _inside(data.draw, tc)
    dim = data.draw(st.integers(0, tc.n_dims - 1))
    sign = data.draw(st.sampled_from([-1.0, 1.0]))
    base = tc.active(x)
    steps = np.linspace(0, 1.5 * tc.widths[dim], 40)
    ys = np.repeat(x[None, :], len(steps), axis=0)
    ys[:, dim] += sign * steps
    shared = (tc.active_batch(ys) == base[None, :]).sum(axis=1)
    assert shared[0] == tc.n_tilings
    assert np.all(np.diff(shared) <= 0)


@settings(max_examples=150, deadline=None)
@given(
    n_tilings=st.integers(1, 40),
    width=st.floats(0.05, 2.0),
    x=st.floats(0.0, 1.0),
    frac=st.floats(0.0, 1.0),
)
def test_uniform_1d_sharing_is_linear(n_tilings: int, width: float, x: float, frac: float) -> None:
    tc = TileCoder([0.0], [10.0], [width], n_tilings=n_tilings)
    x0 = 1.0 + x * 5.0
    d = frac * width
    shared = int((tc.active([x0]) == tc.active([x0 + d])).sum())
    assert abs(shared - round(n_tilings * (1 - d / width))) <= 1


def test_hashed_table_has_few_collisions() -> None:
    exact = TileCoder([0, 0, 0], [1, 1, 1], [0.1, 0.1, 0.5])
    hashed = TileCoder([0, 0, 0], [1, 1, 1], [0.1, 0.1, 0.5], memory_size=1 << 20)
    xs = np.random.default_rng(0).random((2000, 3))
    n_exact = len(np.unique(exact.active_batch(xs)))
    n_hashed = len(np.unique(hashed.active_batch(xs)))
    assert n_hashed >= 0.99 * n_exact


def test_spec_round_trip() -> None:
    tc = TileCoder([0, -1], [2, 1], [0.3, 0.4], n_tilings=7, offsets="asymmetric", memory_size=999)
    again = TileCoder.from_spec(tc.spec)
    xs = np.random.default_rng(1).uniform(-1, 2, (50, 2))
    np.testing.assert_array_equal(tc.active_batch(xs), again.active_batch(xs))
