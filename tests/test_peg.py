"""The peg task: observation, reward, every outcome, determinism, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from teleop.errors import ConfigError
from teleop.sim import ArmSim
from teleop.supervisors import ScriptedSupervisor
from teleop.tasks.peg import OUTCOMES, SLOTS, Observation, PegConfig, PegTask


@pytest.fixture(scope="module")
def sim() -> ArmSim:
    return ArmSim()


def _run(task: PegTask, policy, max_steps: int = 1000) -> tuple[str | None, list[Observation]]:
    obs = task.observe()
    seen = [obs]
    cap = round(task.config.max_time / task.sim.config.control_dt)
    for step in range(1, max_steps + 1):
        obs, reward, outcome, terminal = task.step(policy(obs))
        # -1 a step; a failure is charged the rest of the time limit too (every failed
        # trial returns -cap); a timeout is not terminal: the critic bootstraps.
        charge = max(cap - step, 0) if outcome in ("dropped", "wrong_slot", "unstable") else 0
        assert reward == -1.0 - charge and terminal == (outcome not in (None, "timeout"))
        seen.append(obs)
        if outcome is not None:
            return outcome, seen
    return None, seen


def test_unknown_slot_is_config_error_listing_the_slots(sim: ArmSim) -> None:
    with pytest.raises(ConfigError) as exc:
        PegTask(sim, "top")
    assert "'top'" in str(exc.value)
    assert all(name in str(exc.value) for name in SLOTS)
    task = PegTask(sim, "upper")
    with pytest.raises(ConfigError, match="upper, middle, lower"):
        task.reset(target="bottom")


def test_bad_task_config_is_config_error() -> None:
    with pytest.raises(ConfigError):
        PegConfig(max_time=0)
    with pytest.raises(ConfigError):
        PegConfig(peg_jitter=0.5)


def test_geometry_is_read_from_the_model(sim: ArmSim) -> None:
    geo = PegTask(sim, "middle").geometry
    assert geo.slot_z == pytest.approx({"upper": 0.42, "middle": 0.30, "lower": 0.18})
    assert all(h == pytest.approx(0.013) for h in geo.slot_half_height.values())
    assert geo.wall_x == pytest.approx(0.60) and geo.wall_depth == pytest.approx(0.04)
    assert geo.peg_half_length == pytest.approx(0.06) and geo.peg_half_width == pytest.approx(0.01)
    assert geo.rest == pytest.approx((0.30, 0.0, 0.20))
    assert geo.slot_at(0.305) == "middle" and geo.slot_at(0.36) is None


def test_reset_observation(sim: ArmSim) -> None:
    task = PegTask(sim, "lower")
    obs = task.reset()
    assert obs.s.shape == (3,) and obs.gripper_xz.shape == (2,)
    np.testing.assert_allclose(obs.s, [0.20, 0.42, 0.0], atol=1e-3)
    assert obs.held is False and obs.time == 0.0 and obs.step == 0 and obs.slot == "lower"
    np.testing.assert_allclose(obs.peg_pos, task.geometry.rest, atol=1e-9)
    np.testing.assert_allclose(obs.peg_tip, [0.36, 0.0, 0.20], atol=1e-6)
    assert obs.finger_gap == pytest.approx(0.05)


def test_seed_jitters_only_the_peg_start_x(sim: ArmSim) -> None:
    starts = []
    for seed in range(5):
        task = PegTask(sim, "middle", rng=np.random.default_rng(seed))
        obs = task.reset()
        starts.append(obs.peg_pos.copy())
        np.testing.assert_allclose(obs.gripper_xz, [0.20, 0.42], atol=1e-3)
    starts = np.array(starts)
    assert np.all(np.abs(starts[:, 0] - 0.30) <= 0.002) and np.ptp(starts[:, 0]) > 0
    np.testing.assert_allclose(starts[:, 1:], [[0.0, 0.20]] * 5)
    again = PegTask(sim, "middle", rng=np.random.default_rng(3)).reset().peg_pos
    np.testing.assert_array_equal(again, starts[3])


def test_timeout(sim: ArmSim) -> None:
    task = PegTask(sim, "middle", PegConfig(max_time=0.5))
    outcome, seen = _run(task, lambda obs: np.zeros(3))
    assert outcome == "timeout" and len(seen) - 1 == 10


def test_success_needs_release_by_default(sim: ArmSim) -> None:
    task = PegTask(sim, "middle")
    sup = ScriptedSupervisor(task.geometry, sim.config)
    outcome, seen = _run(task, sup.act)
    assert outcome == "success"
    last = seen[-1]
    assert not last.held and last.peg_tip[0] - task.geometry.wall_x >= task.config.success_depth
    assert seen[-2].held  # it was carried all the way in


def test_success_on_insertion_without_release(sim: ArmSim) -> None:
    task = PegTask(sim, "middle", PegConfig(require_release=False))
    sup = ScriptedSupervisor(task.geometry, sim.config)
    outcome, seen = _run(task, sup.act)
    assert outcome == "success" and seen[-1].held


@pytest.mark.parametrize(("target", "aim"), [("middle", "upper"), ("upper", "lower")])
def test_wrong_slot(sim: ArmSim, target: str, aim: str) -> None:
    task = PegTask(sim, target)
    sup = ScriptedSupervisor(task.geometry, sim.config)
    sup.reset(aim)
    outcome, seen = _run(task, sup.act)
    assert outcome == "wrong_slot"
    assert task.geometry.slot_at(float(seen[-1].peg_tip[2])) == aim


def test_dropped_when_released_in_the_air(sim: ArmSim) -> None:
    task = PegTask(sim, "upper")
    sup = ScriptedSupervisor(task.geometry, sim.config)

    def carry_then_let_go(obs: Observation) -> np.ndarray:
        a = sup.act(obs)
        if sup.phase == "transport" and obs.gripper_xz[0] > 0.45:  # clear of the stand
            return np.array([0.0, 0.0, 0.0])
        return a

    outcome, seen = _run(task, carry_then_let_go)
    assert outcome == "dropped"
    assert any(o.held for o in seen) and not seen[-1].held


def test_dropped_when_knocked_off_the_stand(sim: ArmSim) -> None:
    """Sweeping the closed gripper through the peg throws it off its stand."""
    task = PegTask(sim, "upper")

    def sweep(obs: Observation) -> np.ndarray:
        if obs.step < 22:
            return np.array([0.0, -0.2, 1.0])  # down to the peg's height, behind it
        return np.array([0.25, 0.0, 1.0])

    outcome, _ = _run(task, sweep, max_steps=200)
    assert outcome == "dropped"


def test_unstable_physics_ends_the_trial_and_resets(
    sim: ArmSim, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warning to ./MUJOCO_LOG.TXT
    task = PegTask(sim, "middle")
    for _ in range(5):
        task.step(np.array([0.1, 0.0, 0.0]))
    sim.data.qvel[-1] = np.nan
    obs, reward, outcome, _ = task.step(np.zeros(3))
    assert outcome == "unstable" and reward == -1.0 - (600 - 6) and task.unstable_reason
    assert obs.time == 0.0
    np.testing.assert_allclose(obs.peg_pos, task.geometry.rest, atol=1e-9)
    obs, _, outcome, _ = task.step(np.zeros(3))
    assert outcome is None and np.all(np.isfinite(obs.s))


def test_held_is_physical(sim: ArmSim) -> None:
    """Closing the fingers in the air is not holding; closing on the peg is."""
    task = PegTask(sim, "middle")
    _, seen = _run(task, lambda obs: np.array([0.0, 0.0, 1.0]), max_steps=10)
    assert not any(o.held for o in seen)
    task.reset()
    sup = ScriptedSupervisor(task.geometry, sim.config)
    _, seen = _run(task, lambda obs: sup.act(obs) if sup.phase != "lift" else np.zeros(3), max_steps=400)
    assert any(o.held for o in seen) and any(o.s[2] == 1.0 for o in seen)


def test_same_seed_same_trajectory_bit_for_bit() -> None:
    def trajectory(seed: int) -> np.ndarray:
        sim = ArmSim()
        task = PegTask(sim, "lower", rng=np.random.default_rng(seed))
        sup = ScriptedSupervisor(task.geometry, sim.config)
        obs = task.reset()
        qpos = [sim.data.qpos.copy()]
        for _ in range(300):
            obs, _, outcome, _ = task.step(sup.act(obs))
            qpos.append(sim.data.qpos.copy())
            if outcome:
                break
        return np.array(qpos)

    a, b = trajectory(7), trajectory(7)
    sim = ArmSim()  # one world, trial after trial: a reset forgets everything
    task = PegTask(sim, "upper")
    runs = []
    for _ in range(2):
        obs = task.reset()
        qpos = []
        for _ in range(60):
            obs, _, _, _ = task.step(np.array([0.1, -0.2, 1.0]))
            qpos.append(sim.data.qpos.copy())
        runs.append(np.array(qpos))
    assert np.array_equal(runs[0], runs[1])
    assert a.shape == b.shape and a.shape[0] > 100
    assert np.array_equal(a, b)
    assert not np.array_equal(a[: len(trajectory(8))], trajectory(8)[: len(a)])


def test_outcomes_are_documented() -> None:
    assert OUTCOMES == ("success", "wrong_slot", "dropped", "timeout", "unstable")
