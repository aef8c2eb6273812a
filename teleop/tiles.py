"""CMAC tile coding (Albus), the one feature code of the project.

Section 3 of the paper implements actor, critic and the state-visitation
histogram by CMACs with 25 tilings. Each tiling partitions the (clipped) input
box into axis-aligned tiles; an input activates exactly one tile per tiling, so
every tile is a binary feature and the output of a CMAC is the sum of the
weights of its active tiles.

Index formula (fixed by the project contract; a numba kernel elsewhere must give
the same indices, so the floating-point operations are spelled out in order):

* the input is clipped, ``x_d <- min(max(x_d, low_d), high_d)``;
* ``z_d = (x_d - low_d) / w_d`` (a true division, not a multiplication by 1/w);
* tiling ``t`` (0..n_tilings-1) has offset ``o_{t,d}`` tile widths:
  ``"uniform"``: ``o_{t,d} = t / n_tilings`` in every dimension;
  ``"asymmetric"``: Sutton's displacement vector (1, 3, 5, ...):
  ``o_{t,d} = ((2 d + 1) t mod n_tilings) / n_tilings`` (the displacement taken
  modulo one tile width, which only relabels tiles and keeps the index range);
* ``q_{t,d} = floor(z_d + o_{t,d})``, ``0 <= q_{t,d} < n_d`` with
  ``n_d = floor((high_d - low_d) / w_d) + 2`` tiles per dimension;
* unhashed: ``index = t * prod(n_d) + ravel_multi_index(q_t, n_d)`` (C order), so
  tiling ``t`` owns the index range ``[t * prod(n_d), (t + 1) * prod(n_d))``;
* hashed (``memory_size`` set): ``index = fnv1a64(t, q_{t,0}, ..., q_{t,D-1})
  mod memory_size``, see :func:`hash_coords`. Integers only, so the index is the
  same in every process (Python's ``hash()`` of a str is not).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal, Sequence

import numpy as np
from numpy.typing import ArrayLike

from teleop.errors import ConfigError

tile_indices: Any = None
"""teleop.kernels.tile_indices, loaded by the first coder that needs it (numba is heavy to import)."""


def _load_kernel() -> None:
    global tile_indices
    if tile_indices is None:
        from teleop.kernels import tile_indices as compiled

        tile_indices = compiled


__all__ = ["FNV_OFFSET", "FNV_PRIME", "MAX_FEATURES", "TileCoder", "TileSpec", "hash_coords"]

FNV_OFFSET = np.uint64(0xCBF29CE484222325)
"""FNV-1a 64-bit offset basis (start value of :func:`hash_coords`)."""
FNV_PRIME = np.uint64(0x100000001B3)
"""FNV-1a 64-bit prime."""
MAX_FEATURES = 1 << 27
"""Largest unhashed table (weights per output) accepted; beyond it, set memory_size."""

_OFFSET_KINDS = ("uniform", "asymmetric")
_SHIFT = np.uint64(32)


def hash_coords(coords: np.ndarray, memory_size: int) -> np.ndarray:
    """Integer-only FNV-1a hash of tile coordinates, modulo the table size.

    ``h = FNV_OFFSET``; for each value v of ``(t, q_0, ..., q_{D-1})``:
    ``h = (h XOR v) * FNV_PRIME mod 2**64``; finally ``h = h XOR (h >> 32)``
    (folds the well-mixed high bits into the low ones) and the index is
    ``h mod memory_size``. All arithmetic is on unsigned 64-bit integers.

    Args:
        coords: Non-negative integer coordinates, shape ``(..., 1 + D)``; the
            first column is the tiling number ``t``.
        memory_size: Table size, ``>= 1``.

    Returns:
        Indices in ``[0, memory_size)``, int64, shape ``coords.shape[:-1]``.
    """
    c = np.asarray(coords).astype(np.uint64)
    h = np.full(c.shape[:-1], FNV_OFFSET, dtype=np.uint64)
    # A loop over the (few) coordinate columns, not over states or tilings.
    for j in range(c.shape[-1]):
        h ^= c[..., j]
        h *= FNV_PRIME
    h ^= h >> _SHIFT
    return (h % np.uint64(memory_size)).astype(np.int64)


@dataclass(frozen=True)
class TileSpec:
    """Everything needed to rebuild a :class:`TileCoder` (for saving)."""

    low: tuple[float, ...]
    """Lower input bound per dimension (inputs are clipped to it)."""
    high: tuple[float, ...]
    """Upper input bound per dimension."""
    widths: tuple[float, ...]
    """Tile width per dimension, in the units of that input."""
    n_tilings: int = 25
    """Number of tilings (layers); section 3 uses 25."""
    offsets: str = "uniform"
    """Tiling displacement: "uniform" or "asymmetric" (Sutton's (1, 3, 5, ...))."""
    memory_size: int | None = None
    """Hashed table size, or None for the exact (unhashed) index."""


class TileCoder:
    """A CMAC over a box of real inputs: one active tile per tiling.

    Attributes:
        n_dims: Number of input dimensions D.
        n_tilings: Number of tilings T.
        n_features: Size of a weight table for one output (``T * prod(n_d)``
            unhashed, ``memory_size`` hashed).
        tiles_per_dim: ``n_d`` per dimension, shape ``(D,)``.
        offsets: "uniform" or "asymmetric".
        memory_size: Hashed table size or None.
    """

    def __init__(
        self,
        low: Sequence[float],
        high: Sequence[float],
        widths: Sequence[float],
        *,
        n_tilings: int = 25,
        offsets: Literal["uniform", "asymmetric"] = "uniform",
        memory_size: int | None = None,
    ) -> None:
        """Validates the geometry and precomputes offsets and strides.

        Args:
            low: Lower bound per dimension, shape ``(D,)``.
            high: Upper bound per dimension, shape ``(D,)``; ``high > low``.
            widths: Tile width per dimension, shape ``(D,)``; ``> 0``.
            n_tilings: Number of tilings, ``>= 1``.
            offsets: "uniform" (contract formula) or "asymmetric" (Sutton).
            memory_size: If given, hash coordinates into a table of this size.

        Raises:
            ConfigError: On mismatched lengths, non-positive or non-finite
                widths, ``low >= high``, ``n_tilings < 1``, an unknown offset
                kind, ``memory_size < 1`` or an unhashed table above
                :data:`MAX_FEATURES`.
        """
        lo = _as_vector("low", low)
        hi = _as_vector("high", high)
        wd = _as_vector("widths", widths)
        if not (len(lo) == len(hi) == len(wd)):
            raise ConfigError(
                f"tile coder: low, high and widths must have the same length, "
                f"got {len(lo)}, {len(hi)} and {len(wd)}"
            )
        if len(lo) == 0:
            raise ConfigError("tile coder: need at least one input dimension, got 0")
        if np.any(wd <= 0):
            raise ConfigError(f"tile coder: widths must be > 0, got {wd.tolist()}")
        if np.any(lo >= hi):
            raise ConfigError(
                f"tile coder: need low < high in every dimension, got low={lo.tolist()}, "
                f"high={hi.tolist()}"
            )
        if isinstance(n_tilings, bool) or not isinstance(n_tilings, (int, np.integer)) or n_tilings < 1:
            raise ConfigError(f"tile coder: n_tilings must be an integer >= 1, got {n_tilings!r}")
        if offsets not in _OFFSET_KINDS:
            raise ConfigError(
                f"tile coder: unknown offsets {offsets!r}; allowed: {', '.join(_OFFSET_KINDS)}"
            )
        if memory_size is not None and (
            isinstance(memory_size, bool)
            or not isinstance(memory_size, (int, np.integer))
            or memory_size < 1
        ):
            raise ConfigError(
                f"tile coder: memory_size must be None or an integer >= 1, got {memory_size!r}"
            )

        self.n_dims: int = len(lo)
        self.n_tilings: int = int(n_tilings)
        self.offsets: str = offsets
        self.memory_size: int | None = None if memory_size is None else int(memory_size)
        self._low = lo
        self._high = hi
        self._widths = wd
        self._low_list, self._high_list, self._width_list = lo.tolist(), hi.tolist(), wd.tolist()
        self.tiles_per_dim: np.ndarray = (np.floor((hi - lo) / wd) + 2).astype(np.int64)
        tiles_per_tiling = int(np.prod(self.tiles_per_dim.astype(object)))  # exact, no overflow
        if self.memory_size is None:
            if tiles_per_tiling * self.n_tilings > MAX_FEATURES:
                raise ConfigError(
                    f"tile coder: {tiles_per_tiling * self.n_tilings} features "
                    f"({self.tiles_per_dim.tolist()} tiles per dimension x {self.n_tilings} "
                    f"tilings) exceed {MAX_FEATURES}; use wider tiles or set memory_size"
                )
            self.n_features: int = tiles_per_tiling * self.n_tilings
        else:
            self.n_features = self.memory_size
        self._tiles_per_tiling = tiles_per_tiling

        t = np.arange(self.n_tilings, dtype=np.int64)
        if offsets == "uniform":
            disp = np.broadcast_to(t[:, None], (self.n_tilings, self.n_dims))
        else:
            disp = (t[:, None] * (2 * np.arange(self.n_dims, dtype=np.int64) + 1)) % self.n_tilings
        # (T, D) offsets in tile widths; the division order matches the contract.
        self._offsets = np.ascontiguousarray(disp / self.n_tilings, dtype=np.float64)
        # C-order strides of ravel_multi_index over tiles_per_dim.
        strides = np.ones(self.n_dims, dtype=np.int64)
        for d in range(self.n_dims - 2, -1, -1):
            strides[d] = strides[d + 1] * self.tiles_per_dim[d + 1]
        self._strides = strides
        self._base = t * tiles_per_tiling  # (T,) first index of each tiling
        self._strides_f, self._base_f = strides.astype(np.float64), self._base.astype(np.float64)
        self._compiled = True  # unhashed indices through teleop.kernels.tile_indices (False: NumPy)
        _load_kernel()
        # FNV-1a state after the tiling number, (T,): the t column never changes.
        self._hash_t = (FNV_OFFSET ^ t.astype(np.uint64)) * FNV_PRIME
        self._mem_u64 = np.uint64(self.memory_size or 1)
        # The last two results of active(), keyed by the input's exact bytes: a control
        # step asks for the same state several times (actor, critic, gain; s_next is the
        # next step's s). Each slot is one (key, indices) tuple, replaced whole, so a
        # reader on another thread never sees a key paired with the wrong indices.
        empty = np.zeros(0, dtype=np.int64)
        self._memo_a: tuple[bytes, np.ndarray] = (b"", empty)
        self._memo_b: tuple[bytes, np.ndarray] = (b"", empty)

    # ------------------------------------------------------------------ specs
    @property
    def low(self) -> np.ndarray:
        """Lower bounds, shape ``(D,)`` (a copy)."""
        return self._low.copy()

    @property
    def high(self) -> np.ndarray:
        """Upper bounds, shape ``(D,)`` (a copy)."""
        return self._high.copy()

    @property
    def widths(self) -> np.ndarray:
        """Tile widths, shape ``(D,)`` (a copy)."""
        return self._widths.copy()

    @property
    def spec(self) -> TileSpec:
        """The constructor arguments, as a frozen record."""
        return TileSpec(
            low=tuple(self._low.tolist()),
            high=tuple(self._high.tolist()),
            widths=tuple(self._widths.tolist()),
            n_tilings=self.n_tilings,
            offsets=self.offsets,
            memory_size=self.memory_size,
        )

    @classmethod
    def from_spec(cls, spec: TileSpec | dict[str, Any]) -> TileCoder:
        """Builds a coder from :attr:`spec` (or its ``dataclasses.asdict``)."""
        if isinstance(spec, dict):
            spec = TileSpec(**spec)
        return cls(
            spec.low,
            spec.high,
            spec.widths,
            n_tilings=spec.n_tilings,
            offsets=spec.offsets,  # type: ignore[arg-type]
            memory_size=spec.memory_size,
        )

    def __repr__(self) -> str:
        return (
            f"TileCoder(low={self._low.tolist()}, high={self._high.tolist()}, "
            f"widths={self._widths.tolist()}, n_tilings={self.n_tilings}, "
            f"offsets={self.offsets!r}, memory_size={self.memory_size})"
        )

    # ------------------------------------------------------------- encoding
    def coords(self, x: ArrayLike) -> np.ndarray:
        """Tile coordinates ``q`` of one input in every tiling.

        Args:
            x: Input, shape ``(D,)``.

        Returns:
            ``q_{t,d}``, int64, shape ``(n_tilings, D)``.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.n_dims,):
            raise ValueError(f"expected an input of shape ({self.n_dims},), got {x.shape}")
        z = self._scaled(x)
        return np.floor(z + self._offsets).astype(np.int64)

    def active(self, x: ArrayLike) -> np.ndarray:
        """Indices of the active tiles of one input (one per tiling).

        Args:
            x: Input, shape ``(D,)``; clipped to ``[low, high]``.

        Returns:
            Feature indices, int64, shape ``(n_tilings,)``; entry ``t`` belongs
            to tiling ``t``. Read-only: the last two inputs are remembered, and
            asking again for the same input returns the same array.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.n_dims,):
            raise ValueError(f"expected an input of shape ({self.n_dims},), got {x.shape}")
        key = x.tobytes()
        a = self._memo_a
        if a[0] == key:
            return a[1]
        b = self._memo_b
        if b[0] == key:
            self._memo_a, self._memo_b = b, a
            return b[1]
        idx = self._active(x)
        idx.flags.writeable = False  # shared by later hits
        self._memo_a, self._memo_b = (key, idx), a
        return idx

    def _active(self, x: np.ndarray) -> np.ndarray:
        """:meth:`active` of a checked float64 input (D,), computed afresh."""
        if self.memory_size is None and self._compiled:
            # The same operations as below, compiled (teleop.kernels.tile_indices).
            idx = tile_indices(x, self._low, self._high, self._widths, self._offsets, self._strides_f,
                               self._base_f)
            if idx.size == 0:
                raise ValueError(f"tile coder input must be finite, got {x.tolist()}")
            return idx
        # z_d = (clip(x_d) - low_d) / w_d on plain floats: for a few numbers the same IEEE
        # operations cost less than four numpy calls. (A clip tie may give the other sign
        # of zero, which floor(z + o) with o >= 0 turns into the same integer.)
        z = [
            (min(max(v, lo), hi) - lo) / w
            for v, lo, hi, w in zip(x.tolist(), self._low_list, self._high_list, self._width_list)
        ]
        if not all(map(math.isfinite, z)):
            # NaN would become an arbitrary integer index: refuse it loudly (a bug upstream).
            raise ValueError(f"tile coder input must be finite, got {x.tolist()}")
        q = np.floor(self._offsets + np.array(z))  # (T, D), whole numbers as float64
        if self.memory_size is None:
            # Below MAX_FEATURES every product and partial sum is an integer held exactly in
            # float64, so this float dot product (cheaper than integer matmul) is exact.
            return (q.dot(self._strides_f) + self._base_f).astype(np.int64)
        return self._hash_q(q.astype(np.int64))

    def active_batch(self, xs: ArrayLike) -> np.ndarray:
        """Active tile indices of a batch of inputs, without a loop over inputs.

        Args:
            xs: Inputs, shape ``(n, D)``; clipped to ``[low, high]``.

        Returns:
            Feature indices, int64, shape ``(n, n_tilings)``.
        """
        xs = np.asarray(xs, dtype=np.float64)
        if xs.ndim != 2 or xs.shape[1] != self.n_dims:
            raise ValueError(f"expected inputs of shape (n, {self.n_dims}), got {xs.shape}")
        z = self._scaled(xs)  # (n, D)
        if not np.isfinite(z).all():
            raise ValueError("tile coder inputs must be finite; got NaN or inf")
        q = np.floor(z[:, None, :] + self._offsets[None, :, :]).astype(np.int64)  # (n, T, D)
        if self.memory_size is None:
            return self._base[None, :] + q @ self._strides
        return self._hash_q(q)

    def _hash_q(self, q: np.ndarray) -> np.ndarray:
        """:func:`hash_coords` of ``(t, q_t)`` with the tiling step precomputed.

        Args:
            q: Coordinates, int64, shape ``(..., T, D)``.

        Returns:
            Indices, int64, shape ``(..., T)``; equal to
            ``hash_coords(concat(t, q), memory_size)``.
        """
        qu = q.astype(np.uint64)
        h = self._hash_t.copy() if q.ndim == 2 else np.broadcast_to(self._hash_t, q.shape[:-1]).copy()
        for d in range(self.n_dims):
            h ^= qu[..., d]
            h *= FNV_PRIME
        h ^= h >> _SHIFT
        return (h % self._mem_u64).astype(np.int64)

    def _scaled(self, x: np.ndarray) -> np.ndarray:
        """``(clip(x, low, high) - low) / w``, elementwise, any leading shape."""
        # np.minimum/np.maximum: same result as np.clip at a fraction of its overhead.
        return (np.minimum(np.maximum(x, self._low), self._high) - self._low) / self._widths


def _as_vector(name: str, values: Sequence[float]) -> np.ndarray:
    """A finite 1-D float64 copy of ``values`` or a ConfigError naming ``name``."""
    try:
        arr = np.array(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"tile coder: {name} must be a sequence of numbers, got {values!r}") from None
    if arr.ndim != 1:
        raise ConfigError(f"tile coder: {name} must be one-dimensional, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"tile coder: {name} must be finite, got {arr.tolist()}")
    return arr
