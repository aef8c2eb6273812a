"""teleop.replay and the replay CLI: bit-exact --verify, bad files, model check, replayed
supervisor, training from recordings, inspect, and browser playback (web/playback.py)."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from conftest import wait_until
from teleop import replay
from teleop import verify as resim
from teleop.train import train as train_from
from teleop.cli import main
from teleop.errors import ConfigError, RecordingError
from teleop.headless import RunConfig, run
from teleop.learner import SupervisedActorCritic
from teleop.paths import models_dir
from teleop.bench import bench_replay
from teleop.recording import read_recording
from teleop.session import SessionConfig
from teleop.supervisors import ReplayedSupervisor, ScriptedSupervisor
from teleop.tasks.peg import peg_session
from teleop.recording.session import start_recording, stop_recording


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A headless recording (``teleop run --record``, in process): 2 scripted trials."""
    path = tmp_path_factory.mktemp("replay") / "run.mcap"
    run(RunConfig(session=SessionConfig(slot="upper", seed=2), trials=2, record=path), progress=False)
    return path


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


# -- re-simulation ------------------------------------------------------------------


def test_headless_recording_replays_with_deviation_zero(recorded: Path) -> None:
    r = resim.verify(recorded)
    assert r.exact and r.max_deviation == 0.0 and r.worst_step is None
    assert r.steps == r.compared == len(read_recording(recorded).inputs) and r.trials == 2
    assert not r.truncated and r.sim_seconds == pytest.approx(r.steps * 0.05)
    assert resim.verify(recorded, jobs=1).max_deviation == 0.0


def test_verify_reads_the_steps_load_lays_out(recorded: Path) -> None:
    """--verify reads only /inputs, /state and /events and lays them out itself: the same
    actions, recorded states and trial start states as :func:`replay.load` gives."""
    rs = replay.load(recorded)
    nq = len(rs.steps[0].qpos)
    segs, skipped = resim._segments(read_recording(recorded, topics=resim._VERIFY_TOPICS), nq)
    assert len(segs) == len(rs.trials()) == 2 and skipped == 0
    for seg, trial in zip(segs, rs.trials()):
        steps = [st for st in rs.steps if st.trial == trial]
        assert seg.step_ids.tolist() == [st.step for st in steps]
        assert np.array_equal(seg.actions, np.array([st.a for st in steps]))
        assert np.array_equal(seg.expected, np.array([st.qpos for st in steps])) and seg.compare.all()
        start = rs.trial_starts[trial]
        assert np.array_equal(seg.state, start["state"]) and np.array_equal(seg.controller, start["controller"])
    full = read_recording(recorded)
    for m in full.inputs:
        del m.data["trial"]  # optional in /inputs: then the /step messages tell the trial
    again, _ = resim._segments(full, nq)
    assert [s.step_ids.tolist() for s in again] == [s.step_ids.tolist() for s in segs]
    assert all(np.array_equal(a.state, b.state) for a, b in zip(again, segs))


def test_fork_map_computes_every_item_once_in_order() -> None:
    parent = os.getpid()

    def square_or_die(x: int) -> int:
        if x == 5 and os.getpid() != parent:
            os._exit(3)  # a child dying mid-way: its items are computed by the parent
        time.sleep(0.002)
        return x * x

    assert resim._fork_map(square_or_die, list(range(12)), 3) == [x * x for x in range(12)]

    def fail_on_7(x: int) -> int:
        if x == 7:
            raise ValueError("seven")
        return x

    with pytest.raises(ValueError, match="seven"):
        resim._fork_map(fail_on_7, list(range(10)), 2)


def test_verify_reports_a_deviation(tmp_path: Path) -> None:
    """A world nudged behind the recorder's back (what non-determinism would do) is caught."""
    s = peg_session(SessionConfig(slot="upper", seed=2))
    s.set_supervisor(ScriptedSupervisor(s.task.geometry, s.task.sim.config))
    path = start_recording(s, tmp_path / "nudged.mcap")
    for i in range(60):
        if i == 40:
            s.task.sim.data.qvel[0] += 1e-9
        s.step()
    stop_recording(s)
    r = resim.verify(path, jobs=1)
    assert 0.0 < r.max_deviation < 1e-5 and r.worst_step is not None and 40 <= r.worst_step < 60
    assert not r.exact


def test_the_model_without_visuals_has_the_same_physics_bit_for_bit(recorded: Path) -> None:
    """What --verify simulates on: every qpos of two trials (grasp, carry, insertion)
    is the same as on the full model, although 25 of its 45 geoms are gone."""
    from teleop.sim import ArmSim

    cfg = replay.sim_config_of(read_recording(recorded))
    full, bare = ArmSim(None, cfg), ArmSim(None, cfg, visual=False)
    assert (full.model.ngeom, bare.model.ngeom, bare.model.nmat) == (45, 20, 0)
    segs, _ = resim._segments(read_recording(recorded, topics=resim._VERIFY_TOPICS), full.model.nq)
    held = 0
    for seg in segs:
        resim._start_segment(full, seg)
        resim._start_segment(bare, seg)
        for a in seg.actions:
            full.step(a)
            bare.step(a)
            assert np.array_equal(full.data.qpos, bare.data.qpos)
            assert np.array_equal(full.data.qvel, bare.data.qvel)
            held += full.held()
    assert held > 20  # the peg was in the gripper: contacts took part


def test_a_deviation_of_the_model_without_visuals_is_checked_on_the_full_one(
        recorded: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """--verify simulates without the geoms that only draw; should that ever deviate, the
    trial runs again on the model as recorded, and only that one's deviation is reported."""
    from teleop.sim import ArmSim

    cfg = replay.sim_config_of(read_recording(recorded))
    mp = str(resim.scene_path())

    def nudged(visual: bool) -> ArmSim:
        sim = ArmSim(mp, cfg, visual=visual)
        sim.model.opt.gravity[2] *= 1 + 1e-9  # a world that differs a little
        return sim

    monkeypatch.setattr(resim, "_WORKER_SIM", {(mp, repr(cfg), False): nudged(False)})
    assert resim.verify(recorded, jobs=1).max_deviation == 0.0  # the full model's run
    resim._WORKER_SIM[(mp, repr(cfg), True)] = nudged(True)
    assert resim.verify(recorded, jobs=1).max_deviation > 0.0  # both differ: reported


def test_cli_verify_prints_one_line_and_exits_0(recorded: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "teleop.cli", "replay", str(recorded), "--verify"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1 and "max |qpos deviation| = 0 " in lines[0] and "real time" in lines[0]
    assert proc.stderr == ""


# -- bad files ------------------------------------------------------------------------

CUT_FRACTIONS = [0.0005, 0.002, 0.01, 0.03] + np.linspace(0.05, 0.95, 14).tolist() + [0.99, 0.9999]


@pytest.fixture(scope="module")
def other_model(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A scene that differs from the built-in one in one number, and a recording made with it."""
    d = tmp_path_factory.mktemp("other")
    for f in models_dir().glob("*.xml"):
        shutil.copy(f, d / f.name)
    board = (d / "board.xml").read_text()
    assert "<geom" in board
    (d / "board.xml").write_text(board.replace("<geom", "<geom margin=\"0.0001\"", 1))
    s = peg_session(SessionConfig(slot="upper", seed=2), model_path=d / "scene.xml")
    s.set_supervisor(ScriptedSupervisor(s.task.geometry, s.task.sim.config))
    path = start_recording(s, d / "other.mcap")
    for _ in range(30):
        s.step()
    stop_recording(s)
    return d / "scene.xml", path


def _bad_files(recorded: Path, tmp: Path, other: Path) -> list[tuple[str, Path]]:
    data = recorded.read_bytes()
    out = []
    for i, frac in enumerate(CUT_FRACTIONS):
        p = tmp / f"cut{i}.mcap"
        p.write_bytes(data[: max(1, int(len(data) * frac))])
        out.append((f"cut at {frac:.4f}", p))
    for frac in (0.001, 0.3, 0.7, 0.999):
        pos = int(len(data) * frac)
        p = tmp / f"flip{frac}.mcap"
        p.write_bytes(data[:pos] + bytes([data[pos] ^ 0xFF]) + data[pos + 1:])
        out.append((f"flip at {frac}", p))
    (tmp / "empty.mcap").write_bytes(b"")
    (tmp / "notes.txt").write_text("this is a text file\nnot a recording\n")
    out += [("empty", tmp / "empty.mcap"), ("text", tmp / "notes.txt"), ("other model", other),
            ("missing", tmp / "nope.mcap")]
    return out


def test_bad_files_give_one_clear_line_and_a_nonzero_exit(recorded: Path, tmp_path: Path,
                                                          other_model: tuple[Path, Path],
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    cases = _bad_files(recorded, tmp_path, other_model[1])
    assert sum(name.startswith("cut") for name, _ in cases) == 20
    for name, path in cases:
        for argv in (("replay", str(path), "--verify", "--jobs", "1"), ("inspect", str(path))):
            code, out, err = _cli(capsys, *argv)  # any other exception would fail the test here
            assert code != 0, (name, argv, out)
            lines = err.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith("teleop: error: "), (name, argv, err)
            assert "Traceback" not in err + out
            if name.startswith(("cut", "flip", "empty", "text", "missing")):
                assert path.name in lines[0] or str(path) in lines[0], (name, lines[0])
    code, _, err = _cli(capsys, "replay", str(other_model[1]), "--verify", "--jobs", "1")
    assert code == 2 and "different model" in err and "--model" in err


def test_a_cut_file_still_verifies_its_prefix(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    s = peg_session(SessionConfig(slot="upper", seed=2))
    s.set_supervisor(ScriptedSupervisor(s.task.geometry, s.task.sim.config))
    full = start_recording(s, tmp_path / "full.mcap")
    s.run_trial()
    wait_until(lambda: len(read_recording(full).inputs) == s.steps, timeout=5)  # flushed: one chunk
    for _ in range(40):
        s.step()
    stop_recording(s)
    data = full.read_bytes()
    with open(full, "rb") as f:
        last_chunk = max(c.chunk_start_offset for c in make_reader(f).get_summary().chunk_indexes)
    p = tmp_path / "half.mcap"
    p.write_bytes(data[: last_chunk + 40])  # a crash while writing the last chunk
    r = resim.verify(p, jobs=1)
    assert r.truncated and r.max_deviation == 0.0 and r.compared > 50
    code, out, err = _cli(capsys, "replay", str(p), "--verify", "--jobs", "1")
    assert code == 1 and out == "" and "cut off" in err and "deviation| = 0 " in err
    # Training on it uses its prefix, and says so.
    code, out, err = _cli(capsys, "train", str(p), "--save-learner", str(tmp_path / "l.npz"))
    assert code == 0 and "updates" in out and err.startswith("teleop train: warning: ") and "cut off" in err
    SupervisedActorCritic.load(tmp_path / "l.npz")


def test_a_recording_cut_before_its_first_step_is_refused(recorded: Path, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    with open(recorded, "rb") as f:
        first_chunk = min(c.chunk_start_offset for c in make_reader(f).get_summary().chunk_indexes)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(recorded.read_bytes()[:first_chunk + 10])  # metadata and model, no step
    learner = tmp_path / "l.npz"
    code, out, err = _cli(capsys, "train", str(cut), "--save-learner", str(learner))
    assert code == 2 and "no complete control step" in err and not learner.exists()
    code, out, err = _cli(capsys, "run", "--supervisor", f"replay:{cut}", "--trials", "1",
                          "--out", str(tmp_path / "o"))
    assert code == 2 and "holds no recorded trial to replay" in err and not (tmp_path / "o").exists()


def test_recording_of_another_model_verifies_with_that_model(other_model: tuple[Path, Path]) -> None:
    scene, path = other_model
    with pytest.raises(RecordingError, match="different model"):
        resim.verify(path)
    assert resim.verify(path, scene, jobs=1).max_deviation == 0.0
    # The recording holds its MJCF: extract it and replay with it.
    out = scene.parent / "extracted"
    assert main(["inspect", str(path), "--extract-model", str(out)]) == 0
    assert (out / "board.xml").read_bytes() == (scene.parent / "board.xml").read_bytes()
    assert main(["replay", str(path), "--verify", "--model", str(out / "scene.xml"), "--jobs", "1"]) == 0
    with pytest.raises(RecordingError, match="exists already"):
        replay.extract_model(path, out)
    # A folder holding one of the files: refused before anything is written.
    partial = scene.parent / "partial"
    partial.mkdir()
    (partial / "board.xml").write_text("mine")
    with pytest.raises(RecordingError, match="board.xml' exists already"):
        replay.extract_model(path, partial)
    assert [p.name for p in partial.iterdir()] == ["board.xml"] and (partial / "board.xml").read_text() == "mine"
    with pytest.raises(RecordingError, match="is a file; give a folder"):
        replay.extract_model(path, partial / "board.xml")
    assert replay.model_sha256(replay.model_files(scene)) != replay.model_sha256(replay.model_files())


def test_model_files_follow_includes() -> None:
    files = replay.model_files()
    assert list(files)[0] == "scene.xml" and {"arm.xml", "board.xml"} <= set(files)
    changed = dict(files, **{"arm.xml": files["arm.xml"] + b" "})
    assert replay.model_sha256(changed) != replay.model_sha256(files)


# -- inspect --------------------------------------------------------------------------


def test_inspect_prints_a_summary(recorded: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _cli(capsys, "inspect", str(recorded))
    assert code == 0 and err == ""
    assert ": complete" in out.splitlines()[0]
    assert "2 finished: success 2" in out
    assert "100.0 % of steps active (ScriptedSupervisor)" in out
    assert "duration" in out and "seed          2" in out and "mujoco" in out and "scene.xml" in out
    assert "settings      " in out and "k_mode=auto" in out and "(in force when recording began)" in out


# -- a recorded person becomes a supervisor -----------------------------------------------


def test_replayed_supervisor_reproduces_the_recorded_trials(tmp_path: Path) -> None:
    path = tmp_path / "intermittent.mcap"
    cfg = SessionConfig(slot="middle", seed=4, k=0.5)
    _, original = run(RunConfig(session=cfg, supervisor="intermittent", trials=2, record=path), progress=False)
    sup = replay.replayed_supervisor(path)
    assert len(sup.trials) == 2
    flat = [a for t in sup.trials for a in t]
    assert any(a is None for a in flat) and any(a is not None for a in flat)
    _, again = run(RunConfig(session=cfg, supervisor=f"replay:{path}", trials=2), progress=False)
    assert [r.outcome for r in again] == [r.outcome for r in original]
    assert again == original  # steps, k, supervisor share, return: the same trials
    # A different seed draws another peg position: the same actions no longer fit exactly.
    _, other = run(RunConfig(session=SessionConfig(slot="middle", seed=99, k=0.5),
                             supervisor=f"replay:{path}", trials=1), progress=False)
    assert other[0] != original[0]


def test_a_browser_session_becomes_a_headless_regression_test(tmp_path: Path) -> None:
    """The web app's session (a MouseSupervisor inbox fed drag targets, settings changed
    from the panel, a trial reset by hand), recorded from its start as ``teleop serve
    --record DIR`` does, then run headless as ``teleop run --supervisor replay:FILE``:
    the same trials, bit for bit."""
    from teleop.supervisors import MouseSupervisor, waypoint_action

    now = [0.0]
    s = peg_session(SessionConfig(slot="lower", seed=8))
    mouse = MouseSupervisor(max_speed=s.task.sim.config.max_speed, workspace=s.task.sim.config.workspace,
                            clock=lambda: now[0])
    s.set_supervisor(mouse)
    path = start_recording(s, tmp_path / "browser.mcap")
    rng = np.random.default_rng(1)
    while len(s.results) < 3:
        obs = s.task.observe()
        _, a = waypoint_action(obs, s.task.geometry, s.task.sim.config)
        i = s.steps
        if i % 50 in range(45, 50):  # lets go and presses G (same grip): hold here, a takeover
            mouse.end_drag(1)
            if i % 50 == 45:
                mouse.set_grip(s.task.sim.grip >= 0.5)
        elif rng.random() < 0.9:  # the person drags where the scripted supervisor would go
            if not mouse.dragging:
                mouse.begin_drag(1)
            mouse.set_target(obs.gripper_xz + a[:2] / 4.0, client_id=1)
            if (s.task.sim.grip >= 0.5) != (a[2] >= 0.5):
                mouse.set_grip(a[2] >= 0.5)
        else:
            mouse.end_drag(1)  # lets go for a moment: the actor drives
        if i == 40:
            s.set_k_mode("slider")
            s.set_k(0.3)
        if i == 90:
            s.set_learning(False)
        if i == 120:
            s.set_learning(True)
            s.set_slot("middle")
        if len(s.results) == 1 and s.status().steps == i and 60 < s._trial_steps < 62:
            s.reset_trial()  # the reset button, mid-trial
        s.step()
        now[0] += s.task.sim.config.control_dt
    stop_recording(s)
    original = s.results
    assert [r.outcome for r in original][1] == "reset" and {r.slot for r in original} >= {"lower", "middle"}
    # Grip presses outside a drag took over (k = 0 at slider 0.3): the replay must repeat that too.
    presses = [st for st in replay.load(path).steps
               if st.a_super is not None and st.a_super[0] == st.a_super[1] == 0.0 and st.k == 0.0]
    assert len(presses) >= 3
    _, again = run(RunConfig(session=SessionConfig(slot="lower", seed=8), supervisor=f"replay:{path}",
                             trials=3), progress=False)
    assert again == original


def test_replayed_supervisor_returns_none_past_the_recording() -> None:
    a = np.array([0.1, 0.0, 1.0])
    sup = ReplayedSupervisor([[a, None]], ["upper"])
    assert sup.act(None) is None  # before the first reset
    sup.reset("upper")
    got = sup.act(None)
    assert np.array_equal(got, a) and got is not a
    assert sup.act(None) is None and sup.act(None) is None
    sup.reset("upper")
    assert sup.act(None) is None


# -- learning from recordings --------------------------------------------------------------


def test_actor_trained_only_from_recordings_succeeds_alone(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    files = []
    for part in range(2):  # 10 scripted trials in two recordings
        f = tmp_path / f"scripted{part}.mcap"
        run(RunConfig(session=SessionConfig(slot="upper", seed=part), trials=5, record=f), progress=False)
        files.append(str(f))
    learner = tmp_path / "learner.npz"
    code, out, _ = _cli(capsys, "train", *files, "--save-learner", str(learner))
    assert code == 0 and "10 trials" in out and learner.is_file()
    evaluation = RunConfig(session=SessionConfig(slot="upper", seed=7), trials=1, eval=True,
                           load_learner=learner)
    _, results = run(evaluation, progress=False)
    assert [r.outcome for r in results] == ["success"]
    assert all(r.k1_share == 1.0 and r.supervisor_active_share == 0.0 for r in results)
    # The untrained actor does not: the success comes from the recordings.
    fresh = tmp_path / "fresh.npz"
    peg_session(SessionConfig(slot="upper")).save_learner(fresh)
    _, untrained = run(RunConfig(session=SessionConfig(slot="upper", seed=7), trials=1, eval=True,
                                 load_learner=fresh), progress=False)
    assert untrained[0].outcome != "success"


def test_training_on_a_fresh_learners_recording_rebuilds_that_learner(tmp_path: Path) -> None:
    """A session that started from a fresh learner, learning every step: passing its recording
    through a fresh learner (aA recomputed, recorded aE, aS, k, r, s') repeats every update,
    so the result is the session's own learner bit for bit (terminal steps, s' included)."""
    path = tmp_path / "fresh.mcap"
    session, _ = run(RunConfig(session=SessionConfig(slot="upper", seed=6, k=0.3), supervisor="intermittent",
                               trials=2, record=path), progress=False)
    result = train_from([path], tmp_path / "l.npz")
    assert result.transitions == session.steps and result.trials == 2
    trained = SupervisedActorCritic.load(tmp_path / "l.npz")
    assert np.array_equal(trained.actor_weights, session.learner.actor_weights)
    assert np.array_equal(trained.critic_weights, session.learner.critic_weights)
    with pytest.raises(ConfigError):
        train_from([], tmp_path / "none.npz")


def test_an_annealed_step_is_rebuilt_from_the_recording(tmp_path: Path) -> None:
    """td_anneal counts trials learnt from: training on the recording counts them the same way and
    ends at the session's learner bit for bit, with the step already smaller in trials 2 and 3."""
    from dataclasses import replace

    from teleop.tasks.peg import PEG_LEARNER, PegSetup

    path = tmp_path / "annealed.mcap"
    setup = PegSetup(learner=replace(PEG_LEARNER, td_scale=0.5, td_anneal=(0.0, 2.0, 0.2)))
    session, _ = run(RunConfig(session=SessionConfig(slot="middle", seed=4, k=0.5), setup=setup, trials=3,
                               record=path), progress=False)
    assert session.learner.trials_learnt == 3 and session.learner.td_scale_now() == pytest.approx(0.1)
    train_from([path], tmp_path / "l.npz")
    trained = SupervisedActorCritic.load(tmp_path / "l.npz")
    assert trained.config.td_anneal == (0.0, 2.0, 0.2) and trained.trials_learnt == 3
    assert np.array_equal(trained.actor_weights, session.learner.actor_weights)
    assert np.array_equal(trained.critic_weights, session.learner.critic_weights)
    plain, _ = run(RunConfig(session=SessionConfig(slot="middle", seed=4, k=0.5),
                             setup=replace(setup, learner=replace(setup.learner, td_anneal=None)), trials=3),
                   progress=False)
    assert not np.array_equal(plain.learner.actor_weights, session.learner.actor_weights)  # the anneal acted
    assert resim.verify(path).max_deviation == 0.0


# -- browser playback (teleop replay FILE --serve) -------------------------------------------

_PEG_JS = """(name) => {
  const o = window.__viserMutable.nodeRefFromName[name];
  if (!o) return null;
  let out = null;
  o.traverse(c => {
    if (out === null && c.isInstancedMesh && c.count > 0) {
      const m = c.matrix.clone();
      c.getMatrixAt(0, m);  // the body's pose in the scene's (z-up) frame
      out = [m.elements[12], m.elements[13], m.elements[14]];
    }
  });
  return out;
}"""


def test_playback_in_a_real_browser(tmp_path: Path, open_viewer) -> None:
    import mujoco

    from web.playback import PlaybackApp

    s = peg_session(SessionConfig(slot="upper", seed=0))
    s.set_supervisor(ScriptedSupervisor(s.task.geometry, s.task.sim.config))
    path = start_recording(s, tmp_path / "play.mcap")
    first = s.run_trial()
    for _ in range(30):
        s.step()
    stop_recording(s)
    app = PlaybackApp(replay.load(path), port=0, env_map=False, shadows=False)
    app.start()
    try:
        assert app.n == first.steps + 30 and app.bars_valid == app.n
        v = open_viewer(app)
        page = v.page
        wait_until(lambda: "Step 1 / " in page.inner_text("body"), timeout=20)
        names = v.node_names()
        assert "/playback/bars" in names and "/bodies/peg/group0" in names and "/playback/slot_marker" in names
        peg = mujoco.mj_name2id(app.model, mujoco.mjtObj.mjOBJ_BODY, "peg")

        def expected(i: int) -> np.ndarray:
            d = mujoco.MjData(app.model)
            d.qpos[:] = app._start_qpos[i]
            mujoco.mj_forward(app.model, d)
            return d.xpos[peg].copy()

        def shown() -> np.ndarray | None:
            p = page.evaluate(_PEG_JS, "/bodies/peg/group0")
            return None if p is None else np.array(p)

        def shows(step: int) -> bool:
            pose = shown()  # read once: the page may be between frames
            return pose is not None and bool(np.allclose(pose, expected(step), atol=1e-5))

        wait_until(lambda: shows(0), timeout=20)
        # Scrub with the timeline slider: End, then back into trial 1 with the peg in its slot.
        slider = page.get_by_role("slider").first
        slider.focus()
        slider.press("End")
        wait_until(lambda: app.index == app.n - 1, timeout=20)
        wait_until(lambda: "trial 1 ends: success" in page.inner_text("body"), timeout=20)  # events so far
        back = 30 + 5
        for i in range(1, back + 1):
            # One step per press. Presses sent faster than the page redraws the slider can
            # land on its old value (seen with the machine loaded): wait for each.
            page.keyboard.press("ArrowLeft")
            wait_until(lambda i=i: app.index == app.n - 1 - i, timeout=20)
        target = app.n - 1 - back
        assert expected(target)[0] > expected(0)[0] + 0.05  # carried to the board: a distinct state
        wait_until(lambda: shows(target), timeout=20)
        wait_until(lambda: f"Step {target + 1} / {app.n}" in page.inner_text("body"), timeout=20)
        assert f"k = {app.rs.steps[target].k:.3f}" in page.inner_text("body")
        text = page.inner_text("body")
        assert "trial 1 ends" not in text and "trial 1 starts" in text  # not yet, at this step
        assert "ended: success" in text
        # Play and pause from the page.
        page.get_by_role("button", name="Play").click()
        wait_until(lambda: app.playing and app.index > target, timeout=20)
        page.get_by_role("button", name="Pause").click()
        wait_until(lambda: not app.playing, timeout=20)
        stopped = app.index
        time.sleep(0.3)
        assert app.index == stopped
        # The page says so (it kept saying "playing" until the next step was drawn).
        wait_until(lambda: f"Step {stopped + 1} / {app.n} · session t" in page.inner_text("body")
                   and "paused" in page.inner_text("body"), timeout=20)
    finally:
        app.stop()


def test_playback_of_a_recording_begun_mid_trial_counts_from_the_trials_start(tmp_path: Path) -> None:
    """The record toggle pressed 1.5 s into a trial: playback says 1.50 s in, not 0."""
    from web.playback import PlaybackApp

    s = peg_session(SessionConfig(slot="upper", seed=0))
    s.set_supervisor(ScriptedSupervisor(s.task.geometry, s.task.sim.config))
    for _ in range(30):
        s.step()
    path = start_recording(s, tmp_path / "mid.mcap")
    s.record_event("operator_change", client_id=None, previous=0)
    s.run_trial()  # the rest of trial 1
    stop_recording(s)
    app = PlaybackApp(replay.load(path), port=0, env_map=False, shadows=False)
    try:
        st = app.rs.steps[0]
        assert st.trial == 1 and st.t == pytest.approx(1.5)
        assert "1.50 s in" in app._status(st, 0)
        app.play()
        assert "playing (1x)" in app.status_md.content
        app.set_speed(0.25)
        app.pause()  # the status says so at once, not at the next step drawn
        assert "paused (0.25x)" in app.status_md.content
        assert "operator: none (the operator's page left)" in app._events(st.t)
        assert int(app.slider.value) == 1  # numbered as the status's "Step 1 / n"
        assert app.slot_marker.slot == "upper" and app.slot_marker.arrow.visible  # the chosen slot, marked
    finally:
        app.stop()


def test_bench_replay_reports_both_ratios(tmp_path: Path) -> None:
    r = bench_replay(trials=1, repeats=1, verify_trials=1, verify_repeats=2, directory=tmp_path)
    assert r["max_deviation"] == 0.0 and r["steps"] > 100
    for key in ("recording_ratio", "cpu_ratio", "verify_speed_1", "verify_speed_all", "verify_speed_cpu",
                "physics_speed_cpu", "physics_speed_all", "writer_us", "verify_read_ms"):
        assert math.isfinite(r[key]) and r[key] > 0, key
    assert r["verify_speed_all_best"] >= r["verify_speed_all"] and r["verify_speed_1_best"] >= r["verify_speed_1"]
    assert r["physics_speed_all_best"] >= r["physics_speed_all"]  # NaN (another trajectory) fails here too
    # NaN would mean the physics-only pass did not simulate the same trajectory; the
    # value itself is a difference of two short CPU times, noisy on a busy machine.
    assert math.isfinite(r["controller_share"]) and r["controller_share"] < 1.0
