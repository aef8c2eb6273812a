"""Tests for teleop.learner: Figure 2, Eq. 1 / Eq. 2, traces, determinism, storage."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from teleop.errors import ConfigError
from teleop.learner import LearnerConfig, SupervisedActorCritic
from teleop.tiles import TileCoder


def _coder(n_tilings: int = 25, memory_size: int | None = None) -> TileCoder:
    return TileCoder([0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.2, 0.2, 1.0], n_tilings=n_tilings,
                     memory_size=memory_size)


def _learner(seed: int = 0, **kw: object) -> SupervisedActorCritic:
    kw.setdefault("sigma", (0.1, 0.1, 0.2))
    return SupervisedActorCritic(_coder(), _coder(), LearnerConfig(**kw), np.random.default_rng(seed))


def _run(learner: SupervisedActorCritic, inputs: np.random.Generator, n_steps: int) -> list[float]:
    """Drives Figure 2 on a random (but seeded) stream of states, rewards and a_S."""
    deltas = []
    s = inputs.random(3)
    for i in range(n_steps):
        if i % 40 == 0:
            learner.begin_trial()
        a_a = learner.act(s)
        a_e = learner.explore()
        a_s = None if i % 7 == 0 else inputs.normal(size=3)
        _, k_used = learner.composite(a_a, a_e, a_s, float(inputs.random()))
        s_next = np.clip(s + 0.05 * inputs.normal(size=3), 0, 1)
        deltas.append(learner.update(s, a_a, a_e, a_s, k_used, float(inputs.normal()), s_next, i % 40 == 39))
        s = s_next
    return deltas


# ---------------------------------------------------------- configuration


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"alpha": -0.1}, "alpha must be >= 0"),
        ({"gamma": 1.5}, r"gamma must be in \[0, 1\]"),
        ({"lam": -0.1}, r"lam must be in \[0, 1\]"),
        ({"rule": "eq3"}, "allowed: eq1, eq2"),
        ({"sigma": ()}, "sigma"),
        ({"sigma": (0.1, -1.0)}, "sigma must be >= 0"),
        ({"sigma": (0.1, 0.1), "actor_init": (0.0, 0.0, 0.0)}, "actor_init must have 1 or 2"),
        ({"action_low": (1.0,), "action_high": (0.0,)}, "action_low < action_high"),
        ({"beta": float("nan")}, "finite"),
        ({"trace_cutoff": 1.0}, "trace_cutoff"),
        ({"actor_delta_clip": -1.0}, "actor_delta_clip"),
        ({"explore_corr": 1.0}, r"explore_corr must be in \[0, 1\)"),
        ({"explore_corr": -0.1}, "explore_corr"),
        ({"td_anneal": (150, 100, 0.3)}, "start < end"),
        ({"td_anneal": (0, 100, 1.5)}, r"factor in \[0, 1\]"),
        ({"td_anneal": (0, 100)}, "td_anneal must be"),
    ],
)
def test_config_validation(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        LearnerConfig(**kwargs)


def test_config_normalises_sequences() -> None:
    cfg = LearnerConfig(sigma=[0.1, 0.2], actor_init=[1])
    assert cfg.sigma == (0.1, 0.2) and cfg.actor_init == (1.0,) and cfg.n_actions == 2
    hash(cfg)  # frozen and hashable


def test_mismatched_state_dimensions() -> None:
    with pytest.raises(ConfigError, match="same state"):
        SupervisedActorCritic(_coder(), TileCoder([0], [1], [0.1]), LearnerConfig(), np.random.default_rng(0))


# -------------------------------------------------------- initialisation


def test_value_and_policy_initialisation() -> None:
    learner = _learner(critic_init=-1000.0, actor_init=(0.5, -2.0, 3.0))
    states = np.random.default_rng(0).uniform(-0.5, 1.5, (200, 3))
    np.testing.assert_allclose(learner.value_batch(states), -1000.0, rtol=1e-12)
    np.testing.assert_allclose(learner.act_batch(states), np.tile([0.5, -2.0, 3.0], (200, 1)), rtol=1e-12)
    assert learner.value(states[0]) == pytest.approx(-1000.0, rel=1e-12)
    np.testing.assert_allclose(learner.act(states[0]), [0.5, -2.0, 3.0])
    np.testing.assert_allclose(learner.critic_weights, -1000.0 / 25)
    assert learner.actor_weights.shape == (3, learner.actor_tiles.n_features)


def test_actor_init_broadcasts_and_clips() -> None:
    learner = _learner(actor_init=(2.0,), action_low=(-1.0,), action_high=(1.0, 1.5, 3.0))
    np.testing.assert_allclose(learner.act([0.5, 0.5, 0.5]), [1.0, 1.5, 2.0])
    np.testing.assert_allclose(learner.act_batch([[0.5, 0.5, 0.5]]), [[1.0, 1.5, 2.0]])


# ---------------------------------------------------------------- critic


def _random_walk_rmse(lam: float, episodes: int, seed: int) -> float:
    """Sutton & Barto's 5-state random walk; true values 1/6 .. 5/6."""
    tiles = TileCoder([1.0], [5.0], [0.5], n_tilings=25)  # integer states never share a tile
    cfg = LearnerConfig(alpha=0.0, beta=0.05, gamma=1.0, lam=lam, sigma=(0.0,), critic_init=0.5)
    learner = SupervisedActorCritic(tiles, tiles, cfg, np.random.default_rng(seed))
    walk = np.random.default_rng(seed + 1)
    zero = np.zeros(1)
    for _ in range(episodes):
        learner.begin_trial()
        s = 3
        while True:
            s_next = s + (1 if walk.random() < 0.5 else -1)
            terminal = s_next in (0, 6)
            r = 1.0 if s_next == 6 else 0.0
            learner.update([float(s)], zero, zero, None, 1.0, r, [float(min(max(s_next, 1), 5))], terminal)
            if terminal:
                break
            s = s_next
    values = learner.value_batch(np.arange(1, 6, dtype=float)[:, None])
    return float(np.sqrt(np.mean((values - np.arange(1, 6) / 6) ** 2)))


def test_td_lambda_random_walk_converges() -> None:
    assert _random_walk_rmse(lam=0.7, episodes=1500, seed=0) < 0.06


def test_td_lambda_deterministic_chain_exact() -> None:
    # Chain 0 -> 1 -> ... -> 5 (terminal), reward -1 per step, gamma = 0.9:
    # V(i) = -(1 - gamma^(5 - i)) / (1 - gamma).
    tiles = TileCoder([0.0], [5.0], [0.5], n_tilings=5)
    cfg = LearnerConfig(beta=0.3, gamma=0.9, lam=0.7, sigma=(0.0,), trace_cutoff=0.0)
    learner = SupervisedActorCritic(tiles, tiles, cfg, np.random.default_rng(0))
    zero = np.zeros(1)
    for _ in range(400):
        learner.begin_trial()
        for i in range(5):
            learner.update([float(i)], zero, zero, None, 1.0, -1.0, [float(i + 1)], i == 4)
    expected = -(1 - 0.9 ** (5 - np.arange(5))) / (1 - 0.9)
    np.testing.assert_allclose(learner.value_batch(np.arange(5.0)[:, None]), expected, atol=1e-9)


def test_replacing_traces() -> None:
    learner = _learner(gamma=1.0, lam=0.7)
    s, other = np.array([0.1, 0.1, 0.0]), np.array([0.9, 0.9, 1.0])
    z = np.zeros(3)
    learner.update(s, z, z, None, 1.0, 0.0, s, False)
    learner.update(s, z, z, None, 1.0, 0.0, s, False)  # revisit: trace 1, not 1.7 (accumulating)
    idx = learner.critic_tiles.active(s)
    np.testing.assert_array_equal(learner.traces[idx], 1.0)
    learner.update(other, z, z, None, 1.0, 0.0, other, False)
    np.testing.assert_allclose(learner.traces[idx], 0.7)
    np.testing.assert_array_equal(learner.traces[learner.critic_tiles.active(other)], 1.0)
    assert learner.n_live_traces == 50
    learner.begin_trial()
    assert learner.n_live_traces == 0 and not learner.traces.any()


def _dense_reference(n_steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Figure 2 with dense traces and no cutoff, written independently."""
    cfg = LearnerConfig(sigma=(0.1, 0.1, 0.2), gamma=0.95, trace_cutoff=0.0)
    critic, actor = _coder(), _coder()
    learner = SupervisedActorCritic(critic, actor, cfg, np.random.default_rng(seed))
    theta = np.zeros(critic.n_features)
    w = np.zeros((actor.n_features, 3))
    e = np.zeros(critic.n_features)
    inputs = np.random.default_rng(seed + 100)
    s = inputs.random(3)
    for i in range(n_steps):
        if i % 40 == 0:
            e[:] = 0
        a_a = w[actor.active(s)].sum(0)
        a_e = learner.explore()
        a_s = None if i % 7 == 0 else inputs.normal(size=3)
        k_drawn = float(inputs.random())  # drawn every step, as in _run
        k = 1.0 if a_s is None else k_drawn
        s_next = np.clip(s + 0.05 * inputs.normal(size=3), 0, 1)
        r, term = float(inputs.normal()), i % 40 == 39
        e *= cfg.gamma * cfg.lam
        e[critic.active(s)] = 1.0
        v_next = 0.0 if term else theta[critic.active(s_next)].sum()
        delta = r + cfg.gamma * v_next - theta[critic.active(s)].sum()
        theta += cfg.beta / 25 * delta * e
        sup = 0.0 if a_s is None else (1 - k) * (a_s - a_a)
        w[actor.active(s)] += cfg.alpha / 25 * (k * delta * a_e + sup)
        s = s_next
    return theta, w


def test_sparse_traces_match_dense_reference() -> None:
    theta_ref, w_ref = _dense_reference(600, seed=3)
    for cutoff, tol in ((0.0, 1e-10), (1e-4, 1e-3)):
        learner = _learner(seed=3, gamma=0.95, trace_cutoff=cutoff)
        _run(learner, np.random.default_rng(103), 600)
        np.testing.assert_allclose(learner.critic_weights, theta_ref, atol=tol)
        np.testing.assert_allclose(learner.actor_weights, w_ref.T, atol=tol)


# ----------------------------------------------------------------- actor


@pytest.mark.parametrize(
    "kw",
    [{}, {"rule": "eq2"}, {"actor_delta_clip": 0.3}, {"trace_cutoff": 0.0, "lam": 0.9}, {"stochastic_k": True},
     {"action_low": (-0.5, -0.5, 0.0), "action_high": (0.5, 0.5, 1.0)}],
)
def test_compiled_update_is_the_numpy_update_bit_for_bit(kw: dict) -> None:
    # Figure 2 as printed (SupervisedActorCritic._figure2) is the definition; unhashed
    # tiles run the compiled accelerator (teleop.kernels). Both must give the same
    # deltas, weights and traces, bit for bit.
    compiled, numpy_path = _learner(3, **kw), _learner(3, **kw)
    assert compiled._compiled
    numpy_path._compiled = False
    d1 = _run(compiled, np.random.default_rng(9), 600)
    d2 = _run(numpy_path, np.random.default_rng(9), 600)
    assert np.array(d1).tobytes() == np.array(d2).tobytes()
    for a, b in ((compiled._theta, numpy_path._theta), (compiled._w, numpy_path._w), (compiled._e, numpy_path._e),
                 (np.sort(compiled._live), numpy_path._live)):  # the compiled list keeps arrival order
        assert a.tobytes() == b.tobytes()
    assert compiled.n_live_traces == numpy_path.n_live_traces > 0


def test_compiled_sums_are_numpys_sums() -> None:
    from teleop.kernels import np_rows_sum, np_sum

    rng = np.random.default_rng(1)
    for m in (1, 2, 3):
        for n in (1, 7, 8, 9, 25, 128):  # the learner compiles its update up to 128 tilings
            w = rng.standard_normal((300, m)) * 10.0 ** rng.uniform(-3, 3, size=(300, 1))
            idx = rng.choice(300, n, replace=False).astype(np.int64)
            assert np_rows_sum(w, idx).tobytes() == np.add.reduce(w.take(idx, axis=0), axis=0).tobytes()
            col = w[:, 0].copy()
            assert np_sum(col, idx) == np.add.reduce(col[idx])


def test_eq1_k0_regresses_onto_supervisor() -> None:
    learner = _learner(alpha=0.1)
    s = np.array([0.3, 0.6, 1.0])
    a_s = np.array([0.4, -1.2, 2.0])
    z = np.zeros(3)
    for _ in range(150):
        a_a = learner.act(s)
        learner.update(s, a_a, learner.explore(), a_s, 0.0, 5.0, s, False)
    np.testing.assert_allclose(learner.act(s), a_s, atol=1e-5)  # (1 - alpha)^150 ~ 1.4e-7
    far = np.array([0.9, 0.05, 0.0])
    np.testing.assert_array_equal(learner.act(far), z)  # no shared tile: untouched


def test_eq1_k1_moves_along_delta_times_exploration() -> None:
    learner = _learner(alpha=0.1, td_scale=0.5)
    s = np.array([0.5, 0.5, 0.0])
    a_e = np.array([0.2, -0.1, 0.05])
    a_s = np.array([9.0, 9.0, 9.0])  # ignored at k = 1
    delta = learner.update(s, learner.act(s), a_e, a_s, 1.0, 2.0, s, True)
    assert delta == pytest.approx(2.0)
    np.testing.assert_allclose(learner.act(s), 0.1 * 0.5 * delta * a_e)
    delta = learner.update(s, learner.act(s), a_e, a_s, 1.0, -3.0, s, True)
    assert delta < 0


def test_actor_delta_clip_bounds_the_actor_step_not_the_critic() -> None:
    s = np.array([0.5, 0.5, 0.0])
    a_e = np.array([0.2, -0.1, 0.05])
    plain, clipped = _learner(td_scale=0.5), _learner(td_scale=0.5, actor_delta_clip=5.0)
    for learner in (plain, clipped):  # a failure's charge: delta = -450 in one step
        delta = learner.update(s, learner.act(s), a_e, None, 1.0, -450.0, s, True)
        assert delta == pytest.approx(-450.0)
    np.testing.assert_array_equal(plain.value(s), clipped.value(s))  # the critic saw the real delta
    np.testing.assert_allclose(plain.act(s), 0.1 * 0.5 * -450.0 * a_e)
    np.testing.assert_allclose(clipped.act(s), 0.1 * 0.5 * -5.0 * a_e)
    # Inside the clip nothing changes, bit for bit.
    a, b = _learner(td_scale=0.5), _learner(td_scale=0.5, actor_delta_clip=5.0)
    for learner in (a, b):
        learner.update(s, learner.act(s), a_e, None, 1.0, 2.0, s, True)
    np.testing.assert_array_equal(a.act(s), b.act(s))


def test_td_anneal_shrinks_the_reinforcement_step_after_start_trials_learnt_from() -> None:
    s = np.array([0.5, 0.5, 0.0])
    a_e = np.array([0.2, -0.1, 0.05])
    learner = _learner(alpha=0.1, td_scale=0.6, td_anneal=(2, 6, 0.25))
    seen = []
    for trial in range(8):
        learner.begin_trial()
        seen.append(learner.td_scale_now())
        before = learner.act(s).copy()
        delta = learner.update(s, learner.act(s), a_e, None, 1.0, 2.0, s, True)
        # Eq. 1 at k = 1: w += (alpha / n) td_scale delta a_E, with this trial's scale.
        np.testing.assert_allclose(learner.act(s) - before, 0.1 * seen[-1] * delta * a_e, rtol=1e-12, atol=1e-15)
        # A trial with no update (an evaluation's, learning off) does not count.
        learner.begin_trial()
    np.testing.assert_allclose(seen, [0.6, 0.6, 0.6, 0.4875, 0.375, 0.2625, 0.15, 0.15])
    assert learner.trials_learnt == 8
    assert _learner(td_scale=0.6).td_scale_now() == 0.6  # None: constant, the paper's
    assert LearnerConfig(td_anneal=()).td_anneal is None
    assert LearnerConfig(td_anneal=[1, 2, 0.5]).td_anneal == (1.0, 2.0, 0.5)


def test_eq2_pushes_away_from_supervisor_when_delta_negative() -> None:
    s = np.array([0.5, 0.5, 0.0])
    a_s = np.array([1.0, 1.0, 1.0])
    z = np.zeros(3)
    moved = {}
    for rule in ("eq1", "eq2"):
        learner = _learner(rule=rule, critic_init=0.0)
        delta = learner.update(s, learner.act(s), z, a_s, 0.0, -1.0, s, True)
        assert delta == pytest.approx(-1.0)
        moved[rule] = learner.act(s)
    assert np.all(moved["eq1"] > 0)  # Eq. 1: towards a_S regardless of delta
    assert np.all(moved["eq2"] < 0)  # Eq. 2: delta < 0 ascends the supervised error
    np.testing.assert_allclose(moved["eq2"], -moved["eq1"])


def test_missing_supervisor_drops_supervised_term() -> None:
    s = np.array([0.5, 0.5, 0.0])
    a_e = np.array([1.0, 0.0, -1.0])
    learner = _learner(alpha=0.1)
    learner.update(s, learner.act(s), a_e, None, 0.25, 1.0, s, True)
    np.testing.assert_allclose(learner.act(s), 0.1 * 0.25 * 1.0 * a_e)


def test_composite_action() -> None:
    learner = _learner()
    a_a, a_e, a_s = np.array([1.0, 2, 3]), np.array([0.1, 0.1, 0.1]), np.array([-1.0, 0, 1])
    a, k = learner.composite(a_a, a_e, a_s, 0.25)
    assert k == 0.25
    np.testing.assert_allclose(a, 0.25 * (a_a + a_e) + 0.75 * a_s)
    a, k = learner.composite(a_a, a_e, None, 0.25)
    assert k == 1.0
    np.testing.assert_allclose(a, a_a + a_e)
    with pytest.raises(ConfigError, match=r"k must be in \[0, 1\]"):
        learner.composite(a_a, a_e, a_s, 1.5)


def test_composite_is_the_numpy_formula_bit_for_bit() -> None:
    learner = _learner()
    rng = np.random.default_rng(4)
    for _ in range(500):
        a_a, a_e, a_s = rng.normal(size=(3, 3)) * rng.choice([1e-3, 1.0, 1e3])
        k = float(rng.random())
        a, _ = learner.composite(a_a, a_e, a_s, k)
        assert a.tobytes() == (k * (a_a + a_e) + (1.0 - k) * a_s).tobytes()


def test_stochastic_k_footnote2() -> None:
    learner = _learner(stochastic_k=True)
    a_a, a_e, a_s = np.ones(3), np.zeros(3), -np.ones(3)
    draws = []
    for _ in range(4000):
        a, k = learner.composite(a_a, a_e, a_s, 0.3)
        assert k in (0.0, 1.0)
        np.testing.assert_array_equal(a, a_a if k else a_s)
        draws.append(k)
    assert np.mean(draws) == pytest.approx(0.3, abs=0.03)
    assert all(learner.composite(a_a, a_e, a_s, 0.0)[1] == 0.0 for _ in range(50))
    assert all(learner.composite(a_a, a_e, a_s, 1.0)[1] == 1.0 for _ in range(50))


def test_exploration_statistics() -> None:
    learner = _learner(sigma=(0.1, 1.0, 0.0))
    samples = np.stack([learner.explore() for _ in range(5000)])
    assert samples.shape == (5000, 3)
    np.testing.assert_allclose(samples.std(axis=0), [0.1, 1.0, 0.0], rtol=0.05, atol=1e-12)


def test_held_exploration_keeps_sigma_correlates_draws_and_restarts_each_trial() -> None:
    """explore_corr rho: the same spread, lag-1 correlation rho, and no carry-over between trials."""
    held = _learner(sigma=(0.1, 1.0), explore_corr=0.8)
    trials = []
    for _ in range(400):
        held.begin_trial()
        trials.append(np.stack([held.explore() for _ in range(40)]))
    x = np.stack(trials)  # (trial, decision, action)
    np.testing.assert_allclose(x[:, 0].std(axis=0), [0.1 * 0.6, 0.6], rtol=0.08)  # sqrt(1 - rho^2) at the start
    settled = x[:, 10:].reshape(-1, 2)
    np.testing.assert_allclose(settled.std(axis=0), [0.1, 1.0], rtol=0.05)
    lag1 = np.corrcoef(x[:, 10:-1, 1].ravel(), x[:, 11:, 1].ravel())[0, 1]  # pooled over trials
    assert lag1 == pytest.approx(0.8, abs=0.05)
    # The first draw of a trial does not remember the last one of the trial before.
    assert abs(np.corrcoef(x[:-1, -1, 1], x[1:, 0, 1])[0, 1]) < 0.15
    # rho = 0 is the paper's draw, bit for bit.
    a, b = _learner(seed=3, sigma=(0.1, 1.0)), _learner(seed=3, sigma=(0.1, 1.0), explore_corr=0.0)
    np.testing.assert_array_equal(np.stack([a.explore() for _ in range(50)]), np.stack([b.explore() for _ in range(50)]))


# ------------------------------------------------ determinism and storage


def test_same_seed_is_bit_identical() -> None:
    runs = []
    for _ in range(2):
        learner = _learner(seed=11, stochastic_k=True)
        deltas = _run(learner, np.random.default_rng(5), 300)
        runs.append((learner.critic_weights.copy(), learner.actor_weights.copy(), deltas))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert runs[0][2] == runs[1][2]
    other = _learner(seed=12, stochastic_k=True)
    _run(other, np.random.default_rng(5), 300)
    assert not np.array_equal(other.actor_weights, runs[0][1])


def test_hashed_tables_learn_the_same_way() -> None:
    cfg = LearnerConfig(sigma=(0.1, 0.1, 0.2))
    hashed = SupervisedActorCritic(_coder(memory_size=4093), _coder(memory_size=4093), cfg,
                                   np.random.default_rng(0))
    deltas = _run(hashed, np.random.default_rng(1), 200)
    assert np.all(np.isfinite(deltas))
    s = np.array([0.3, 0.3, 0.0])
    a_s = np.array([1.0, 2.0, 3.0])
    for _ in range(200):
        hashed.update(s, hashed.act(s), np.zeros(3), a_s, 0.0, 0.0, s, True)
    np.testing.assert_allclose(hashed.act(s), a_s, atol=1e-4)


def test_save_load_continues_bit_identically(tmp_path: Path) -> None:
    learner = _learner(seed=2, stochastic_k=True, critic_init=-3.0, actor_init=(0.1, 0.2, 0.3),
                       td_scale=0.5, td_anneal=(1, 5, 0.5))
    _run(learner, np.random.default_rng(9), 130)  # stops mid-trial: traces are live
    assert learner.n_live_traces > 0
    path = tmp_path / "learner.npz"
    learner.save(path)
    loaded = SupervisedActorCritic.load(path)
    assert loaded.config == learner.config
    assert loaded.trials_learnt == learner.trials_learnt == 4  # the anneal's count, mid-trial
    np.testing.assert_array_equal(loaded.traces, learner.traces)
    tail_a = _run(learner, np.random.default_rng(10), 200)
    tail_b = _run(loaded, np.random.default_rng(10), 200)
    assert tail_a == tail_b
    np.testing.assert_array_equal(loaded.critic_weights, learner.critic_weights)
    np.testing.assert_array_equal(loaded.actor_weights, learner.actor_weights)
    # A given generator is used as is (fresh randomness from the caller's seed).
    again = SupervisedActorCritic.load(path, np.random.default_rng(123))
    assert again.rng.bit_generator.state == np.random.default_rng(123).bit_generator.state


def test_shared_tile_coder_round_trip(tmp_path: Path) -> None:
    tiles = _coder(n_tilings=7)
    learner = SupervisedActorCritic(tiles, tiles, LearnerConfig(), np.random.default_rng(0))
    learner.save(tmp_path / "x.npz")
    loaded = SupervisedActorCritic.load(tmp_path / "x.npz")
    assert loaded.critic_tiles is loaded.actor_tiles
    assert loaded.critic_tiles.n_tilings == 7


def test_load_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        SupervisedActorCritic.load(tmp_path / "missing.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file")
    # Not "pickled data ... allow_pickle" (numpy's guess for anything that is not .npy or .npz).
    with pytest.raises(ConfigError, match=r"not a teleop learner file \(not an \.npz archive\)"):
        SupervisedActorCritic.load(junk)
    with pytest.raises(ConfigError, match="is a directory"):
        SupervisedActorCritic.load(tmp_path)
    truncated = tmp_path / "truncated.npz"
    _learner().save(truncated)
    truncated.write_bytes(truncated.read_bytes()[:200])
    with pytest.raises(ConfigError, match="not a readable"):
        SupervisedActorCritic.load(truncated)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(ConfigError, match=r"not a teleop learner file \(no meta, critic_weights, "):
        SupervisedActorCritic.load(other)


def test_save_replaces_the_file_whole_and_creates_its_folder(tmp_path: Path) -> None:
    path = tmp_path / "new" / "folder" / "learner.npz"
    _learner(seed=1).save(path)  # an older learner
    learner = _learner(seed=2)
    learner.save(path)
    assert SupervisedActorCritic.load(path).rng.bit_generator.state == learner.rng.bit_generator.state
    assert sorted(p.name for p in path.parent.iterdir()) == ["learner.npz"]  # no temporary left
    path.write_bytes(b"")  # an empty file holds nothing to lose
    learner.save(path)
    assert SupervisedActorCritic.load(path).rng.bit_generator.state == learner.rng.bit_generator.state


@pytest.mark.parametrize("head", [b"\x89MCAP0\r\n", b"PK\x03\x04not numpy", b"import numpy\n"])
def test_save_never_replaces_a_file_that_is_not_a_learner(tmp_path: Path, head: bytes) -> None:
    """A recording (perhaps the one being written), a foreign zip, a source file: left byte for byte."""
    path = tmp_path / "precious"
    path.write_bytes(head + b"more bytes")
    with pytest.raises(ConfigError, match="will not replace"):
        _learner(seed=1).save(path)
    assert path.read_bytes() == head + b"more bytes"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["precious"]


def test_load_refuses_traces_that_disagree_with_the_live_list(tmp_path: Path) -> None:
    learner = _learner(seed=2)
    _run(learner, np.random.default_rng(9), 130)
    path = tmp_path / "learner.npz"
    learner.save(path)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["live"] = arrays["live"][1:]  # a nonzero trace that is not in the live list
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    with pytest.raises(ConfigError, match="disagree"):
        SupervisedActorCritic.load(bad)


def test_update_refuses_actions_of_the_wrong_length_and_k_outside_0_1() -> None:
    # The compiled update trusts the shapes: a short action wrote into the next tile's row.
    learner = _learner(seed=0)
    n = learner.n_actions
    s = np.full(learner.critic_tiles.n_dims, 0.5)
    ok = np.zeros(n)
    w0 = learner.actor_weights.copy()
    for a_actor, a_explore, a_super, k in ((np.zeros(n + 1), ok, None, 0.5), (ok, np.zeros(n - 1), None, 0.5),
                                           (ok, ok, np.zeros(1), 0.5), (ok, ok, None, float("nan")),
                                           (ok, ok, None, 5.0)):
        with pytest.raises(ConfigError, match="learner update"):
            learner.update(s, a_actor, a_explore, a_super, k, -1.0, s, False)
    assert np.array_equal(learner.actor_weights, w0)
