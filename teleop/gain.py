"""Gain schedulers: where the interpolation parameter k of Figure 2 comes from.

``k in [0, 1]`` sets the actor's share of control, ``a = k (a_A + a_E) + (1 - k) a_S``,
and the trade-off in Eq. 1. Every scheduler has the same small interface
(:class:`GainScheduler`); the session calls ``k(s)`` and ``observe(s)`` once per
control step and ``end_trial()`` once per trial.

* :class:`ConstantGain` — a fixed k (or a slider the operator moves).
* :class:`VisitationGain` — section 3.1's state-visitation histogram.
* :class:`TrialSchedule` — the two-phase baseline of section 3.1 (k = 0 for the
  first N trials, then k = 1).
* :class:`TrustGain` — beyond the paper: the histogram with a floor of trust the actor
  earns by succeeding, so autonomy follows the actor off the supervisor's route.

:class:`HistogramConfig` holds the histogram's parameters; :class:`StallCut`
(beyond the paper) takes autonomy back where the actor is stuck.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from teleop.errors import ConfigError, check_number
from teleop.tiles import TileCoder

__all__ = ["ConstantGain", "GainScheduler", "HistogramConfig", "StallConfig", "StallCut", "TrialSchedule",
           "TrustConfig", "TrustGain", "VisitationGain"]


@dataclass(frozen=True)
class HistogramConfig:
    """Parameters of section 3.1's state-visitation histogram (:class:`VisitationGain`)."""

    increment: float = 0.0008
    """Added once per trial to every tile visited in it (section 3.1: 0.0008)."""
    decay: float = 0.999
    """Per-trial decay of every tile (section 3.1: 0.999)."""
    k_max: float = 1.0
    """Cap on k."""
    failure_cut: float = 0.0
    """Beyond the paper: a failed or timed-out trial cuts the weights of the tiles it visited
    by this fraction instead of adding the increment (autonomy taken back where the actor
    fails); 0 = the paper."""

    def __post_init__(self) -> None:
        check_number("histogram increment", self.increment, lo=0)
        check_number("histogram decay", self.decay, lo=0, hi=1)
        if self.decay == 0:
            raise ConfigError("histogram decay must be in (0, 1], got 0")
        check_number("k_max", self.k_max, lo=0, hi=1)
        check_number("failure_cut", self.failure_cut, lo=0, hi=1)

    def build(self, tiles: TileCoder) -> VisitationGain:
        """The histogram over ``tiles``."""
        return VisitationGain(tiles, increment=self.increment, decay=self.decay, k_max=self.k_max,
                              failure_cut=self.failure_cut)


@dataclass(frozen=True)
class TrustConfig:
    """Beyond the paper: the trust floor of :class:`TrustGain` (docs/scheduler.md)."""

    rise: float = 0.02
    """Trust gained per successful trial (0.02: full trust after 50 successes in a row)."""
    fall: float = 0.5
    """Fraction of the trust lost per failed trial (a timeout, leaving the region)."""
    histogram: bool = True
    """k(s) = max(histogram k(s), trust); False: k = trust everywhere (an ablation)."""

    def __post_init__(self) -> None:
        check_number("trust rise", self.rise, lo=0, hi=1)
        check_number("trust fall", self.fall, lo=0, hi=1)
        if not isinstance(self.histogram, (bool, np.bool_)):
            raise ConfigError(f"trust histogram must be True or False, got {self.histogram!r}")

    def build(self, histogram: VisitationGain) -> TrustGain:
        """The trust gain over ``histogram``."""
        return TrustGain(histogram, rise=self.rise, fall=self.fall, use_histogram=self.histogram)


@dataclass(frozen=True)
class StallConfig:
    """Beyond the paper: where the actor stalls under autonomy, the supervisor takes over (:class:`StallCut`)."""

    cut: float = 0.0
    """Fraction of the histogram weights at a stuck state removed at once; 0 = off (the paper)."""
    window: float = 2.0
    """The window of gripper positions [s]."""
    distance: float = 0.01
    """Net displacement over the window below which the actor is stuck [m]."""
    k_min: float = 0.5
    """Only where the histogram's k(s) is at least this."""

    def __post_init__(self) -> None:
        check_number("stall_cut", self.cut, lo=0, hi=1)
        check_number("stall_k", self.k_min, lo=0, hi=1)
        check_number("stall_window", self.window, positive=True)
        check_number("stall_distance", self.distance, lo=0)


@runtime_checkable
class GainScheduler(Protocol):
    """The interface every gain scheduler implements."""

    def k(self, s: ArrayLike) -> float:
        """k in [0, 1] for state s, shape ``(D,)``."""
        ...

    def observe(self, s: ArrayLike) -> None:
        """Called once per control step with the state, shape ``(D,)``."""
        ...

    def end_trial(self, success: bool = True) -> None:
        """Trial bookkeeping (histogram update, trial count); ``success``: the trial reached its goal."""
        ...

    def state_dict(self) -> dict[str, np.ndarray]:
        """Everything needed to resume, as arrays (for ``.npz``)."""
        ...

    def load_state_dict(self, d: dict[str, np.ndarray]) -> None:
        """Restores what :meth:`state_dict` returned."""
        ...


def _check_unit(name: str, value: float) -> float:
    """``value`` as a float in [0, 1], or a ConfigError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"gain: {name} must be a number in [0, 1], got {value!r}")
    if not 0.0 <= float(value) <= 1.0:  # also rejects NaN
        raise ConfigError(f"gain: {name} must be in [0, 1], got {value!r}")
    return float(value)


def _get(d: dict[str, np.ndarray], key: str, shape: tuple[int, ...], who: str) -> np.ndarray:
    """``d[key]`` checked against ``shape``, or a ConfigError."""
    if key not in d:
        raise ConfigError(f"{who} state: missing {key!r}; has {sorted(d)}")
    value = np.asarray(d[key])
    if value.shape != shape:
        raise ConfigError(f"{who} state: {key!r} has shape {value.shape}, expected {shape}")
    return value


class ConstantGain:
    """The same k everywhere; :meth:`set` moves it (an operator's slider)."""

    def __init__(self, k: float) -> None:
        """Creates the scheduler.

        Args:
            k: Interpolation parameter in [0, 1] (0 = supervisor, 1 = actor).

        Raises:
            ConfigError: If k is outside [0, 1].
        """
        self._k = _check_unit("k", k)

    def set(self, k: float) -> None:
        """Changes k (validated as in the constructor)."""
        self._k = _check_unit("k", k)

    def k(self, s: ArrayLike) -> float:
        """The constant k, whatever the state."""
        return self._k

    def observe(self, s: ArrayLike) -> None:
        """Nothing to record."""

    def end_trial(self, success: bool = True) -> None:
        """Nothing to count."""

    def state_dict(self) -> dict[str, np.ndarray]:
        """``{"k": array(k)}``."""
        return {"k": np.array(self._k)}

    def load_state_dict(self, d: dict[str, np.ndarray]) -> None:
        """Restores k."""
        self._k = _check_unit("k", float(_get(d, "k", (), "ConstantGain")))

    def __repr__(self) -> str:
        return f"ConstantGain(k={self._k})"


class VisitationGain:
    """Section 3.1's state-visitation histogram, a CMAC whose output is k.

    During a trial, :meth:`observe` marks the tiles active at each state. At the
    end of the trial (:meth:`end_trial`), every weight decays by ``decay`` and
    then every tile marked during the trial (the set: a tile counts once however
    often it was visited) gains ``increment``. ``k(s) = min(k_max, sum of the
    active weights)``. With 25 tilings the default increment of 0.0008 adds
    0.02 to k per trial at a state visited in every trial; the decay makes
    autonomy "leak away" from rarely visited regions.

    Attributes:
        tiles: The histogram's tile coder (section 3.1: 25 uniform tilings).
        increment: Added to each visited tile per trial (0.0008).
        decay: Factor on every weight once per trial (0.999).
        k_max: Upper cut of k (1 = full autonomy).
        n_trials: Number of completed trials.
    """

    def __init__(
        self,
        tiles: TileCoder,
        *,
        increment: float = 0.0008,
        decay: float = 0.999,
        k_max: float = 1.0,
        failure_cut: float = 0.0,
    ) -> None:
        """Creates an empty histogram (k = 0 everywhere: full supervision).

        Args:
            tiles: Tile coder over the state.
            increment: Per-trial increment of a visited tile, ``>= 0``.
            decay: Per-trial decay factor in (0, 1].
            k_max: Cap on k, in [0, 1].
            failure_cut: Beyond the paper: after a failed trial (``end_trial(success=False)``)
                the tiles it visited lose this fraction of their weight instead of gaining
                the increment, so autonomy is taken back where the actor fails. 0 (the
                default) is the paper's rule.

        Raises:
            ConfigError: On a negative increment, decay outside (0, 1] or
                k_max outside [0, 1].
        """
        if not isinstance(tiles, TileCoder):
            raise TypeError(f"tiles must be a TileCoder, got {type(tiles).__name__}")
        if not (np.isfinite(increment) and increment >= 0):
            raise ConfigError(f"gain: increment must be >= 0, got {increment!r}")
        if not (np.isfinite(decay) and 0.0 < decay <= 1.0):
            raise ConfigError(f"gain: decay must be in (0, 1], got {decay!r}")
        self.tiles = tiles
        self.increment = float(increment)
        self.decay = float(decay)
        self.k_max = _check_unit("k_max", k_max)
        self.failure_cut = _check_unit("failure_cut", failure_cut)
        self.n_trials = 0
        self._weights = np.zeros(tiles.n_features)
        self._visited = np.zeros(tiles.n_features, dtype=bool)

    @property
    def weights(self) -> np.ndarray:
        """Histogram weights, shape ``(tiles.n_features,)`` (a view)."""
        return self._weights

    def k(self, s: ArrayLike) -> float:
        """``min(k_max, sum of the weights active at s)``, s of shape ``(D,)``."""
        # np.add.reduce is ndarray.sum without its Python wrapper (the same pairwise sum).
        return min(self.k_max, float(np.add.reduce(self._weights[self.tiles.active(s)])))

    def k_batch(self, states: ArrayLike) -> np.ndarray:
        """k for a batch of states (for drawing the autonomy map).

        Args:
            states: Shape ``(n, D)``.

        Returns:
            k, shape ``(n,)``.
        """
        return np.minimum(self.k_max, self._weights[self.tiles.active_batch(states)].sum(axis=1))

    def observe(self, s: ArrayLike) -> None:
        """Marks the tiles active at s as visited in this trial."""
        self._visited[self.tiles.active(s)] = True

    def cut(self, s: ArrayLike, fraction: float) -> None:
        """Beyond the paper: the tiles active at s lose ``fraction`` of their weight at once.

        The session calls it where the actor stalls under autonomy (``SessionConfig.stall_cut``),
        so the supervisor takes over there within the same trial.
        """
        self._weights[self.tiles.active(s)] *= 1.0 - _check_unit("fraction", fraction)

    def end_trial(self, success: bool = True) -> None:
        """Decays every weight, then adds the increment to this trial's visited tiles.

        Args:
            success: Whether the trial reached its goal; with ``failure_cut`` > 0 a
                failed trial cuts its visited tiles' weights instead.
        """
        # Decay first, so a tile visited in every trial converges to increment / (1 - decay).
        self._weights *= self.decay
        if success or self.failure_cut == 0.0:
            self._weights[self._visited] += self.increment
        else:
            self._weights[self._visited] *= 1.0 - self.failure_cut
        self._visited[:] = False
        self.n_trials += 1

    def state_dict(self) -> dict[str, np.ndarray]:
        """Weights, the current trial's visited set and the trial count."""
        return {
            "weights": self._weights.copy(),
            "visited": self._visited.copy(),
            "n_trials": np.array(self.n_trials, dtype=np.int64),
        }

    def load_state_dict(self, d: dict[str, np.ndarray]) -> None:
        """Restores :meth:`state_dict` (the tile coder must have the same size)."""
        n = (self.tiles.n_features,)
        weights = _get(d, "weights", n, "VisitationGain").astype(np.float64)
        visited = _get(d, "visited", n, "VisitationGain").astype(bool)
        n_trials = int(_get(d, "n_trials", (), "VisitationGain"))
        self._weights[:] = weights
        self._visited[:] = visited
        self.n_trials = n_trials

    def __repr__(self) -> str:
        return (
            f"VisitationGain({self.tiles!r}, increment={self.increment}, decay={self.decay}, "
            f"k_max={self.k_max})"
        )


class TrialSchedule:
    """Two-phase baseline of section 3.1: k = 0 for the first N trials, then ``k_after``."""

    def __init__(self, n_supervised: int, k_after: float = 1.0) -> None:
        """Creates the schedule at trial 0.

        Args:
            n_supervised: Number of fully supervised trials N, ``>= 0``.
            k_after: k from trial N on (0-based), in [0, 1].

        Raises:
            ConfigError: On a negative or non-integer N or k_after outside [0, 1].
        """
        if isinstance(n_supervised, bool) or not isinstance(n_supervised, (int, np.integer)) or n_supervised < 0:
            raise ConfigError(f"gain: n_supervised must be an integer >= 0, got {n_supervised!r}")
        self.n_supervised = int(n_supervised)
        self.k_after = _check_unit("k_after", k_after)
        self.n_trials = 0

    def k(self, s: ArrayLike) -> float:
        """0 during the first N trials, ``k_after`` afterwards."""
        return 0.0 if self.n_trials < self.n_supervised else self.k_after

    def observe(self, s: ArrayLike) -> None:
        """Nothing to record."""

    def end_trial(self, success: bool = True) -> None:
        """Counts the trial."""
        self.n_trials += 1

    def state_dict(self) -> dict[str, np.ndarray]:
        """The trial count."""
        return {"n_trials": np.array(self.n_trials, dtype=np.int64)}

    def load_state_dict(self, d: dict[str, np.ndarray]) -> None:
        """Restores the trial count."""
        self.n_trials = int(_get(d, "n_trials", (), "TrialSchedule"))

    def __repr__(self) -> str:
        return f"TrialSchedule(n_supervised={self.n_supervised}, k_after={self.k_after})"


class TrustGain:
    """Beyond the paper: section 3.1's histogram with a floor of trust the actor earns by succeeding.

    ``k(s) = max(h(s), trust)``, where ``h`` is the visitation histogram (unchanged)
    and ``trust`` one number for the whole state space: it starts at 0 (the
    supervisor drives trial 1), rises by ``rise`` (up to the histogram's k_max) after
    every successful trial and loses ``fall`` of itself after a failed one. Why:
    the histogram grants autonomy only where the supervisor's route has been, so an
    actor that finds a better route is handed back to the supervisor, and Eq. 1's
    supervised term (weight 1 - k) pulls its weights back too, wherever it leaves
    that route. Trust is earned by results rather than by place, so it follows the
    actor onto its own route; a failure hands control back at once, everywhere.

    Attributes:
        histogram: The visitation histogram, updated as :class:`VisitationGain` always is.
        rise: Trust gained per successful trial.
        fall: Fraction of trust lost per failed trial.
        use_histogram: False: k = trust (the histogram is still kept, but not used).
        trust: The current floor of k.
    """

    def __init__(self, histogram: VisitationGain, *, rise: float = 0.02, fall: float = 0.5,
                 use_histogram: bool = True) -> None:
        """Creates the gain with no trust (k = h(s), 0 everywhere for a new histogram).

        Raises:
            ConfigError: If rise or fall is outside [0, 1].
        """
        if not isinstance(histogram, VisitationGain):
            raise TypeError(f"histogram must be a VisitationGain, got {type(histogram).__name__}")
        self.histogram = histogram
        self.rise = _check_unit("rise", rise)
        self.fall = _check_unit("fall", fall)
        self.use_histogram = bool(use_histogram)
        self.trust = 0.0

    @property
    def tiles(self) -> TileCoder:
        """The histogram's tile coder."""
        return self.histogram.tiles

    @property
    def weights(self) -> np.ndarray:
        """The histogram's weights (a view)."""
        return self.histogram.weights

    @property
    def n_trials(self) -> int:
        """Completed trials."""
        return self.histogram.n_trials

    def k(self, s: ArrayLike) -> float:
        """``max(h(s), trust)`` (or ``trust`` without the histogram), s of shape ``(D,)``."""
        if not self.use_histogram:
            return self.trust
        return max(self.histogram.k(s), self.trust)

    def k_batch(self, states: ArrayLike) -> np.ndarray:
        """k for a batch of states, shape ``(n, D)`` -> ``(n,)``."""
        if not self.use_histogram:
            return np.full(np.shape(states)[0], self.trust)
        return np.maximum(self.histogram.k_batch(states), self.trust)

    def observe(self, s: ArrayLike) -> None:
        """Marks the histogram's tiles at s as visited."""
        self.histogram.observe(s)

    def cut(self, s: ArrayLike, fraction: float) -> None:
        """Where the actor stalls (:class:`StallCut`): the histogram at s and the trust lose ``fraction``."""
        self.histogram.cut(s, fraction)
        self.trust *= 1.0 - _check_unit("fraction", fraction)

    def end_trial(self, success: bool = True) -> None:
        """The histogram's update, then trust rises on success and falls on failure."""
        self.histogram.end_trial(success)
        if success:
            self.trust = min(self.histogram.k_max, self.trust + self.rise)
        else:
            self.trust = self.trust * (1.0 - self.fall)

    def state_dict(self) -> dict[str, np.ndarray]:
        """The histogram's state and the trust."""
        return {**self.histogram.state_dict(), "trust": np.array(self.trust)}

    def load_state_dict(self, d: dict[str, np.ndarray]) -> None:
        """Restores :meth:`state_dict`; a histogram saved without trust (``--k auto``) starts at trust 0."""
        self.histogram.load_state_dict(d)
        self.trust = _check_unit("trust", float(_get(d, "trust", (), "TrustGain"))) if "trust" in d else 0.0

    def __repr__(self) -> str:
        return (f"TrustGain({self.histogram!r}, rise={self.rise}, fall={self.fall}, "
                f"use_histogram={self.use_histogram})")


class StallCut:
    """Beyond the paper: take autonomy back where the actor is stuck (a session observer).

    A supervised step at a state the histogram hands to the actor (k(s) >=
    ``k_min``) where the position (the first two state entries) moved less than
    ``distance`` (net) over the last ``window`` seconds means the actor is stuck
    there: every later trial would time out at the same place, because visiting it
    keeps raising k. The tiles active there lose ``cut`` of their weight at once and
    the supervisor takes over; autonomy grows back at the normal rate. Only while
    learning with k from the histogram.

    Attributes:
        cuts: How often autonomy was taken back.
    """

    def __init__(self, gain: VisitationGain | TrustGain, config: StallConfig, control_dt: float) -> None:
        self.gain, self.config = gain, config
        self._track: deque[tuple[float, float]] = deque(maxlen=max(1, round(config.window / control_dt)))
        self.cuts = 0

    def on_trial_start(self, session: Any) -> None:
        self._track.clear()

    def on_step(self, session: Any, record: Any) -> None:
        settings = session.settings
        if not (record.learned and record.supervisor_active and settings.k_mode == "auto"):
            return
        s, track, cfg = record.s, self._track, self.config
        track.append((float(s[0]), float(s[1])))
        if len(track) == track.maxlen and record.k_schedule >= cfg.k_min:
            (x0, z0), (x1, z1) = track[0], track[-1]
            if math.hypot(x1 - x0, z1 - z0) < cfg.distance:
                self.gain.cut(s, cfg.cut)
                self.cuts += 1
                track.clear()

    def on_trial_end(self, session: Any, result: Any) -> None:
        pass

    def on_event(self, session: Any, kind: str, fields: dict[str, Any]) -> None:
        pass

    def on_settings(self, session: Any, settings: Any) -> None:
        pass
