"""Tests for teleop.tasks.ship, ship_kernel and zermelo: section 3.1 and Figure 3."""

from __future__ import annotations

from dataclasses import replace

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from teleop.cli import main
from teleop.errors import ConfigError
from teleop.gain import HistogramConfig
from teleop.learner import LearnerConfig
from teleop.tasks import ship, ship_report, ship_kernel, zermelo
from teleop.tiles import TileCoder

_FIELDS = ("time_s", "success", "returns", "decisions", "path", "theta", "w", "hist")


# ------------------------------------------------------------ golden numbers
def test_supervisor_time_is_1111_s_as_in_the_paper() -> None:
    time_s, path = ship.supervisor_rollout(ship.ShipConfig())
    assert time_s == 1111.0
    assert math.hypot(*path[-1]) <= 0.1 < math.hypot(*path[-2])


def test_optimal_time_within_half_a_percent_of_536_6_s() -> None:
    opt = zermelo.solve((3.66, -1.86), 0.01, 0.1)
    assert abs(opt.time_s - 536.6) / 536.6 < 0.005
    # Pontryagin's transversality at the disc: the final heading points at the centre.
    assert opt.transversality_rad < 1e-3
    assert math.hypot(*opt.xy[-1]) == pytest.approx(0.1, abs=1e-9)
    # The optimum beats the supervisor and every nearby extremal.
    for d in (-2e-3, 2e-3):
        t, _ = zermelo.first_hit_time(opt.phi0 + d, (3.66, -1.86), 0.01, 0.1)
        assert t > opt.time_s


def test_closed_form_extremal_matches_integrating_the_costate_ode() -> None:
    """RK4 on Eq. 3 plus the costate (dp_x = 0, dp_y = C p_x), heading from the costate."""
    c, phi0 = 0.01, 1.9
    x, y = 3.66, -1.86
    px, py = -math.cos(phi0), -math.sin(phi0)  # (cos phi, sin phi) = -p / |p|

    def f(state: np.ndarray) -> np.ndarray:
        x_, y_, px_, py_ = state
        phi = math.atan2(-py_, -px_)
        return np.array([c * (math.cos(phi) - y_), c * math.sin(phi), 0.0, c * px_])

    z = np.array([x, y, px, py])
    dt = 0.5
    for _ in range(800):  # 400 s
        k1 = f(z)
        k2 = f(z + dt / 2 * k1)
        k3 = f(z + dt / 2 * k2)
        k4 = f(z + dt * k3)
        z = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    xe, ye, phie = zermelo.state_at(400.0, phi0, (x, y), c)
    assert xe == pytest.approx(z[0], abs=1e-8)
    assert ye == pytest.approx(z[1], abs=1e-8)
    assert math.remainder(phie - math.atan2(-z[3], -z[2]), 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_zermelo_rejects_a_start_left_of_the_goal() -> None:
    with pytest.raises(ConfigError, match="start"):
        zermelo.solve((-1.0, 0.0), 0.01, 0.1)


# ----------------------------------------------------- kernel == reference
def test_kernel_tile_indices_equal_the_tile_coder() -> None:
    cfg = ship.ShipConfig()
    x0, x1, y0, y1 = cfg.region
    tiles = TileCoder([x0, y0], [x1, y1], [0.5, 0.5], n_tilings=25)
    low, high, widths = np.array([x0, y0]), np.array([x1, y1]), np.array([0.5, 0.5])
    n_dim = tiles.tiles_per_dim.astype(np.int64)
    offsets = np.arange(25, dtype=np.int64) / 25
    rng = np.random.default_rng(3)
    pts = np.vstack([rng.uniform([-4, -5], [12, 5], (500, 2)), [[x0, y0], [x1, y1], [0.5, 0.02], [3.0, 1.0]]])
    out = np.empty(25, dtype=np.int64)
    for p in pts:
        ship_kernel._active(p[0], p[1], low, high, widths, n_dim, offsets, out)
        np.testing.assert_array_equal(out, tiles.active(p))


@pytest.mark.parametrize("case", list(ship.CASES))
def test_kernel_is_bit_identical_to_the_per_step_reference(case: str) -> None:
    """TileCoder + SupervisedActorCritic + gain, one Python step at a time, equals the kernel."""
    cfg = ship.ShipConfig(n_seed_trials=12)
    ref = ship.run_reference(cfg, case, 1, 25, 11)
    ker = ship.run_case(cfg, case, 1, 25, 11)
    for field in _FIELDS:
        np.testing.assert_array_equal(getattr(ker, field), getattr(ref, field), err_msg=field)
    assert ker.n_seed == ref.n_seed == (12 if case == "two_phase" else 0)
    assert int(ref.decisions.sum()) > 200


def test_kernel_equals_reference_with_exact_traces_and_eq2() -> None:
    cfg = ship.ShipConfig(learner=replace(ship.SHIP_LEARNER, trace_cutoff=0.0, td_scale=0.1))
    ref = ship.run_reference(cfg, "eq2", 0, 15, 2)
    ker = ship.run_case(cfg, "eq2", 0, 15, 2)
    for field in _FIELDS:
        np.testing.assert_array_equal(getattr(ker, field), getattr(ref, field), err_msg=field)


# ----------------------------------------------------------- task details
def test_failure_accounting_return_equals_minus_cap() -> None:
    cfg = ship.ShipConfig()
    res = ship.run_case(cfg, "rl_alone", 0, 20, 0)
    failed = ~res.success
    assert failed.any()
    np.testing.assert_array_equal(res.time_s[failed], cfg.max_time_s)
    np.testing.assert_array_equal(res.returns[failed], -cfg.max_time_s)
    ok = ship.run_case(cfg, "sac", 0, 5, 0)
    assert ok.success.all()
    np.testing.assert_array_equal(ok.returns, -ok.time_s)  # -1 per second
    assert ok.time_s[0] == 1111.0  # trial 1: k = 0 everywhere, the supervisor drives


def test_rl_alone_first_trial_drifts_out_to_the_right() -> None:
    res = ship.run_case(ship.ShipConfig(), "rl_alone", 0, 1, 0)
    assert not res.success[0]
    assert res.path[-1, 0] > 10.0  # the current beats a ship steering left (actor init pi)


def test_seed_trial_starts_are_in_the_seed_region_and_outside_the_goal() -> None:
    cfg = ship.ShipConfig()
    _, start_rng = ship._streams(0, 0)
    starts = ship._starts(cfg, ship.CASES["two_phase"], 5, start_rng)
    seeds = starts[: cfg.n_seed_trials]
    assert seeds.shape == (1000, 2)
    assert (seeds[:, 0] >= 0).all() and (seeds[:, 0] <= 6).all()
    assert (np.abs(seeds[:, 1]) <= 2).all()
    assert (np.hypot(seeds[:, 0], seeds[:, 1]) > 0.1).all()
    np.testing.assert_array_equal(starts[cfg.n_seed_trials :], [[3.66, -1.86]] * 5)


def test_results_do_not_depend_on_the_thread_count() -> None:
    cfg = ship.ShipConfig(n_seed_trials=30)
    a = ship.run_experiment(cfg, ["sac", "two_phase"], 3, 20, 5, workers=1)
    b = ship.run_experiment(cfg, ["sac", "two_phase"], 3, 20, 5, workers=2)
    assert json.dumps(ship_report.results_dict(a)) == json.dumps(ship_report.results_dict(b))
    c = ship.run_experiment(cfg, ["sac"], 3, 20, 6, workers=2)
    assert ship_report.results_dict(c)["cases"]["sac"] != ship_report.results_dict(a)["cases"]["sac"]


def test_eq2_ascends_the_error_surface_early() -> None:
    """Section 2: with a poor critic (V = -1000, delta < 0) Eq. 2 pushes the actor away from a_S."""
    cfg = ship.ShipConfig()
    sac = np.array([ship.run_case(cfg, "sac", r, 30, 0).time_s for r in range(3)])
    eq2 = np.array([ship.run_case(cfg, "eq2", r, 30, 0).time_s for r in range(3)])
    assert sac[:, 0].tolist() == eq2[:, 0].tolist() == [1111.0] * 3  # same first trial
    assert eq2[:, 10:30].mean() > sac[:, 10:30].mean() + 200.0
    # The supervised error itself: Eq. 1 shrinks it, Eq. 2 makes it grow.
    e1 = ship.supervisory_error_deg(cfg, "sac", 10, 2, 0)
    e2 = ship.supervisory_error_deg(cfg, "eq2", 10, 2, 0)
    assert e1 < 5.0 < 30.0 < e2


def test_parse_cases_validates() -> None:
    assert ship.parse_cases("sac, eq2") == ["sac", "eq2"]
    for bad in ("", "sac,foo", "sac,sac"):
        with pytest.raises(ConfigError, match="valid cases: sac, two_phase, rl_alone, eq2"):
            ship.parse_cases(bad)


def test_config_validation_names_the_value() -> None:
    with pytest.raises(ConfigError, match="region"):
        ship.ShipConfig(region=(0.0, 10.0, -3.0, 3.0))
    with pytest.raises(ConfigError, match="unknown case 'bogus'"):
        ship.run_case(ship.ShipConfig(), "bogus", 0, 3, 0)
    with pytest.raises(ConfigError, match="td_anneal is not supported"):  # the kernel would ignore it
        ship.ShipConfig(learner=replace(ship.SHIP_LEARNER, td_anneal=(10, 20, 0.5)))


# ------------------------------------------------------------------- CLI
def _run_cli(out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "teleop.cli", "ship", "--runs", "2", "--trials", "30", "--seed", "4",
           "--out", str(out), *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


def test_cli_same_seed_same_results_json_bit_for_bit(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    ra, rb = _run_cli(a), _run_cli(b)
    assert ra.returncode == 0, ra.stderr
    assert rb.returncode == 0, rb.stderr
    assert (a / "results.json").read_bytes() == (b / "results.json").read_bytes()
    assert (a / "fig3.png").stat().st_size > 10_000
    d = json.loads((a / "results.json").read_text())
    assert d["supervisor_time_s"] == 1111.0
    assert abs(d["optimal_time_s"] - 536.6) / 536.6 < 0.005
    assert len(d["interpretations"]) >= 10
    assert d["parameters"]["learner"]["td_scale"] == 0.04 and d["parameters"]["learner"]["lam"] == 0.7
    assert set(d["cases"]) == {"sac", "two_phase", "rl_alone", "eq2"}
    for name, e in d["cases"].items():
        assert np.shape(e["time_to_goal_s"]) == (2, 30)
        assert np.shape(e["success"]) == (2, 30)
        assert len(e["cumulative_reward"]) == 2
    tp = d["cases"]["two_phase"]
    assert np.shape(tp["seed_time_to_goal_s"]) == (2, 1000)
    # Cumulative reward includes the seed trials: every failure returns -cap, a success -time.
    np.testing.assert_allclose(
        tp["cumulative_reward"],
        -(np.sum(tp["seed_time_to_goal_s"], axis=1) + np.sum(tp["time_to_goal_s"], axis=1)),
    )
    other = _run_cli(tmp_path / "c", "--seed", "5")
    assert (tmp_path / "c" / "results.json").read_bytes() != (a / "results.json").read_bytes(), other.stderr


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--cases", "sac,nope"], "valid cases: sac, two_phase, rl_alone, eq2"),
        (["--runs", "0"], "--runs"),
        (["--trials", "-3"], "--trials"),
        (["--seed", "-1"], "--seed"),
        (["--td-scale", "inf"], "--td-scale"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(
    argv: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["ship", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err


def test_cli_unwritable_out_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["ship", "--out", str(blocker / "sub"), "--runs", "1", "--trials", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--out" in err


_LEARNER = ship.SHIP_LEARNER


@pytest.mark.parametrize("make", [
    lambda: replace(_LEARNER, td_scale=float("nan")), lambda: replace(_LEARNER, alpha=float("nan")),
    lambda: replace(_LEARNER, sigma=(float("nan"),)), lambda: HistogramConfig(k_max=float("nan")),
    lambda: ship.ShipConfig(n_tilings=2.5), lambda: ship.ShipConfig(decision_steps=2.5),
    lambda: ship.ShipConfig(max_time_s=float("inf")), lambda: ship.ShipConfig(region=(0, 1)),
    lambda: ship.ShipConfig(seed_region=(0, 0.05, 0, 0.05)), lambda: ship.ShipConfig(tile_width=1e-4),
    lambda: ship.ShipConfig(start=(-5, 0)), lambda: HistogramConfig(k_max=5), lambda: HistogramConfig(decay=2),
    lambda: replace(_LEARNER, alpha=-1), lambda: replace(_LEARNER, td_scale=-1),
    lambda: replace(_LEARNER, trace_cutoff=float("nan")), lambda: ship.ShipConfig(learner=LearnerConfig(sigma=(1, 2))),
])
def test_ship_config_refuses_what_the_compiled_kernel_cannot_run(make) -> None:
    # A NaN reached the kernel and crashed the process; 2.5 tilings wrote out of bounds;
    # a seed region inside the goal redrew starts forever; tiny tiles asked for 1.3 TiB.
    with pytest.raises(ConfigError):
        make()


@pytest.mark.parametrize("case", ["sac_trust", "trust_only"])
def test_kernel_equals_reference_when_trust_falls(case: str) -> None:
    """A cap just above the supervisor's 1111 s: some trials fail, so trust falls as well as rises."""
    cfg = ship.ShipConfig(max_time_s=1125.0)
    ref = ship.run_reference(cfg, case, 0, 30, 4)
    ker = ship.run_case(cfg, case, 0, 30, 4)
    assert 0 < int(ref.success.sum()) < 30
    for field in _FIELDS:
        np.testing.assert_array_equal(getattr(ker, field), getattr(ref, field), err_msg=field)


def test_trust_case_starts_with_the_supervisor_and_its_fall_acts_only_after_a_failure() -> None:
    cfg = ship.ShipConfig()
    trust = ship.run_case(cfg, "sac_trust", 0, 80, 0)
    no_fall = ship.run_case(cfg, "trust_no_fall", 0, 80, 0)
    assert trust.time_s[0] == 1111.0  # trial 1 is the supervisor's
    assert trust.success.mean() >= 0.95
    first_failure = int(np.argmin(trust.success))
    assert not trust.success[first_failure]
    # The ablation is the same run up to and including the first failure; the fall changes what follows.
    np.testing.assert_array_equal(trust.time_s[: first_failure + 1], no_fall.time_s[: first_failure + 1])
    assert not np.array_equal(trust.time_s, no_fall.time_s)


def test_the_recipe_is_within_ten_percent_of_the_optimum_and_beats_both_baselines() -> None:
    """#17's ship targets, 10 runs of 1000 trials (seed 0, as ``teleop ship``): the last 100 trials
    within 10 % of the optimum, trial 1 the supervisor's, success >= 99 %, and a cumulative reward
    better than the paper's scheduler's and two-phase's (seed trials included)."""
    cfg = ship.ShipConfig()
    res = ship.run_experiment(cfg, ["sac", "two_phase", "sac_recipe"], 10, 1000, 0)
    recipe = res.cases["sac_recipe"]
    last = np.mean([r.time_s[-100:].mean() for r in recipe])
    assert last <= 1.1 * res.optimal.time_s  # 572 s against 590 s
    assert all(r.time_s[0] == res.supervisor_time_s == 1111.0 for r in recipe)
    assert np.mean([r.success.mean() for r in recipe]) >= 0.99

    def cumulative(name: str) -> float:
        return float(np.mean([r.returns.sum() for r in res.cases[name]]))

    assert cumulative("sac_recipe") > cumulative("sac") > cumulative("two_phase")
    # The held exploration is part of it: without it the same learner ends slower.
    no_hold = ship.run_experiment(cfg, ["recipe_no_hold"], 10, 1000, 0).cases["recipe_no_hold"]
    assert np.mean([r.time_s[-100:].mean() for r in no_hold]) > last + 10.0
