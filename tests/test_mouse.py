"""MouseSupervisor: the thread-safe inbox between the browser and the control step."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import numpy as np
import pytest

from teleop.errors import ConfigError
from teleop.supervisors import MouseSupervisor

WORKSPACE = (0.12, 0.58, 0.10, 0.60)


def obs(x=0.3, z=0.3):
    return SimpleNamespace(gripper_xz=np.array([x, z]))


@pytest.fixture
def clock():
    return [100.0]


@pytest.fixture
def mouse(clock):
    return MouseSupervisor(max_speed=0.25, workspace=WORKSPACE, stale_after=0.5, clock=lambda: clock[0])


def test_inactive_until_dragged(mouse):
    assert mouse.act(obs()) is None and not mouse.active


def test_drag_steers_toward_target_with_speed_limit(mouse):
    mouse.begin_drag(1)
    mouse.set_target([0.5, 0.3], client_id=1)
    a = mouse.act(obs())
    assert a[0] > 0 and abs(a[1]) < 1e-12
    assert np.hypot(a[0], a[1]) == pytest.approx(0.25)
    mouse.set_target([0.31, 0.3], client_id=1)
    assert mouse.act(obs())[0] == pytest.approx(4.0 * 0.01)  # proportional near the target


def test_release_and_staleness(mouse, clock):
    mouse.set_target([0.4, 0.3], client_id=1)
    assert mouse.active
    mouse.end_drag(1)
    assert mouse.act(obs()) is None
    mouse.set_target([0.4, 0.3], client_id=1)
    clock[0] += 0.6  # the browser went quiet mid-drag
    assert mouse.act(obs()) is None


def test_other_clients_end_does_not_release(mouse):
    mouse.set_target([0.4, 0.3], client_id=1)
    mouse.end_drag(2)
    assert mouse.active


@pytest.mark.parametrize("bad", [[np.nan, 0.3], [0.3, np.inf], [-np.inf, 1.0], "x", None, [1.0]])
def test_bad_targets_are_ignored(mouse, bad):
    mouse.set_target([0.4, 0.3])
    mouse.set_target(bad)
    assert np.array_equal(mouse.target, [0.4, 0.3])
    assert mouse.rejected == 1
    assert np.all(np.isfinite(mouse.act(obs())))


def test_far_targets_are_clamped_to_the_workspace(mouse):
    mouse.set_target([100.0, -50.0])
    assert np.array_equal(mouse.target, [WORKSPACE[1], WORKSPACE[2]])


def test_grip_press_is_a_momentary_supervision(mouse, clock):
    assert mouse.toggle_grip() is True
    a = mouse.act(obs())
    assert np.array_equal(a, [0.0, 0.0, 1.0])
    clock[0] += 0.6
    assert mouse.act(obs()) is None
    mouse.set_target([0.4, 0.3])
    assert mouse.act(obs())[2] == 1.0  # the grip stays as set during a drag


def test_threads_hammering_the_inbox(mouse):
    def writer(i):
        for j in range(2000):
            mouse.set_target([0.2 + 1e-5 * j, 0.3], client_id=i)
            if j % 7 == 0:
                mouse.toggle_grip()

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


def test_a_new_trial_opens_the_grip_command(mouse, clock):
    # The arm starts each trial with its fingers open: a closed command carried over
    # would close them at the first drag of the next trial.
    assert mouse.toggle_grip() is True and mouse.grip
    mouse.reset("upper")
    assert not mouse.grip and mouse.act(obs()) is None  # no grip press left running either
    mouse.begin_drag(1)
    mouse.set_target([0.5, 0.3], client_id=1)
    assert mouse.act(obs())[2] == 0.0


def test_a_grip_press_takes_over_a_blend_would_not_close_the_fingers(clock):
    """At k = 0.8 a blended grip command of 1 reaches 0.2 (< 0.5): the fingers would stay open."""
    from teleop.session import Session, SessionConfig

    s = Session(SessionConfig(slot="upper", seed=0, k=0.8, exploration=False))
    m = MouseSupervisor(max_speed=s.sim.config.max_speed, workspace=s.sim.config.workspace,
                        clock=lambda: clock[0])
    s.set_supervisor(m)
    m.set_grip(True)  # outside a drag: hold here and close
    rec = s.step()
    assert m.k_override == 0.0 and rec.k == 0.0 and rec.a[2] == 1.0 and rec.supervisor_active
    m.begin_drag(1)
    m.set_target(s.sim.gripper_xz() + [0.05, 0.0], client_id=1)
    rec = s.step()  # dragging: the blend at the slider's k again
    assert m.k_override is None and rec.k == 0.8
    m.end_drag(1)
    clock[0] += 1.0
    rec = s.step()
    assert m.k_override is None and not rec.supervisor_active


@pytest.mark.parametrize("kwargs", [{"workspace": (0.1, 0.5)}, {"workspace": (0.5, 0.1, 0.1, 0.6)},
                                    {"gain": float("nan")}, {"stale_after": -1.0}])
def test_mouse_supervisor_refuses_bad_settings(kwargs) -> None:
    args = {"max_speed": 0.25, "workspace": (0.12, 0.58, 0.10, 0.60), **kwargs}
    with pytest.raises(ConfigError, match="mouse supervisor"):
        MouseSupervisor(**args)
