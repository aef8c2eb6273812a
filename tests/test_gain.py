"""Tests for teleop.gain: the section 3.1 visitation histogram and the baselines."""

from __future__ import annotations

import math

import numpy as np
import pytest

from teleop.errors import ConfigError
from teleop.gain import ConstantGain, GainScheduler, TrialSchedule, VisitationGain
from teleop.tiles import TileCoder


def _ship_tiles() -> TileCoder:
    # Section 3.1: 25 uniform tilings, 0.5 km tiles over the ship's region.
    return TileCoder([0.0, -2.0], [6.0, 2.0], [0.5, 0.5], n_tilings=25)


A = np.array([3.66, -1.86])  # the ship's start
B = np.array([0.5, 1.5])  # more than a tile away from A in both dimensions


def test_all_schedulers_satisfy_the_protocol() -> None:
    for sched in (ConstantGain(0.5), VisitationGain(_ship_tiles()), TrialSchedule(3)):
        assert isinstance(sched, GainScheduler)


@pytest.mark.parametrize("bad", [-0.1, 1.1, float("nan"), "0.5", True])
def test_constant_gain_validation(bad: object) -> None:
    with pytest.raises(ConfigError, match=r"k must be .*\[0, 1\]"):
        ConstantGain(bad)  # type: ignore[arg-type]
    gain = ConstantGain(0.2)
    with pytest.raises(ConfigError):
        gain.set(bad)  # type: ignore[arg-type]
    assert gain.k(A) == 0.2


def test_constant_gain() -> None:
    gain = ConstantGain(0.3)
    gain.observe(A)
    gain.end_trial()
    assert gain.k(A) == gain.k(B) == 0.3
    gain.set(1.0)
    other = ConstantGain(0.0)
    other.load_state_dict(gain.state_dict())
    assert other.k(A) == 1.0


def test_visitation_gain_validation() -> None:
    tiles = _ship_tiles()
    with pytest.raises(ConfigError, match=r"k_max must be in \[0, 1\]"):
        VisitationGain(tiles, k_max=1.5)
    with pytest.raises(ConfigError, match=r"decay must be in \(0, 1\]"):
        VisitationGain(tiles, decay=1.01)
    with pytest.raises(ConfigError, match="decay"):
        VisitationGain(tiles, decay=0.0)
    with pytest.raises(ConfigError, match="increment must be >= 0"):
        VisitationGain(tiles, increment=-1e-3)


def test_k_grows_two_percent_per_trial_and_reaches_one_at_fifty() -> None:
    gain = VisitationGain(_ship_tiles(), decay=1.0)
    assert gain.k(A) == 0.0
    for trial in range(1, 101):
        for _ in range(10):  # many steps in the same state: still one increment per tile
            gain.observe(A)
        gain.end_trial()
        k = gain.k(A)
        assert k <= 1.0
        if trial <= 50:
            assert k == pytest.approx(0.02 * trial, abs=1e-12)
        if trial == 49:
            assert k < 1.0
        if trial >= 50:
            assert k == pytest.approx(1.0, abs=1e-12)
    assert gain.k(B) == 0.0
    assert gain.n_trials == 100


def test_paper_decay_golden_values() -> None:
    # Decay then increment: a tile visited every trial holds 0.0008 * (1 - 0.999^n) / 0.001
    # after n trials, so k = 20 (1 - 0.999^n) and k first reaches 1 at n = 52.
    gain = VisitationGain(_ship_tiles())
    first_full = None
    for n in range(1, 81):
        gain.observe(A)
        gain.end_trial()
        k = gain.k(A)
        assert k <= 1.0
        if k < 1.0:
            assert k == pytest.approx(20 * (1 - 0.999**n), rel=1e-10)
        elif first_full is None:
            first_full = n
    assert first_full == math.ceil(math.log(0.95) / math.log(0.999)) == 52


def test_decay_before_increment() -> None:
    gain = VisitationGain(_ship_tiles(), decay=0.5)
    gain.observe(A)
    gain.end_trial()
    assert gain.k(A) == pytest.approx(0.02)  # not 0.01: the fresh increment is not decayed
    gain.observe(A)
    gain.end_trial()
    assert gain.k(A) == pytest.approx(0.02 * 0.5 + 0.02)


def test_unvisited_region_decays() -> None:
    gain = VisitationGain(_ship_tiles())
    for _ in range(30):
        gain.observe(A)
        gain.end_trial()
    k_a = gain.k(A)
    previous = k_a
    for _ in range(100):
        gain.observe(B)
        gain.end_trial()
        now = gain.k(A)
        assert now < previous
        previous = now
    assert gain.k(A) == pytest.approx(k_a * 0.999**100, rel=1e-12)
    assert gain.k(B) == 1.0  # 20 (1 - 0.999^100) = 1.9, capped at k_max


def test_k_batch_matches_k_and_is_capped() -> None:
    gain = VisitationGain(_ship_tiles(), increment=0.01, decay=1.0, k_max=0.9)
    for _ in range(10):
        gain.observe(A)
        gain.observe(A + 0.2)
        gain.end_trial()
    states = np.random.default_rng(0).uniform([0, -2], [6, 2], (300, 2))
    states = np.vstack([states, A, A + 0.2, A + 0.1])
    ks = gain.k_batch(states)
    assert ks.shape == (len(states),)
    np.testing.assert_array_equal(ks, [gain.k(s) for s in states])
    assert ks.max() == 0.9 and ks.min() == 0.0


def test_visitation_state_dict_round_trip() -> None:
    gain = VisitationGain(_ship_tiles())
    for _ in range(7):
        gain.observe(A)
        gain.end_trial()
    gain.observe(B)  # mid-trial: the visited set is part of the state
    other = VisitationGain(_ship_tiles())
    other.load_state_dict(gain.state_dict())
    assert other.n_trials == 7
    gain.end_trial()
    other.end_trial()
    np.testing.assert_array_equal(other.weights, gain.weights)
    small = VisitationGain(TileCoder([0], [1], [0.5]))
    with pytest.raises(ConfigError, match="expected"):
        small.load_state_dict(gain.state_dict())
    with pytest.raises(ConfigError, match="missing 'weights'"):
        small.load_state_dict({})


def test_trial_schedule_switches_at_exactly_n() -> None:
    sched = TrialSchedule(3, k_after=0.8)
    seen = []
    for _ in range(6):
        seen.append(sched.k(A))
        sched.observe(A)
        sched.end_trial()
    assert seen == [0.0, 0.0, 0.0, 0.8, 0.8, 0.8]
    assert TrialSchedule(0).k(A) == 1.0
    again = TrialSchedule(3, k_after=0.8)
    again.load_state_dict(sched.state_dict())
    assert again.n_trials == 6 and again.k(A) == 0.8


@pytest.mark.parametrize(
    ("args", "match"),
    [((3, 1.5), r"k_after must be in \[0, 1\]"), ((3, -0.1), "k_after"), ((-1,), "n_supervised"),
     ((2.5,), "n_supervised")],
)
def test_trial_schedule_validation(args: tuple, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        TrialSchedule(*args)


def test_failure_cut_takes_autonomy_back_where_trials_fail() -> None:
    tiles = _ship_tiles()
    paper = VisitationGain(tiles)
    cut = VisitationGain(tiles, failure_cut=0.5)
    s = np.array([3.0, -1.0])
    for gain in (paper, cut):
        for _ in range(20):
            gain.observe(s)
            gain.end_trial()
    k0 = paper.k(s)
    assert cut.k(s) == k0 > 0.3  # identical while trials succeed
    for gain in (paper, cut):
        gain.observe(s)
        gain.end_trial(success=False)
    assert paper.k(s) == pytest.approx(0.999 * k0 + 0.02)  # the paper counts a failed visit
    assert cut.k(s) == pytest.approx(0.5 * 0.999 * k0)
    with pytest.raises(ConfigError):
        VisitationGain(tiles, failure_cut=1.5)


def test_cut_takes_autonomy_back_at_once_where_asked() -> None:
    tiles = _ship_tiles()
    gain = VisitationGain(tiles)
    s, far = np.array([3.0, -1.0]), np.array([-3.0, 1.5])
    for _ in range(30):
        gain.observe(s)
        gain.observe(far)
        gain.end_trial()
    k_far = gain.k(far)
    gain.cut(s, 1.0)
    assert gain.k(s) == 0.0 and gain.k(far) == k_far > 0.3  # only the tiles active at s
    with pytest.raises(ConfigError):
        gain.cut(s, 2.0)


# ---------------------------------------------------------------- TrustGain (beyond the paper)
def test_trust_gain_rises_with_successes_and_falls_with_a_failure() -> None:
    from teleop.gain import TrustGain

    gain = TrustGain(VisitationGain(_ship_tiles()), rise=0.25, fall=0.5)
    assert isinstance(gain, GainScheduler)
    assert gain.k(A) == 0.0 and gain.k(B) == 0.0  # trial 1: the supervisor drives
    for _ in range(3):
        gain.observe(A)
        gain.end_trial(success=True)
    assert gain.trust == 0.75
    assert gain.k(B) == 0.75  # B was never visited: the histogram gives 0 there, trust does not
    assert gain.histogram.k(B) == 0.0
    assert gain.k(A) == max(gain.histogram.k(A), 0.75)
    gain.end_trial(success=False)
    assert gain.trust == 0.375 and gain.k(B) == 0.375
    for _ in range(10):
        gain.end_trial(success=True)
    assert gain.trust == 1.0  # capped at the histogram's k_max


def test_trust_gain_takes_the_histogram_where_it_is_higher_and_can_ignore_it() -> None:
    from teleop.gain import TrustGain

    hist = VisitationGain(_ship_tiles(), increment=0.01)
    gain = TrustGain(hist, rise=0.01)
    for _ in range(5):
        gain.observe(A)
        gain.end_trial()
    assert hist.k(A) > gain.trust > 0.0
    assert gain.k(A) == hist.k(A) and gain.k(B) == gain.trust
    np.testing.assert_array_equal(gain.k_batch(np.array([A, B])), [hist.k(A), gain.trust])
    alone = TrustGain(VisitationGain(_ship_tiles(), increment=0.01), rise=0.01, use_histogram=False)
    for _ in range(5):
        alone.observe(A)
        alone.end_trial()
    assert alone.k(A) == alone.k(B) == alone.trust


def test_trust_gain_cut_takes_back_trust_and_the_histogram_there() -> None:
    from teleop.gain import TrustGain

    gain = TrustGain(VisitationGain(_ship_tiles(), increment=0.01), rise=0.5)
    gain.observe(A)
    gain.end_trial()
    before = gain.histogram.k(A)
    gain.cut(A, 1.0)
    assert gain.trust == 0.0 and gain.histogram.k(A) == 0.0 < before


def test_trust_gain_state_round_trip_and_a_plain_histograms_state() -> None:
    from teleop.gain import TrustGain

    gain = TrustGain(VisitationGain(_ship_tiles()), rise=0.3)
    gain.observe(A)
    gain.end_trial()
    d = gain.state_dict()
    other = TrustGain(VisitationGain(_ship_tiles()), rise=0.3)
    other.load_state_dict(d)
    assert other.trust == 0.3 and other.n_trials == 1
    np.testing.assert_array_equal(other.weights, gain.weights)
    # A learner saved by --k auto has no trust: it starts at none.
    plain = VisitationGain(_ship_tiles())
    plain.observe(A)
    plain.end_trial()
    other.load_state_dict(plain.state_dict())
    assert other.trust == 0.0 and other.k(A) == plain.k(A)
    with pytest.raises(ConfigError, match="trust"):
        other.load_state_dict({**d, "trust": np.array(1.5)})


@pytest.mark.parametrize("field", ["rise", "fall"])
def test_trust_config_validation(field: str) -> None:
    from teleop.gain import TrustConfig

    with pytest.raises(ConfigError):
        TrustConfig(**{field: 1.5})
    with pytest.raises(ConfigError):
        TrustConfig(**{field: float("nan")})
