"""ArmSim: loading errors, timing checks, the Cartesian controller, the predictor, instability."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from teleop.errors import ConfigError, ModelError
from teleop.paths import scene_path
from teleop.sim import ArmSim, SimConfig, StepInfo, _clip, limit_velocity, predict


@pytest.fixture(scope="module")
def sim() -> ArmSim:
    return ArmSim()


# -- loading and configuration -----------------------------------------------------------


def test_missing_model_is_one_line_model_error(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="not found") as exc:
        ArmSim(tmp_path / "nope.xml")
    assert "\n" not in str(exc.value) and "nope.xml" in str(exc.value)


def test_unparseable_model_is_one_line_model_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body><geom type='sphere'</body></mujoco>")
    with pytest.raises(ModelError, match="cannot load model") as exc:
        ArmSim(bad)
    assert "\n" not in str(exc.value) and "bad.xml" in str(exc.value)


def test_model_without_the_arm_names_what_is_missing(tmp_path: Path) -> None:
    other = tmp_path / "ball.xml"
    other.write_text("<mujoco><worldbody><body name='ball'><freejoint/><geom size='.1'/></body></worldbody></mujoco>")
    with pytest.raises(ModelError, match="no site 'gripper'"):
        ArmSim(other)


def test_control_dt_must_be_a_multiple_of_the_timestep() -> None:
    with pytest.raises(ConfigError) as exc:
        ArmSim(config=SimConfig(control_dt=0.051))
    assert "0.051" in str(exc.value) and "0.002" in str(exc.value)
    with pytest.raises(ConfigError, match="0.003"):
        ArmSim(config=SimConfig(physics_dt=0.003))
    assert ArmSim(config=SimConfig(control_dt=0.04, physics_dt=0.001)).n_substeps == 40


@pytest.mark.parametrize(
    "kwargs",
    [{"control_dt": 0.0}, {"max_speed": -1.0}, {"workspace": (0.5, 0.1, 0.1, 0.5)}, {"physics_dt": float("nan")}],
)
def test_bad_sim_config_is_config_error(kwargs: dict) -> None:
    with pytest.raises(ConfigError):
        SimConfig(**kwargs)


def test_default_timing_is_50_ms_over_2_ms(sim: ArmSim) -> None:
    assert sim.model.opt.timestep == pytest.approx(0.002)
    assert sim.n_substeps == 25
    sim.reset()
    sim.step(np.zeros(3))
    assert sim.time == pytest.approx(0.05)


# -- velocity limits ----------------------------------------------------------------------


def test_limit_velocity_caps_speed_keeps_direction() -> None:
    cfg = SimConfig(max_speed=0.2)
    vx, vz = limit_velocity(0.3, 0.3, 3.0, 4.0, cfg)
    assert np.hypot(vx, vz) == pytest.approx(0.2)
    assert vx / vz == pytest.approx(0.75)
    assert limit_velocity(0.3, 0.3, float("nan"), 0.1, cfg) == (0.0, 0.0)


def test_limit_velocity_stops_at_the_workspace_edge() -> None:
    cfg = SimConfig()
    x1 = cfg.workspace[1]
    vx, _ = limit_velocity(x1 - 0.001, 0.3, 0.25, 0.0, cfg)
    assert (x1 - 0.001) + vx * cfg.control_dt == pytest.approx(x1)
    vx, _ = limit_velocity(x1 + 0.05, 0.3, 0.25, 0.0, cfg)  # outside: pulled back in
    assert vx == pytest.approx(-cfg.max_speed)


# -- the controller -----------------------------------------------------------------------


def test_jacobian_rows_match_finite_differences(sim: ArmSim) -> None:
    """The planar rows of mj_jacSite the controller uses are d(x, z, pitch)/dq."""
    sim.reset()
    m, d = sim.model, sim.data
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jacp, jacr, sim._site)
    jac = np.stack([jacp[0, sim._arm_dof], jacp[2, sim._arm_dof], jacr[1, sim._arm_dof]])
    q0 = d.qpos.copy()
    eps = 1e-6
    for k, adr in enumerate(sim._arm_qadr):
        d.qpos[:] = q0
        d.qpos[adr] += eps
        mujoco.mj_kinematics(m, d)
        plus = np.r_[sim.gripper_xz(), sim.gripper_pitch()]
        d.qpos[adr] -= 2 * eps
        mujoco.mj_kinematics(m, d)
        minus = np.r_[sim.gripper_xz(), sim.gripper_pitch()]
        np.testing.assert_allclose((plus - minus) / (2 * eps), jac[:, k], atol=1e-5)
    sim.reset()


@pytest.mark.parametrize("v", [(0.2, 0.0), (0.0, -0.2), (-0.05, 0.1), (0.15, 0.15)])
def test_gripper_follows_commanded_velocity_level(sim: ArmSim, v: tuple[float, float]) -> None:
    sim.reset()
    start = sim.gripper_xz()
    for _ in range(20):
        assert not sim.step(np.array([v[0], v[1], 0.0])).unstable
    np.testing.assert_allclose(sim.gripper_xz() - start, np.array(v) * 1.0, atol=0.005)
    assert abs(sim.gripper_pitch()) < 0.01


def test_gripper_stays_in_workspace(sim: ArmSim) -> None:
    sim.reset()
    x0, x1, z0, z1 = sim.config.workspace
    for v in [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)]:
        for _ in range(50):
            sim.step(np.array([v[0], v[1], 0.0]))
        x, z = sim.gripper_xz()
        assert x0 - 0.005 < x < x1 + 0.005 and z0 - 0.005 < z < z1 + 0.005
    sim.reset()


def test_grip_command_opens_and_closes(sim: ArmSim) -> None:
    sim.reset()
    assert sim.finger_gap() == pytest.approx(0.05)
    for _ in range(10):
        sim.step(np.array([0.0, 0.0, 1.0]))
    assert sim.finger_gap() < 0.01  # closed on nothing
    for _ in range(10):
        sim.step(np.array([0.0, 0.0, 0.49]))
    assert sim.finger_gap() > 0.049
    sim.reset()


# -- the kinematic predictor --------------------------------------------------------------


def _toward(goal: np.ndarray, gain: float = 2.0):
    """A state-dependent test policy: proportional velocity toward ``goal``."""
    return lambda s: np.r_[gain * (goal - s[:2]), 0.0]


@pytest.mark.parametrize(
    "policy",
    [
        lambda s: np.array([0.2, -0.1, 0.0]),
        _toward(np.array([0.5, 0.3])),
        _toward(np.array([0.15, 0.55]), gain=4.0),
        lambda s: np.array([0.3 * np.sin(8 * s[1]), 0.3 * np.cos(8 * s[0]), 0.0]),
    ],
)
def test_predictor_matches_physics_within_3_cm_over_1_s(sim: ArmSim, policy) -> None:
    sim.reset()
    s0 = np.r_[sim.gripper_xz(), 0.0]
    forecast = predict(policy, s0, sim.config, horizon=20)
    actual = []
    for _ in range(20):
        s = np.r_[sim.gripper_xz(), 0.0]
        sim.step(policy(s))
        actual.append(sim.gripper_xz())
    err = np.linalg.norm(np.array(actual) - forecast, axis=1)
    assert forecast.shape == (20, 2)
    assert err.max() < 0.03, f"largest forecast error {err.max():.4f} m"


def test_predictor_is_ideal_kinematics() -> None:
    cfg = SimConfig(max_speed=0.2)
    out = predict(lambda s: np.array([1.0, 0.0, 1.0]), np.array([0.2, 0.3, 1.0]), cfg, horizon=5)
    np.testing.assert_allclose(out[:, 0], 0.2 + 0.2 * 0.05 * np.arange(1, 6))
    np.testing.assert_allclose(out[:, 1], 0.3)
    seen = []
    predict(lambda s: seen.append(s.copy()) or np.zeros(3), np.array([0.2, 0.3, 1.0]), cfg, horizon=3)
    assert all(s[2] == 1.0 for s in seen)  # held unchanged
    end = predict(lambda s: np.array([1.0, 1.0, 0.0]), np.array([0.2, 0.3, 0.0]), cfg, horizon=100)[-1]
    np.testing.assert_allclose(end, [cfg.workspace[1], cfg.workspace[3]])
    with pytest.raises(ConfigError):
        predict(lambda s: np.zeros(3), np.zeros(2), cfg)


_SPECIAL = st.sampled_from([0.0, -0.0, 1.0, -1.0, float("inf"), float("-inf"), float("nan")])


@given(x=st.floats() | _SPECIAL, lo=st.floats() | _SPECIAL, hi=st.floats() | _SPECIAL)
def test_scalar_clip_is_numpy_clip_bit_for_bit(x: float, lo: float, hi: float) -> None:
    # The controller clips its joint targets with _clip instead of np.clip on (3,) arrays.
    ref = np.clip(np.array([x, 0.0, 0.0]), np.array([lo, 0.0, 0.0]), np.array([hi, 1.0, 1.0]))
    assert np.array([_clip(x, lo, hi)]).tobytes() == ref[:1].tobytes()


# -- instability ---------------------------------------------------------------------------


@pytest.mark.parametrize("value", [float("nan"), 1e12, 1e5])
def test_injected_velocity_is_reported_unstable(
    sim: ArmSim, value: float, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warning to ./MUJOCO_LOG.TXT
    sim.reset()
    sim.data.qvel[0] = value
    info = sim.step(np.zeros(3))
    assert isinstance(info, StepInfo) and info.unstable and info.reason
    sim.reset()
    assert not sim.step(np.zeros(3)).unstable  # reset clears it


def test_action_must_have_three_entries(sim: ArmSim) -> None:
    with pytest.raises(ConfigError, match="3 numbers"):
        sim.step(np.zeros(2))
    sim.reset()
    assert not sim.step(np.array([np.nan, np.inf, np.nan])).unstable  # treated as stop, open


def test_scene_path_is_the_default(sim: ArmSim) -> None:
    assert sim.model_path == scene_path()


@pytest.mark.parametrize("kwargs", [{"ik_damping": float("nan")}, {"wrist_gain": float("nan")},
                                    {"finger_speed": 0}, {"max_qvel": -1}, {"finger_closed": float("nan")}])
def test_sim_config_refuses_values_that_break_every_trial(kwargs: dict) -> None:
    # A NaN gain reached MuJoCo as NaN controls: every trial "unstable" after one step.
    with pytest.raises(ConfigError):
        SimConfig(**kwargs)


@pytest.mark.parametrize("kwargs", [{"stand_box": (0.1,)}, {"success_depth": float("inf")}, {"lost_steps": 2.5},
                                    {"drop_height": float("nan")}])
def test_peg_config_refuses_bad_values(kwargs: dict) -> None:
    from teleop.tasks.peg import PegConfig

    with pytest.raises(ConfigError):
        PegConfig(**kwargs)
