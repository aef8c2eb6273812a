"""The scripted supervisor: succeeds under full supervision, holds the peg at top speed, takes over anywhere."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from teleop.errors import ConfigError
from teleop.sim import ArmSim
from teleop.supervisors import PHASES, IntermittentSupervisor, ScriptedConfig, ScriptedSupervisor, Supervisor, waypoint_action
from teleop.tasks.peg import SLOTS, PegTask
from teleop.tasks.peg import peg_session


@pytest.fixture(scope="module")
def sim() -> ArmSim:
    return ArmSim()


def _trial(task: PegTask, sup: ScriptedSupervisor, obs=None, max_steps: int = 1000):
    """Runs the supervisor alone until the trial ends; returns (outcome, phases, actions, final obs)."""
    obs = obs if obs is not None else task.observe()
    phases, actions = [], []
    for _ in range(max_steps):
        a = sup.act(obs)
        phases.append(sup.phase)
        actions.append(a)
        obs, _, outcome, _ = task.step(a)
        if outcome is not None:
            return outcome, phases, np.array(actions), obs
    return None, phases, np.array(actions), obs


def test_scripted_is_a_supervisor(sim: ArmSim) -> None:
    sup = ScriptedSupervisor(PegTask(sim, "upper").geometry, sim.config)
    assert isinstance(sup, Supervisor)
    with pytest.raises(ConfigError, match="valid slots"):
        sup.reset("sideways")


@pytest.mark.parametrize("kwargs", [{"speed_fraction": 0.0}, {"speed_fraction": 1.5}, {"gain": -1.0}, {"push_speed": -0.01},
                                    {"push_speed": float("nan")}, {"push_speed": True}])
def test_bad_scripted_config(kwargs: dict) -> None:
    with pytest.raises(ConfigError):
        ScriptedConfig(**kwargs)


@pytest.mark.parametrize("slot", SLOTS)
def test_full_supervision_succeeds_first_trial_for_10_seeds(sim: ArmSim, slot: str) -> None:
    sup = ScriptedSupervisor(PegTask(sim, slot).geometry, sim.config)
    for seed in range(10):
        task = PegTask(sim, slot, rng=np.random.default_rng(seed))
        sup.reset(slot)
        outcome, phases, _, obs = _trial(task, sup)
        assert outcome == "success", f"slot {slot}, seed {seed}: {outcome} in phase {phases[-1]}"
        assert obs.time < 12.0


def test_phases_come_in_order(sim: ArmSim) -> None:
    task = PegTask(sim, "upper")
    sup = ScriptedSupervisor(task.geometry, sim.config)
    _, phases, _, _ = _trial(task, sup)
    order = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    expected = ["approach", "descend", "close", "lift", "transport", "align", "insert", "open"]
    it = iter(order)
    assert all(p in it for p in expected), order  # a subsequence, in this order
    assert set(order) <= set(PHASES)


def test_moves_axis_aligned_at_half_speed(sim: ArmSim) -> None:
    task = PegTask(sim, "lower")
    sup = ScriptedSupervisor(task.geometry, sim.config)
    _, phases, actions, _ = _trial(task, sup)
    speeds = np.hypot(actions[:, 0], actions[:, 1])
    assert speeds.max() <= 0.5 * sim.config.max_speed + 1e-12
    assert speeds.max() == pytest.approx(0.5 * sim.config.max_speed)
    for phase, a in zip(phases, actions):
        if phase in ("approach", "lift", "transport", "align"):
            assert a[0] == 0.0 or a[1] == 0.0, (phase, a)


def test_top_speed_transport_never_drops_the_peg(sim: ArmSim) -> None:
    fast = ScriptedConfig(speed_fraction=1.0)
    outcomes = []
    for seed in range(20):
        slot = SLOTS[seed % 3]
        task = PegTask(sim, slot, rng=np.random.default_rng(100 + seed))
        sup = ScriptedSupervisor(task.geometry, sim.config, fast)
        outcome, _, actions, _ = _trial(task, sup)
        outcomes.append(outcome)
        assert np.hypot(actions[:, 0], actions[:, 1]).max() == pytest.approx(sim.config.max_speed)
    assert "dropped" not in outcomes
    assert outcomes == ["success"] * 20


@pytest.mark.parametrize("seed", range(4))
def test_takes_over_after_the_actor_wandered(sim: ArmSim, seed: int) -> None:
    """A random 'actor' drives for a while (maybe with the peg in hand); the script then finishes."""
    rng = np.random.default_rng(seed)
    slot = SLOTS[seed % 3]
    task = PegTask(sim, slot, rng=rng)
    sup = ScriptedSupervisor(task.geometry, sim.config)
    obs = task.observe()
    if seed % 2:  # grasp and lift first, so the actor wanders with the peg
        while not (obs.held and sup.phase == "transport"):
            obs, _, _, _ = task.step(sup.act(obs))
    grip = 1.0 if obs.held else 0.0
    v = rng.uniform(-0.15, 0.15, size=2)
    for _ in range(30):
        if rng.uniform() < 0.2:
            v = rng.uniform(-0.15, 0.15, size=2)
        obs, _, outcome, _ = task.step(np.array([v[0], v[1], grip]))
        assert outcome is None, "the test's actor ended the trial itself; pick another seed"
    outcome, phases, _, _ = _trial(task, sup, obs)
    assert outcome == "success", f"{outcome} in phase {phases[-1]}"


def test_waypoint_action_is_a_pure_function_of_the_observation(sim: ArmSim) -> None:
    task = PegTask(sim, "middle")
    obs = task.observe()
    a1 = waypoint_action(obs, task.geometry, sim.config)
    a2 = waypoint_action(obs, task.geometry, sim.config)
    assert a1[0] == a2[0] == "approach"
    np.testing.assert_array_equal(a1[1], a2[1])
    phase, action = waypoint_action(obs, task.geometry, sim.config, slot="upper")
    assert action.shape == (3,) and phase == "approach"


def test_puts_back_and_regrasps_a_peg_that_slipped_in_the_hand(sim: ArmSim) -> None:
    """Ramming the board between two slots pushes the peg back through the pads."""
    task = PegTask(sim, "middle")
    sup = ScriptedSupervisor(task.geometry, sim.config)
    obs = task.observe()
    while not (obs.held and sup.phase == "transport"):
        obs, _, _, _ = task.step(sup.act(obs))
    for _ in range(60):  # up to z = 0.36 m (solid board), then at full speed into it
        dz = 0.36 - obs.gripper_xz[1]
        obs, _, outcome, _ = task.step(np.array([0.25 if abs(dz) < 0.01 else 0.0, 4.0 * dz, 1.0]))
        assert outcome is None
    slip = obs.gripper_xz[0] - obs.peg_pos[0]
    assert obs.held and slip > 2 * sup.config.max_slip
    outcome, phases, _, _ = _trial(task, sup, obs)
    assert outcome == "success" and "place" in phases


def test_pushes_the_peg_home_at_a_pace_and_lets_go(sim: ArmSim) -> None:
    """Inside the slot the push never falls below push_speed until the fingers open.

    A proportional approach eases in towards zero speed, and an actor whose tiles blur the
    last centimetres came to rest there with the fingers still shut (docs/scheduler.md)."""
    for slot in SLOTS:
        task = PegTask(sim, slot)
        sup = ScriptedSupervisor(task.geometry, sim.config)
        _, phases, actions, _ = _trial(task, sup)
        pushes = [a[0] for p, a in zip(phases, actions) if p == "insert"]
        assert pushes and min(pushes) >= sup.config.push_speed > 0, (slot, min(pushes))
        eased = ScriptedSupervisor(task.geometry, sim.config, ScriptedConfig(push_speed=0.0))
        _, phases, actions, _ = _trial(PegTask(sim, slot), eased)
        assert min(a[0] for p, a in zip(phases, actions) if p == "insert") < 0.02  # what it replaces


def test_puts_a_slipped_peg_back_alone_and_unlearnt(sim: ArmSim) -> None:
    """While putting back it caps k at 0 and pauses learning, and resumes both after it."""
    task = PegTask(sim, "middle")
    sup = ScriptedSupervisor(task.geometry, sim.config)
    settings = SimpleNamespace(learning=True)
    sup.bind(SimpleNamespace(task=task, settings=settings))  # what it reads of a session
    obs = task.observe()
    while not (obs.held and sup.phase == "transport"):
        assert sup.settings_change() is None
        obs, _, _, _ = task.step(sup.act(obs))
        assert sup.k_limit is None
    for _ in range(60):  # ram the board between two slots, as above: the peg slips
        dz = 0.36 - obs.gripper_xz[1]
        obs, _, _, _ = task.step(np.array([0.25 if abs(dz) < 0.01 else 0.0, 4.0 * dz, 1.0]))
    changes, placed = [], 0
    for _ in range(1000):
        change = sup.settings_change()  # asked before the step, as the session does
        if change:
            settings.learning = change["learning"]
        a = sup.act(obs)
        assert sup.k_limit == (0.0 if sup.phase == "place" else None), sup.phase
        assert settings.learning == (sup.phase != "place"), sup.phase  # the same step, no lag
        placed += sup.phase == "place"
        if change:
            changes.append(change["learning"])
        obs, _, outcome, _ = task.step(a)
        if outcome is not None:
            break
    assert outcome == "success" and placed > 10
    assert changes[:2] == [False, True] and len(changes) % 2 == 0
    blended = ScriptedSupervisor(task.geometry, sim.config, ScriptedConfig(hands_off_place=False))
    blended.bind(SimpleNamespace(task=task, settings=settings))
    assert blended.settings_change() is None and blended.k_limit is None


@pytest.mark.parametrize("kwargs", [{"stall_steps": -5}, {"stall_steps": 2.5}, {"stall_distance": "x"},
                                    {"stall_distance": -1.0}, {"hold_steps": 0}, {"slot_reach": float("nan")}])
def test_intermittent_supervisor_refuses_bad_settings(kwargs) -> None:
    from teleop.session import SessionConfig

    s = peg_session(SessionConfig())
    with pytest.raises(ConfigError, match="intermittent supervisor"):
        IntermittentSupervisor(ScriptedSupervisor(s.task.geometry, s.task.sim.config), **kwargs)


def test_backs_off_a_misaligned_peg_and_aligns_it_on_the_way(sim: ArmSim) -> None:
    """Inside the stand-off, a tip too low for the opening is pulled back *and* raised.

    An actor that cuts the corner to the upper slot arrives low; a retreat along x alone
    taught it nothing about the height, and blended with the actor's push it cancelled out
    in front of the board (docs/scheduler.md, part 3).
    """
    task = PegTask(sim, "upper")
    sup = ScriptedSupervisor(task.geometry, sim.config)
    geo, cfg = task.geometry, sup.config
    obs = task.observe()
    while not (obs.held and sup.phase == "transport"):
        obs, _, _, _ = task.step(sup.act(obs))
    low = geo.slot_z["upper"] - 0.004  # 4 mm low: outside the opening's hysteresis band
    for _ in range(400):  # up to that height, then forward into the stand-off
        dz = low - obs.peg_tip[2]
        inside = geo.depth(obs.peg_tip[0]) > -cfg.standoff + 2 * cfg.tolerance
        if inside and abs(dz) < 0.0005:
            break
        obs, _, outcome, _ = task.step(np.array([0.0 if inside or abs(dz) > 0.0005 else 0.1, 8.0 * dz, 1.0]))
        assert outcome is None
    assert inside and geo.depth(obs.peg_tip[0]) < 0
    phase, action = waypoint_action(obs, geo, sim.config, cfg)
    assert phase == "retract" and action[0] < 0 and action[1] > 0, (phase, action)
    outcome, phases, _, _ = _trial(task, sup, obs)
    assert outcome == "success"
