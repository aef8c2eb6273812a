"""Who drives in the browser: the person stays in charge (issue: Figure 4 for a person).

Each test is one problem a person met in the browser, on the real session and
mouse inbox with a fake clock: a drag ignored where the learned k was high,
idle time granting autonomy, a drag carried across trials, the grip blended
into every drag, trials that ran with nobody there, and footnote 2's draw.
"""

from __future__ import annotations

import numpy as np
import pytest

from teleop.errors import ConfigError
from teleop.session import Session, SessionConfig
from teleop.supervisors import MouseSupervisor
from teleop.tasks.peg import peg_session


def browser_session(clock, **kw) -> tuple[Session, MouseSupervisor]:
    """A session set up as ``teleop serve`` sets it up, with a mouse on a fake clock."""
    kw = {"slot": "upper", "seed": 0, "k": "auto", "supervisor_min_weight": 1.0, "wait_for_start": True, **kw}
    session = peg_session(SessionConfig(**kw))
    mouse = MouseSupervisor(max_speed=session.task.sim.config.max_speed, workspace=session.task.sim.config.workspace,
                            clock=lambda: clock[0])
    session.set_supervisor(mouse)
    return session, mouse


def tick(session: Session, clock: list[float], n: int = 1):
    rec = None
    for _ in range(n):
        clock[0] += session.task.sim.config.control_dt
        rec = session.step() or rec
    return rec


def test_a_drag_takes_over_where_the_learned_k_is_high():
    """Before: with k from the histogram at 0.96 the arm moved against the drag."""
    clock = [0.0]
    session, mouse = browser_session(clock)
    session.gain.weights[:] = 1.0  # full autonomy everywhere: k(s) = 1
    assert session.status().k_learned == 1.0
    start = session.task.sim.gripper_xz().copy()
    mouse.begin_drag(1)
    mouse.set_target(start + [0.08, 0.0], client_id=1)
    rec = tick(session, clock)
    assert rec.supervisor_active and rec.k == 0.0
    np.testing.assert_array_equal(rec.a, rec.a_super)  # the person's command, whole
    for _ in range(10):
        mouse.set_target(start + [0.08, 0.0], client_id=1)
        tick(session, clock)
    assert session.task.sim.gripper_xz()[0] > start[0] + 0.05  # it went where the person said
    st = session.status()
    assert st.k == 0.0 and st.k_learned == 1.0 and st.min_weight == 1.0


def test_a_min_weight_below_one_still_keeps_the_persons_share():
    clock = [0.0]
    session, mouse = browser_session(clock, supervisor_min_weight=0.3)
    session.gain.weights[:] = 1.0
    mouse.begin_drag(1)
    mouse.set_target(session.task.sim.gripper_xz() + [0.05, 0.0], client_id=1)
    assert tick(session, clock).k == pytest.approx(0.7)
    session.set_min_weight(0.0)  # the paper's rule, chosen by hand
    mouse.set_target(session.task.sim.gripper_xz() + [0.05, 0.0], client_id=1)
    assert tick(session, clock).k == 1.0
    with pytest.raises(ConfigError):
        session.set_min_weight(1.5)


def test_idle_and_held_still_steps_earn_no_autonomy():
    """Before: timeouts with the arm parked counted as visits; k at home reached 1 untaught."""
    clock = [0.0]
    session, mouse = browser_session(clock, wait_for_start=False)
    session.set_max_time(2.0)
    session.reset_trial()
    session.run_trial()  # the reset
    for _ in range(3):  # the fresh actor drives, commanding nothing: parked at home
        assert session.run_trial().outcome == "timeout"
    assert not session.gain.weights.any()
    session.set_when_released("hold")
    session.run_trial()
    assert not session.gain.weights.any()
    # Steps somebody drove do count.
    mouse.begin_drag(1)
    for _ in range(10):
        mouse.set_target(session.task.sim.gripper_xz() + [0.0, 0.05], client_id=1)
        tick(session, clock)
    session.reset_trial()
    tick(session, clock)
    assert session.gain.weights.any()


def test_a_trial_waits_for_the_person_and_nobodys_absence_runs_none():
    """Before: trials ran and timed out while nobody was connected."""
    clock = [0.0]
    session, mouse = browser_session(clock)
    for _ in range(200):
        assert tick(session, clock) is None
    st = session.status()
    assert st.waiting and st.trial == 1 and st.t == 0.0 and session.steps == 0
    mouse.begin_drag(1)  # the person acts: the trial starts
    mouse.set_target(session.task.sim.gripper_xz() + [0.05, 0.0], client_id=1)
    assert tick(session, clock).supervisor_active and not session.status().waiting


def test_start_lets_the_actor_go_and_the_next_trial_waits_again():
    clock = [0.0]
    session, mouse = browser_session(clock)
    session.start_trial()
    rec = tick(session, clock)
    assert rec is not None and not rec.supervisor_active and rec.k == 1.0
    session.reset_trial()
    assert tick(session, clock) is None and session.status().waiting and session.status().trial == 2


def test_the_end_of_a_trial_releases_a_drag_in_progress():
    """Before: with the mouse still down the new trial read 'Supervised 75-100 %'."""
    clock = [0.0]
    session, mouse = browser_session(clock, wait_for_start=False)
    mouse.begin_drag(1)
    mouse.set_target(session.task.sim.gripper_xz() + [0.1, 0.0], client_id=1)
    assert tick(session, clock).supervisor_active
    session.reset_trial()  # e.g. the peg went in and the trial ended
    for _ in range(5):  # the same drag keeps sending targets
        mouse.set_target(session.task.sim.gripper_xz() + [0.1, 0.0], client_id=1)
        rec = tick(session, clock)
        assert rec.trial == 2 and not rec.supervisor_active
    assert session.status().supervisor_share == 0.0


def test_a_drag_carrying_the_peg_keeps_it_closed():
    """Before: a correction dropped the peg unless the person first toggled G to closed."""
    clock = [0.0]
    session, mouse = browser_session(clock, wait_for_start=False, supervisor_min_weight=1.0)
    mouse.close_grip()
    tick(session, clock, 12)  # the grip press closes the fingers
    clock[0] += 1.0
    assert session.task.sim.grip == 1.0
    mouse.begin_drag(1)
    for _ in range(10):
        mouse.set_target(session.task.sim.gripper_xz() + [0.0, 0.05], client_id=1)
        rec = tick(session, clock)
        assert rec.a[2] == 1.0
    assert session.task.sim.grip == 1.0


def test_new_learner_and_time_limit_take_effect():
    clock = [0.0]
    session, mouse = browser_session(clock, wait_for_start=False)
    session.gain.weights[:] = 0.5
    old = session.learner
    session.new_learner()
    assert session.learner is not old and not session.gain.weights.any()
    np.testing.assert_array_equal(session.learner.critic_weights, old.critic_weights * 0 + old.config.critic_init
                                  / old.critic_tiles.n_tilings)
    session.set_max_time(1.0)
    assert session.status().max_time == 30.0  # from the next trial on
    session.reset_trial()
    assert session.run_trial().outcome == "reset"
    r = session.run_trial()
    assert r.outcome == "timeout" and r.time_s == pytest.approx(1.0)
    with pytest.raises(ConfigError):
        session.set_max_time(float("nan"))


def test_footnote_2_draws_k_as_a_probability():
    clock = [0.0]
    session, mouse = browser_session(clock, wait_for_start=False, supervisor_min_weight=0.0, k=0.5,
                                     stochastic_k=True)
    ks = []
    mouse.begin_drag(1)
    for _ in range(60):
        mouse.set_target(session.task.sim.gripper_xz() + [0.02, 0.0], client_id=1)
        ks.append(tick(session, clock).k)
    assert set(ks) == {0.0, 1.0} and 10 < sum(ks) < 50
    session.set_stochastic_k(False)
    mouse.set_target(session.task.sim.gripper_xz() + [0.02, 0.0], client_id=1)
    assert tick(session, clock).k == 0.5


def test_a_target_chosen_while_the_trial_waits_is_that_trials():
    clock = [0.0]
    session, mouse = browser_session(clock)
    session.set_slot("lower")
    assert session.status().slot == "lower" and session.status().waiting
    session.start_trial()
    assert tick(session, clock).trial == 1 and session.task.slot == "lower"
    session.set_slot("middle")  # mid-trial: from the next one on
    assert session.task.slot == "lower"


def test_a_drag_takes_over_where_the_trust_gain_says_k_is_one():
    """The browser's rule holds for the trust gain too: a drag drives, k = 0."""
    from dataclasses import replace

    from teleop.gain import TrustConfig, TrustGain
    from teleop.tasks.peg import PegSetup

    clock = [0.0]
    session = peg_session(SessionConfig(slot="upper", seed=0, k="auto", supervisor_min_weight=1.0,
                                        wait_for_start=False), replace(PegSetup(), trust=TrustConfig()))
    mouse = MouseSupervisor(max_speed=session.task.sim.config.max_speed, workspace=session.task.sim.config.workspace,
                            clock=lambda: clock[0])
    session.set_supervisor(mouse)
    assert isinstance(session.gain, TrustGain)
    session.gain.trust = 1.0
    assert session.status().k_learned == 1.0
    start = session.task.sim.gripper_xz().copy()
    mouse.begin_drag(1)
    for _ in range(11):
        mouse.set_target(start + [0.08, 0.0], client_id=1)
        rec = tick(session, clock)
        assert rec.supervisor_active and rec.k == 0.0 and rec.k_schedule == 1.0
        np.testing.assert_array_equal(rec.a, rec.a_super)
    assert session.task.sim.gripper_xz()[0] > start[0] + 0.05
