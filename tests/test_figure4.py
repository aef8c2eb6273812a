"""`teleop figure4`: the scripted hand, the reproduction's determinism and aims, the command and its figure."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from dataclasses import asdict

import numpy as np

from teleop.figure4 import Figure4Config, Reproduction, aims, bar_segments
from teleop.supervisors import MouseSupervisor
from teleop.supervisors.mouse import person_session

SMALL = Figure4Config(seed=3, training_trials=4, demo_trials=3, scenario_trials=1)
"""Three demonstrations, one supervised trial, one scenario trial: every mode of the hand."""

MOUSE_METHODS = {"begin_drag", "set_target", "end_drag", "close_grip", "open_grip", "key_move", "set_grip"}
"""The inbox's writers: what the browser's callbacks call."""


def teleop(*args, cwd, env=None):
    return subprocess.run([sys.executable, "-m", "teleop.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300, env=env)


class _Spy:
    """Forwards to the mouse inbox and logs every call with the session's step count and the clock."""

    def __init__(self, mouse: MouseSupervisor, rep: Reproduction, log: list) -> None:
        self._mouse, self._rep, self._log = mouse, rep, log

    def __getattr__(self, name):
        attr = getattr(self._mouse, name)
        if not callable(attr):
            return attr

        def call(*args, **kwargs):
            self._log.append((self._rep.session.steps, self._rep.clock[0], "mouse", name, args, kwargs))
            return attr(*args, **kwargs)

        return call


def test_the_hand_writes_only_the_mouse_inbox():
    """Replaying just the inbox calls (and the page's Start and slot presses) gives the same session."""
    rep = Reproduction(SMALL)
    assert rep.session.supervisor is rep.mouse and isinstance(rep.mouse, MouseSupervisor)
    log: list = []
    rep.hand.mouse = _Spy(rep.mouse, rep, log)
    for page in ("set_slot", "start_trial"):
        original = getattr(rep.session, page)

        def pressed(*args, _original=original, _name=page):
            log.append((rep.session.steps, rep.clock[0], "page", _name, args, {}))
            return _original(*args)

        setattr(rep.session, page, pressed)
    steps: list = []
    rep.on_step = lambda obs, rec: steps.append((rep.clock[0] - rep.dt, rec))
    result = rep.run()
    assert rep.session.supervisor is rep.mouse  # still the browser's inbox at the end
    assert {name for *_, kind, name, _, _ in log if kind == "mouse"} <= MOUSE_METHODS
    assert any(name == "begin_drag" for *_, name, _, _ in log)

    # A fresh browser session fed only those calls, at the same clock readings.
    clock = [0.0]
    session, mouse = person_session(rep.training_slots[0], seed=SMALL.seed, max_time=SMALL.max_time,
                                    mouse_kwargs={"clock": lambda: clock[0]})
    calls = iter(log)
    pending = next(calls, None)
    for at, original in steps:
        while pending is not None and pending[0] <= session.steps:
            _, clock[0], kind, name, args, kwargs = pending
            getattr(mouse if kind == "mouse" else session, name)(*args, **kwargs)
            pending = next(calls, None)
        clock[0] = at
        rec = session.step()
        assert rec is not None and rec.supervisor_active == original.supervisor_active
        np.testing.assert_array_equal(rec.a, original.a)
        np.testing.assert_array_equal(rec.s, original.s)
        assert rec.k == original.k and rec.outcome == original.outcome
    assert [r.outcome for r in session.results] == [r.outcome for r in rep.session.results]
    assert len(result.training) == 4 and len(result.scenario) == 1


def test_a_drag_takes_over_and_a_release_hands_back():
    """The browser's rule in the reproduction: k = 0 while the person drags, 1 when the actor drives."""
    rep = Reproduction(SMALL)
    ks: dict[bool, set] = {True: set(), False: set()}
    rep.on_step = lambda obs, rec: ks[rec.supervisor_active].add(rec.k)
    rep.run()
    assert ks[True] == {0.0} and ks[False] == {1.0}


def test_same_seed_same_trials():
    a, b = Reproduction(SMALL).run(), Reproduction(SMALL).run()
    assert [asdict(t) for t in a.training] == [asdict(t) for t in b.training]
    assert [asdict(t) for t in a.scenario] == [asdict(t) for t in b.scenario]
    assert a.parameters == b.parameters


def test_bars_are_distinct_and_across_the_path_however_slow_the_actor():
    start = np.array([0.3, 0.3])
    slow = start + np.linspace(0, 0.05, 20)[1:, None] * np.array([1.0, 0.0])  # 5 cm in 1 s
    bars = bar_segments(start, slow, spacing=0.01, half=0.01)
    assert len(bars) == 5
    centres = bars.mean(axis=1)
    np.testing.assert_allclose(np.diff(centres[:, 0]), 0.01, atol=1e-9)
    np.testing.assert_allclose(bars[:, 1] - bars[:, 0], [[0.0, 0.02]] * 5, atol=1e-12)  # across the path
    assert len(bar_segments(start, np.repeat(start[None], 20, axis=0))) == 0  # standing still: no blob


def test_the_side_view_projects_the_plane_onto_its_pixels(tmp_path):
    """The bars land where the scene is: each slot's green site is drawn where project() puts it."""
    code = textwrap.dedent("""
        import mujoco, numpy as np
        from teleop.offscreen import SideView
        view = SideView()
        img = view.render(view.model.qpos0.copy())
        m, d = view.model, view.data
        for name in ("slot_upper", "slot_middle", "slot_lower"):
            p = d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)]
            u, v = view.project(np.array([[p[0], p[2]]]), y=p[1])[0]
            patch = img[int(v) - 2:int(v) + 3, int(u) - 2:int(u) + 3].reshape(-1, 3).astype(int)
            assert ((patch[:, 1] > 120) & (patch[:, 1] > patch[:, 0] + 60)).any(), (name, u, v)
        print("ok")
    """)
    env = {**os.environ, "MUJOCO_GL": "egl"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env,
                       cwd=tmp_path)
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr


def test_the_command_writes_results_and_a_three_panel_figure(tmp_path):
    import matplotlib.image

    out = tmp_path / "fig"
    r = teleop("figure4", "--seed", "3", "--training-trials", "4", "--demo-trials", "3", "--scenario-trials", "1",
               "--out", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    line = r.stdout.strip().splitlines()[-1]
    assert line.startswith("teleop figure4: seed 3:") and "aims met" in line
    results = json.loads((out / "results.json").read_text())
    assert results["seed"] == 3 and results["learner_changes"].startswith("none")
    for row in results["training"]:
        assert {"slot", "outcome", "time_s", "person_share"} <= set(row)
    assert [t["mode"] for t in results["training"]] == ["demonstrate"] * 3 + ["supervise"]
    scenario = results["scenario"]
    for key in ("trials", "success_after_correction", "median_correction_s", "wrong_slot_predicted_before"):
        assert key in scenario
    assert {"predicted_slot_before", "predicted_slot_after", "correction_s", "outcome"} <= set(scenario["trials"][0])
    assert results["parameters"]["session"]["supervisor_min_weight"] == 1.0
    assert results["parameters"]["session"]["wait_for_start"] is True
    assert set(results["aims"]) == {"success_after_correction", "median_correction_s", "switched_to_target",
                                    "person_share_last5", "training_success"}
    png = (out / "fig4.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    img = matplotlib.image.imread(out / "fig4.png")[..., :3]
    h, w = img.shape[:2]
    assert w > 2 * h and img.std() > 0.05
    # Three rendered panels: the picture's columns of pure white separate them.
    blank = np.all(img[int(0.2 * h):int(0.8 * h)] > 0.99, axis=(0, 2))
    panels = np.count_nonzero(np.diff(blank.astype(int)) == -1) + (not blank[0])
    assert panels == 3


def test_bad_flags_are_one_line_before_any_work(tmp_path):
    r = teleop("figure4", "--demo-trials", "30", "--out", str(tmp_path / "x"), cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--demo-trials" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "x").exists()


def test_without_offscreen_rendering_it_says_what_to_install(tmp_path):
    # OSMesa is not installed here: the same failure a machine without EGL meets.
    env = {**os.environ, "MUJOCO_GL": "osmesa"}
    r = teleop("figure4", "--out", str(tmp_path / "x"), cwd=tmp_path, env=env)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "libegl1" in r.stderr and "libgl1-mesa-dri" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x").exists()


def test_the_aims_hold_for_seed_0():
    """Issue 12: success after one brief correction, the predicted slot switching to the target,
    and the person's share falling while training succeeds (the full default run, ~10 s)."""
    result = Reproduction(Figure4Config(seed=0)).run()
    summary = result.summary()
    met = aims(summary)
    assert all(a["met"] for a in met.values()), met
    assert len(result.scenario) >= 10
    for row in result.scenario:
        if row.predicted_slot_before not in (None, row.slot):
            assert row.predicted_slot_after == row.slot
    assert summary["wrong_slot_predicted_before"] >= 0.5
    assert result.exemplar is not None and result.exemplar.before.heading != result.exemplar.slot
