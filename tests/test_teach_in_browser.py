"""A person teaches the arm in a real browser, as the paper's Figure 4 describes.

Real mouse drags on the gripper's handle in headless Chromium, at a person's
speed, with G and H pressed to close and open: ten demonstrations into the
upper slot, then the actor alone (Start) inserts the peg, then the target is
changed to another slot (hidden from the actor) and one drag corrects the actor
on its way: the drag takes effect at once and the panel says who drives.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from conftest import Viewer, wait_until

N_DEMOS = 10
VIEWPORT = {"width": 1100, "height": 700}
STEP = 0.025
"""How far the person's pointer travels between two pointer events along a path [m]."""


class Person:
    """Drags the operator page's handle along waypoints, watching the arm as a person does."""

    def __init__(self, app: Any, viewer: Viewer) -> None:
        self.app, self.v = app, viewer
        self.session = app.session
        self.offset = np.zeros(2)

    def gripper(self) -> np.ndarray:
        with self.session.lock:
            return np.asarray(self.session.task.sim.gripper_xz(), dtype=float).copy()

    def observe(self) -> Any:
        with self.session.lock:
            return self.session.task.observe()

    def _page_xy(self, xz: np.ndarray) -> np.ndarray:
        """Where to put the pointer so the drag's target is ``xz`` (plane point minus the grab offset)."""
        p = np.asarray(xz, dtype=float) - self.offset
        return self.v.to_page(np.array([p[0], self.app.plane_y, p[1]]))

    def press(self) -> None:
        """Press on the handle (a little off its centre) and start a drag."""
        from web.scene import pointer_on_plane

        handle = np.asarray(self.app._panels[self.app.operator_id].grip_handle.position, dtype=float)
        u, v = self.v.to_page(handle + np.array([0.006, 0.0, 0.004]))
        self.v.page.mouse.move(u, v)
        self.v.page.mouse.down()
        self.v.page.mouse.move(u + 2, v)  # past viser's drag threshold
        self.v.page.mouse.move(u + 4, v + 1)
        wait_until(lambda: self.app.mouse.dragging, timeout=10)
        cam = self.v.client.camera
        ox, oy = self.v.canvas_origin()
        at = pointer_on_plane(cam, ((u + 4 - ox) / cam.image_width, (v + 1 - oy) / cam.image_height),
                              self.app.plane_y)
        self.offset = self.app._panels[self.app.operator_id].grab_offset if at is None else self.gripper() - at

    def release(self) -> None:
        self.v.page.mouse.up()
        wait_until(lambda: not self.app.mouse.dragging, timeout=10)

    def drag_to(self, goal: np.ndarray, tol: float = 0.004, timeout: float = 12.0) -> None:
        """Move the pointer along a straight line to ``goal`` at :data:`SPEED`, then hold
        and nudge until the gripper is there."""
        t_start = time.monotonic()
        start = np.asarray(self.app.mouse.target if self.app.mouse.target is not None else self.gripper())
        n = max(1, int(np.linalg.norm(goal - start) / STEP))
        for i in range(1, n + 1):  # each move takes the page a few tens of ms: a person's pace
            u, v = self._page_xy(start + (goal - start) * i / n)
            self.v.page.mouse.move(u, v)
        t_path = time.monotonic()
        deadline = time.monotonic() + timeout
        aim = np.asarray(goal, dtype=float)
        while np.max(np.abs(self.gripper() - goal)) > tol:
            if time.monotonic() > deadline:
                raise AssertionError(f"the gripper did not reach {goal} (at {self.gripper()}; "
                                     f"trials {[r.outcome for r in self.session.results]})")
            time.sleep(0.15)
            aim = aim + 0.5 * (goal - self.gripper())  # a person corrects what they see
            u, v = self._page_xy(aim)
            self.v.page.mouse.move(u, v)
        print(f"  to {np.round(goal, 3)}: path {t_path - t_start:.1f} s, settle {time.monotonic() - t_path:.1f} s, "
              f"target {self.app.mouse.target}, gripper {np.round(self.gripper(), 4)}")

    def key(self, key: str, wait: float = 0.7) -> None:
        self.v.page.keyboard.press(key)
        time.sleep(wait)

    def demonstrate(self, slot: str) -> str:
        """One whole trial by hand: grasp, lift, carry, align, insert, let go."""
        geo = self.session.task.geometry
        n = len(self.session.results)
        self.press()  # the waiting trial starts with the person's drag
        obs = self.observe()
        px, pz = float(obs.peg_pos[0]), float(obs.peg_pos[2])
        # On the way a person keeps moving; only where it must be precise does one wait.
        self.drag_to(np.array([px, pz + 0.06]), tol=0.015)
        self.drag_to(np.array([px, pz]), tol=0.002)
        self.key("g", 0.8)
        lift = pz + 0.07
        self.drag_to(np.array([px, lift]), tol=0.015)
        standoff_x = geo.wall_x - geo.peg_half_length - 0.03
        self.drag_to(np.array([standoff_x, lift]), tol=0.01)
        obs = self.observe()
        sag = float(obs.peg_tip[2] - obs.gripper_xz[1])
        self.drag_to(np.array([standoff_x, geo.slot_z[slot] - sag]), tol=0.0015)
        self.drag_to(np.array([geo.wall_x + 0.037 - geo.peg_half_length, geo.slot_z[slot] - sag]), tol=0.003)
        self.key("h", 0.3)
        wait_until(lambda: len(self.session.results) > n, timeout=10)
        self.release()
        r = self.session.results[-1]
        print(f"demo {r.trial}: {r.outcome} in {r.time_s:.1f} s")
        return r.outcome


@pytest.mark.browser
@pytest.mark.slow
def test_a_person_teaches_the_actor_and_corrects_it_with_real_drags(make_app, open_viewer) -> None:
    app = make_app(wait_for_start=True, slot="upper", seed=3)
    v = open_viewer(app, viewport=VIEWPORT)
    wait_until(lambda: app.operator_id == v.client_id and "/teleop/handle" in v.node_names(), timeout=20)
    person = Person(app, v)
    text = lambda: v.page.inner_text("body")  # noqa: E731
    wait_until(lambda: "waits at home" in text() and "waiting for you" in text(), timeout=10)

    outcomes = [person.demonstrate("upper") for _ in range(N_DEMOS)]
    assert outcomes.count("success") >= 0.9 * N_DEMOS, outcomes
    shares = [r.supervisor_active_share for r in app.session.results]
    assert min(shares) > 0.95  # the person drove these trials

    # The actor alone: Start, hands off.
    wait_until(lambda: "waits at home" in text(), timeout=10)
    v.focus_scene()
    v.page.keyboard.press("Space")
    wait_until(lambda: "Driving: the actor alone" in text(), timeout=10)
    n = len(app.session.results)
    wait_until(lambda: len(app.session.results) > n, timeout=60)
    alone = app.session.results[-1]
    assert alone.outcome == "success" and alone.supervisor_active_share == 0.0, alone

    # A new target the actor cannot know: the middle slot. The actor heads for the upper one ...
    v.page.get_by_text("Target slot", exact=True).locator("xpath=ancestor::*[.//input][1]").locator("input").first.click()
    v.page.get_by_role("option", name="middle").click()
    wait_until(lambda: app.settings.slot == "middle", timeout=10)
    # (the slot applies from the next trial: this one still waits)
    v.focus_scene()
    v.page.keyboard.press("Space")
    trial = app.session.status().trial
    wait_until(lambda: "Driving: the actor alone" in text() and app.session.status().slot == "middle", timeout=10)
    assert app.session.status().trial == trial
    wait_until(lambda: person.observe().held and person.gripper()[0] > 0.42, timeout=40)
    wait_until(lambda: "Actor heads for: upper slot, not the target" in text(), timeout=10)
    # ... and rises toward it at the board; the person drags it down to the middle slot.
    wait_until(lambda: person.gripper()[1] > 0.34 and person.gripper()[0] > 0.49, timeout=20)
    before = person.gripper()
    person.press()
    t0 = time.monotonic()
    wait_until(lambda: app.session.status().supervisor_active, timeout=2)
    assert app.session.status().k == 0.0  # the drag takes over, whatever the learned k here
    took_over = time.monotonic() - t0
    obs = person.observe()
    sag = float(obs.peg_tip[2] - obs.gripper_xz[1])
    goal = np.array([before[0], app.session.task.geometry.slot_z["middle"] - sag])
    person.drag_to(goal, tol=0.005)
    took = time.monotonic() - t0
    assert person.gripper()[1] < before[1] - 0.03  # it went where the person said
    print(f"took over {took_over:.2f} s after the press; correction {took:.1f} s")
    wait_until(lambda: "Driving: you, your weight 100 %" in text(), timeout=5)
    wait_until(lambda: "Actor heads for: middle slot, the target" in text(), timeout=5)
    person.release()
    wait_until(lambda: "Driving: the actor alone" in text(), timeout=5)
