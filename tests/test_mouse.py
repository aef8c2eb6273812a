"""MouseSupervisor: the thread-safe inbox between the browser and the control step."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import numpy as np
import pytest

from teleop.errors import ConfigError
from teleop.supervisors import MouseSupervisor
from teleop.tasks.peg import peg_session

WORKSPACE = (0.12, 0.58, 0.10, 0.60)


def obs(x=0.3, z=0.3, grip=0.0):
    return SimpleNamespace(gripper_xz=np.array([x, z]), grip=grip)


@pytest.fixture
def clock():
    return [100.0]


@pytest.fixture
def mouse(clock):
    return MouseSupervisor(max_speed=0.25, workspace=WORKSPACE, stale_after=0.5, clock=lambda: clock[0])


def drag(mouse, xz, client=1):
    mouse.begin_drag(client)
    mouse.set_target(xz, client_id=client)


def test_inactive_until_dragged(mouse):
    assert mouse.act(obs()) is None and not mouse.active and not mouse.wants_to_start()


def test_drag_steers_toward_target_with_speed_limit(mouse):
    drag(mouse, [0.5, 0.3])
    a = mouse.act(obs())
    assert a[0] > 0 and abs(a[1]) < 1e-12
    assert np.hypot(a[0], a[1]) == pytest.approx(0.25)
    mouse.set_target([0.31, 0.3], client_id=1)
    assert mouse.act(obs())[0] == pytest.approx(4.0 * 0.01)  # proportional near the target


def test_release_and_staleness(mouse, clock):
    drag(mouse, [0.4, 0.3])
    assert mouse.active
    mouse.end_drag(1)
    assert mouse.act(obs()) is None
    drag(mouse, [0.4, 0.3])
    clock[0] += 0.6  # the browser went quiet mid-drag
    assert mouse.act(obs()) is None


def test_other_clients_end_does_not_release(mouse):
    drag(mouse, [0.4, 0.3])
    mouse.end_drag(2)
    assert mouse.active


def test_a_target_outside_a_drag_is_ignored(mouse):
    mouse.set_target([0.4, 0.3], client_id=1)  # no drag started: nothing to steer
    assert mouse.act(obs()) is None and mouse.target is None


def test_a_new_trial_releases_the_drag_in_progress(mouse):
    """Issue: a drag carried across trial boundaries pulled the fresh arm from home."""
    drag(mouse, [0.5, 0.3])
    assert mouse.act(obs()) is not None
    mouse.reset("upper")  # the trial ended while the mouse is still down
    assert mouse.act(obs()) is None and not mouse.wants_to_start()
    mouse.set_target([0.55, 0.3], client_id=1)  # the same drag goes on moving
    assert mouse.act(obs()) is None and not mouse.wants_to_start()
    mouse.end_drag(1)
    drag(mouse, [0.55, 0.3])  # a new press supervises again
    assert mouse.act(obs()) is not None and mouse.wants_to_start()


@pytest.mark.parametrize("bad", [[np.nan, 0.3], [0.3, np.inf], [-np.inf, 1.0], "x", None, [1.0]])
def test_bad_targets_are_ignored(mouse, bad):
    drag(mouse, [0.4, 0.3])
    mouse.set_target(bad, client_id=1)
    assert np.array_equal(mouse.target, [0.4, 0.3])
    assert mouse.rejected == 1
    assert np.all(np.isfinite(mouse.act(obs())))


def test_far_targets_are_clamped_to_the_workspace(mouse):
    drag(mouse, [100.0, -50.0])
    assert np.array_equal(mouse.target, [WORKSPACE[1], WORKSPACE[2]])


def test_a_drag_keeps_the_fingers_as_they_are(mouse):
    """Issue: the person's (open) grip was blended into every drag and dropped the peg."""
    drag(mouse, [0.4, 0.3])
    assert mouse.act(obs(grip=1.0))[2] == 1.0  # the fingers hold the peg: they stay closed
    assert mouse.act(obs(grip=0.0))[2] == 0.0
    assert mouse.grip is None  # the person gave no grip command


def test_grip_commands_are_commands_not_toggles(mouse, clock):
    """Issue: the grip toggle inverted when pressed near a trial change."""
    mouse.close_grip()
    mouse.close_grip()  # a second press does not open
    assert mouse.grip is True
    assert np.array_equal(mouse.act(obs(grip=0.0)), [0.0, 0.0, 1.0])  # hold here and close
    mouse.open_grip()
    assert np.array_equal(mouse.act(obs(grip=1.0)), [0.0, 0.0, 0.0])
    clock[0] += 0.6
    assert mouse.act(obs()) is None  # a press supervises only for its window


def test_a_grip_command_holds_for_the_drag_it_was_given_in(mouse, clock):
    drag(mouse, [0.4, 0.3])
    mouse.close_grip()
    clock[0] += 2.0
    mouse.set_target([0.41, 0.3], client_id=1)
    assert mouse.act(obs(grip=0.0))[2] == 1.0
    mouse.end_drag(1)
    assert mouse.act(obs(grip=1.0)) is None
    drag(mouse, [0.4, 0.3])  # the next drag keeps the fingers as they are then
    assert mouse.act(obs(grip=0.0))[2] == 0.0


def test_keys_move_at_key_speed_and_stop(mouse, clock):
    mouse.key_move(0.0, 1.0)
    a = mouse.act(obs(grip=1.0))
    assert np.allclose(a, [0.0, mouse.key_speed, 1.0]) and mouse.wants_to_start()
    assert mouse.k_limit is None  # moving is not a takeover of its own: the session's rule applies
    clock[0] += mouse.key_hold / 2
    mouse.key_move(-1.0, 0.0)  # auto-repeat of another key
    assert np.allclose(mouse.act(obs())[:2], [-mouse.key_speed, 0.0])
    clock[0] += mouse.key_hold + 0.01
    assert mouse.act(obs()) is None
    mouse.key_move(0.0, 0.0)
    assert mouse.rejected == 1 and mouse.act(obs()) is None


def test_threads_hammering_the_inbox(mouse):
    def writer(i):
        for j in range(2000):
            mouse.begin_drag(i)
            mouse.set_target([0.2 + 1e-5 * j, 0.3], client_id=i)
            if j % 7 == 0:
                mouse.set_grip(j % 2 == 0)
            if j % 11 == 0:
                mouse.key_move(1.0, 0.0)

    threads = [threading.Thread(target=writer, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for _ in range(2000):
        a = mouse.act(obs())
        assert a is None or (a.shape == (3,) and np.all(np.isfinite(a)))
    for t in threads:
        t.join()


def test_bad_construction():
    with pytest.raises(ConfigError):
        MouseSupervisor(max_speed=0.0, workspace=WORKSPACE)


def test_a_new_trial_ends_the_grip_command(mouse, clock):
    # The arm starts each trial with its fingers open: a closed command carried over
    # would close them at the first drag of the next trial.
    mouse.close_grip()
    assert mouse.grip
    mouse.reset("upper")
    assert mouse.grip is None and mouse.act(obs()) is None  # no grip press left running either
    drag(mouse, [0.5, 0.3])
    assert mouse.act(obs(grip=0.0))[2] == 0.0


def test_a_grip_press_takes_over_a_blend_would_not_close_the_fingers(clock):
    """At k = 0.8 a blended grip command of 1 reaches 0.2 (< 0.5): the fingers would stay open."""
    from teleop.session import SessionConfig

    s = peg_session(SessionConfig(slot="upper", seed=0, k=0.8, exploration=False))
    m = MouseSupervisor(max_speed=s.task.sim.config.max_speed, workspace=s.task.sim.config.workspace,
                        clock=lambda: clock[0])
    s.set_supervisor(m)
    m.close_grip()  # outside a drag: hold here and close
    rec = s.step()
    assert m.k_limit == 0.0 and rec.k == 0.0 and rec.a[2] == 1.0 and rec.supervisor_active
    clock[0] += 1.0
    drag(m, s.task.sim.gripper_xz() + [0.05, 0.0])
    rec = s.step()  # dragging: the blend at the slider's k again (min weight 0: the paper's rule)
    assert m.k_limit is None and rec.k == 0.8 and rec.a_super[2] == 1.0  # the fingers stay closed
    m.end_drag(1)
    clock[0] += 1.0
    rec = s.step()
    assert m.k_limit is None and not rec.supervisor_active


@pytest.mark.parametrize("kwargs", [{"workspace": (0.1, 0.5)}, {"workspace": (0.5, 0.1, 0.1, 0.6)},
                                    {"gain": float("nan")}, {"stale_after": -1.0}])
def test_mouse_supervisor_refuses_bad_settings(kwargs) -> None:
    args = {"max_speed": 0.25, "workspace": (0.12, 0.58, 0.10, 0.60), **kwargs}
    with pytest.raises(ConfigError, match="mouse supervisor"):
        MouseSupervisor(**args)
