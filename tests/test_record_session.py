"""Recording a Session: what goes into the file, one session clock, crash safety, browser-style sessions."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest

from teleop import replay
from teleop import verify as resim
from teleop.errors import ConfigError, RecordingError
from teleop.headless import RunConfig, run
from teleop.recording import read_recording
from teleop.session import Session, SessionConfig
from teleop.supervisors import MouseSupervisor, ScriptedSupervisor
from teleop.tasks.peg import peg_session
from teleop.recording.session import start_recording, stop_recording
from teleop.recording.session import recording_path


def _scripted_session(**config: object) -> Session:
    s = peg_session(SessionConfig(**{"slot": "upper", "seed": 3, **config}))
    s.set_supervisor(ScriptedSupervisor(s.task.geometry, s.task.sim.config))
    return s


@pytest.fixture(scope="module")
def headless_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``teleop run --record`` (in process): scripted supervisor, 2 trials."""
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    run(RunConfig(session=SessionConfig(slot="middle", seed=5), trials=2, record=path), progress=False)
    return path


def test_start_has_metadata_mjcf_learner_and_full_initial_state(headless_file: Path) -> None:
    rec = read_recording(headless_file)
    md = rec.metadata
    assert not rec.truncated
    assert md["model_sha256"] == replay.model_sha256(replay.model_files())
    assert {"scene.xml", "arm.xml", "board.xml", replay.LEARNER_ATTACHMENT} <= set(rec.attachments)
    assert rec.attachments["arm.xml"] == replay.model_files()["arm.xml"]
    assert md["parameters"]["session"]["seed"] == 5 and md["parameters"]["session"]["slot"] == "middle"
    assert set(md["parameters"]) >= {"session", "sim", "task"} and md["learner"]["alpha"] > 0
    assert md["seeds"]["master"] == 5
    assert {"teleop_version", "mujoco_version", "python_version"} <= set(rec.software)
    sim = peg_session(SessionConfig()).task.sim
    n = mujoco.mj_stateSize(sim.model, mujoco.mjtState.mjSTATE_INTEGRATION)
    assert md["state_layout"] == {"integration": n, "controller": 4, "spec": "mjSTATE_INTEGRATION"}
    assert rec.initial_state.size == n + 4
    first = next(m.data for m in rec.events if m.data["kind"] == "trial_start")
    assert first["trial"] == 1
    # The first trial's start state is the initial state, bit for bit.
    assert np.array_equal(np.array(first["state"] + first["controller"]), rec.initial_state)


def test_one_session_clock_and_complete_trials(headless_file: Path) -> None:
    rec = read_recording(headless_file)
    times = [m.log_time_ns for m in rec.messages]
    assert times == sorted(times)  # one monotonic clock in file order, across every channel
    assert times[-1] > 10e9  # two trials of ~7 s: not per-trial times restarting at 0
    inputs, steps, states = rec.inputs, rec.steps, rec.states
    assert len(inputs) == len(steps) == len(states) > 200
    assert [m.data["step"] for m in inputs] == list(range(len(inputs)))
    dt = rec.metadata["control_dt"]
    assert all(m.data["t"] == m.data["step"] * dt for m in inputs)
    ends = [m.data for m in rec.events if m.data["kind"] == "trial_end"]
    starts = [m.data for m in rec.events if m.data["kind"] == "trial_start"]
    assert [e["trial"] for e in ends] == [1, 2] and [e["trial"] for e in starts] == [1, 2, 3]
    for e in ends:
        mine = [m.data for m in inputs if m.data["trial"] == e["trial"]]
        assert len(mine) == e["steps"]
        assert [m["reset"] for m in mine] == [True] + [False] * (len(mine) - 1)
        assert {m["slot"] for m in mine} == {"middle"}
        assert e["outcome"] == "success" and len(e["s_next"]) == 3
    nq = peg_session(SessionConfig()).task.sim.model.nq
    assert all(len(m.data["qpos"]) == nq for m in states)


def test_recording_does_not_change_the_session(tmp_path: Path) -> None:
    plain, recorded = _scripted_session(), _scripted_session()
    start_recording(recorded, tmp_path / "same.mcap")
    for _ in range(2):
        a, b = plain.run_trial(), recorded.run_trial()
        assert a == b
    assert np.array_equal(plain.task.sim.data.qpos, recorded.task.sim.data.qpos)
    assert np.array_equal(plain.learner.actor_weights, recorded.learner.actor_weights)
    assert stop_recording(recorded) == tmp_path / "same.mcap"
    assert recording_path(recorded) is None and stop_recording(recorded) is None


def test_each_step_is_recorded_as_its_step_record(tmp_path: Path) -> None:
    """The session's one-put-per-step path writes the fields the three public calls wrote."""
    s = _scripted_session()
    started_ns = time.time_ns()
    path = start_recording(s, tmp_path / "fields.mcap")
    records, after = [], []
    for _ in range(30):
        records.append(s.step())
        after.append((s.task.sim.data.qpos.copy(), s.task.sim.data.qvel.copy()))
    stop_recording(s)
    rec = read_recording(path)
    dt = s.task.sim.config.control_dt
    assert started_ns <= rec.log_time_origin_ns <= time.time_ns()  # a fresh session: session time 0 was then
    assert len(rec.inputs) == len(rec.steps) == len(rec.states) == 30
    for i, (r, (qpos, qvel), m_in, m_step, m_state) in enumerate(
            zip(records, after, rec.inputs, rec.steps, rec.states)):
        assert m_in.data == {"t": i * dt, "step": i, "a": r.a.tolist(), "reset": i == 0, "slot": "upper",
                             "trial": 1}
        assert list(m_step.data) == ["t", "step", "trial", "s", "aS", "aA", "aE", "k", "a", "r", "delta",
                                     "supervisor_active"]
        assert m_step.data == {
            "t": i * dt, "step": i, "trial": 1, "s": r.s.tolist(),
            "aS": None if r.a_super is None else r.a_super.tolist(), "aA": r.a_actor.tolist(),
            "aE": r.a_explore.tolist(), "k": r.k, "a": r.a.tolist(), "r": r.r, "delta": r.delta,
            "supervisor_active": r.supervisor_active}
        assert m_state.data == {"t": i * dt + dt, "step": i, "qpos": qpos.tolist(), "qvel": qvel.tolist()}
        # Log time: the session's start on the wall clock plus the session time.
        assert m_in.log_time_ns == m_step.log_time_ns == rec.log_time_origin_ns + round(i * dt * 1e9)


def test_a_nonfinite_action_is_an_event_and_a_marked_step(tmp_path: Path) -> None:
    s = _scripted_session(learning=False)
    path = start_recording(s, tmp_path / "nan.mcap")
    s.step()
    act = s.learner.act
    s.learner.act = lambda state: np.full(3, np.nan)  # type: ignore[method-assign]
    s.step()
    s.learner.act = act  # type: ignore[method-assign]
    s.step()
    stop_recording(s)
    rec = read_recording(path)
    assert [m.data.get("nonfinite", False) for m in rec.steps] == [False, True, False]
    assert rec.steps[1].data["aA"] == [None, None, None]
    bad = [m.data for m in rec.events if m.data["kind"] == "nonfinite"]
    assert [b["channel"] for b in bad] == ["/inputs", "/step"] and all(b["sequence"] == 1 for b in bad)
    assert "aA" in bad[1]["fields"]


def test_start_recording_into_a_directory_and_errors(tmp_path: Path) -> None:
    s = _scripted_session()
    path = start_recording(s, tmp_path)
    assert path.parent == tmp_path and path.name.startswith("session-") and path.suffix == ".mcap"
    assert recording_path(s) == path
    with pytest.raises(ConfigError, match="already recording"):
        start_recording(s, tmp_path / "other.mcap")
    s.record_event("operator_change", client_id=7)
    s.step()
    stop_recording(s)
    ops = [m.data for m in read_recording(path).events if m.data["kind"] == "operator_change"]
    assert ops and ops[0]["client_id"] == 7
    with pytest.raises(RecordingError, match="cannot create"):
        start_recording(_scripted_session(), path)  # never overwrites


class _FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_browser_style_session_replays_exactly(tmp_path: Path) -> None:
    """The web app's session headless: a MouseSupervisor fed scripted drag targets,
    recording toggled on mid-trial, k, learning and trial resets changed from "the UI"."""
    clock = _FakeClock()
    cfg = peg_session(SessionConfig()).task.sim.config
    mouse = MouseSupervisor(max_speed=cfg.max_speed, workspace=cfg.workspace, clock=clock)
    s = peg_session(SessionConfig(slot="upper", seed=11), supervisor=mouse)
    rng = np.random.default_rng(0)

    def tick(n: int) -> None:
        for _ in range(n):
            if rng.random() < 0.7:  # dragging about, with pauses (supervisor inactive)
                xz = s.task.sim.gripper_xz() + rng.normal(0, 0.03, 2)
                if not mouse.dragging:
                    mouse.begin_drag(1)
                mouse.set_target(xz, client_id=1)
            else:
                mouse.end_drag(1)
            if rng.random() < 0.05:
                mouse.set_grip(rng.random() < 0.5)
            s.step()
            clock.now += cfg.control_dt

    tick(17)  # recording starts mid-trial, as a toggle in the UI does
    path = start_recording(s, tmp_path / "web.mcap")
    tick(30)
    s.set_k_mode("slider")
    s.set_k(0.4)
    tick(20)
    s.set_learning(False)
    s.reset_trial()
    tick(25)
    s.set_learning(True)
    s.set_when_released("hold")
    tick(25)
    stop_recording(s)

    rec = read_recording(path)
    kinds = [m.data["kind"] for m in rec.events]
    assert kinds[0] == "note" and "settings" in kinds and "trial_end" in kinds
    settings = [m.data for m in rec.events if m.data["kind"] == "settings"]
    learning = [d["learning"] for d in settings]  # the whole value each time
    assert False in learning and learning[-1] is True and learning.index(False) < len(learning) - 1
    assert (settings[0]["k_mode"], settings[1]["k"]) == ("slider", 0.4)  # set_k_mode, then set_k
    assert {m.data["supervisor_active"] for m in rec.steps} == {True, False}
    result = resim.verify(path, jobs=1)
    assert result.steps == 100 and result.compared == 100 and result.trials == 2
    assert result.max_deviation == 0.0
    # The bars the person saw are rebuilt exactly from the learner snapshot.
    bars, valid = replay.recorded_bars(replay.load(path))
    assert valid == 100 and np.all(np.isfinite(bars))


def test_bars_rebuilt_from_the_recording_match_the_live_ones(tmp_path: Path) -> None:
    s = _scripted_session(k=0.5)
    path = start_recording(s, tmp_path / "bars.mcap")
    live = []
    for _ in range(160):  # more than one trial, learning all along
        live.append(s.predict())
        s.step()
    stop_recording(s)
    bars, valid = replay.recorded_bars(replay.load(path))
    assert valid == 160
    assert np.array_equal(bars, np.array(live))
    assert not np.allclose(live[0], live[-1])  # the actor really changed in between


def test_sigkill_mid_session_keeps_every_trial_before_the_last_flush(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "teleop.cli", "run", "--record", str(path), "--trials", "500",
         "--out", str(tmp_path / "out")],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 60
        ends = 0
        while ends < 3:  # let it finish a few trials, reading the growing file
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.2)
            try:
                ends = sum(m.data["kind"] == "trial_end" for m in read_recording(path).events)
            except RecordingError:
                pass  # not started yet
        time.sleep(0.37)  # somewhere mid-trial, between flushes
        kill_ns = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    rec = read_recording(path)
    assert rec.truncated
    lost_s = (kill_ns - max(m.publish_time_ns for m in rec.messages)) / 1e9
    # The 0.5 s flush interval plus a margin for a loaded machine (scheduling, the kill).
    assert 0.0 <= lost_s <= 0.5 + 0.2, f"lost {lost_s:.3f} s at SIGKILL"
    ends = [m.data for m in rec.events if m.data["kind"] == "trial_end"]
    assert len(ends) >= 3
    state_steps = {m.data["step"] for m in rec.states}
    for e in ends:  # every finished trial is complete: all its steps on every channel
        mine = [m.data["step"] for m in rec.inputs if m.data["trial"] == e["trial"]]
        assert len(mine) == e["steps"]
        assert sum(m.data["trial"] == e["trial"] for m in rec.steps) == e["steps"]
        assert set(mine) <= state_steps
    n = len(rec.inputs)
    assert [m.data["step"] for m in rec.states] == list(range(len(rec.states)))
    assert n - len(rec.states) <= 1  # a step's messages are queued together
    # What survived re-simulates exactly.
    result = resim.verify(path)
    assert result.truncated and result.max_deviation == 0.0 and result.compared >= 3 * 100


def test_a_recording_made_through_the_browser_replays_exactly(tmp_path: Path, make_app, open_viewer) -> None:
    """The real web app (real-time control thread, chromium dragging the handle): recording
    toggled on while it runs, as the UI's record toggle will, then re-simulated."""
    from conftest import wait_until

    app = make_app()
    v = open_viewer(app)
    wait_until(lambda: app.operator_id == v.client_id and "/teleop/handle" in v.node_names(), timeout=15)
    session = app.session
    path = start_recording(session, tmp_path)  # mid-session, mid-trial
    with session.lock:
        start = np.asarray(session.task.sim.gripper_xz(), dtype=float).copy()
    panel = app._panels[app.operator_id]
    grab = np.asarray(panel.grip_handle.position, dtype=float)
    v.drag_start(grab)
    v.drag_path([grab + np.array([0.008 * i, 0.0, -0.006 * i]) for i in range(1, 12)])
    wait_until(lambda: app.mouse.active, timeout=5)
    time.sleep(0.5)
    v.drag_end()
    wait_until(lambda: not app.mouse.active, timeout=5)
    time.sleep(0.3)
    stop_recording(session)
    rec = read_recording(path)
    active = [m.data["supervisor_active"] for m in rec.steps]
    assert any(active) and not all(active) and len(active) > 20
    with session.lock:
        moved = np.linalg.norm(np.asarray(session.task.sim.gripper_xz()) - start)
    assert moved > 0.01
    result = resim.verify(path, jobs=1)
    assert result.compared == len(active) and result.max_deviation == 0.0
