"""Recordings that Foxglove shows: wall-clock log times, the scene in Foxglove's published schemas,
read by the TypeScript mcap reader as well as the Python one.

The published schemas and the TypeScript reader come from npm (``tests/node/package.json``,
exact versions and hashes in its lock file), installed with ``npm ci`` into ``build/npm``
once and reused while the lock file is unchanged. Without node and npm these tests fail
(``scripts/test`` installs Debian's ``nodejs`` and ``npm``).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
import tomllib
from importlib.metadata import distribution, version
from pathlib import Path
from typing import Any

import jsonschema
import mujoco
import numpy as np
import pytest
from mcap.reader import make_reader

import teleop
from teleop.recording import CHANNEL_FIELDS, CHANNEL_SCHEMAS, read_recording
from teleop.recording.foxglove import (FOXGLOVE_SCHEMAS_VERSION, SCENE_CHANNELS, TARGET_SITES, TF_PERIOD,
                                      foxglove_schema)
from teleop.recording.session import start_recording, stop_recording
from teleop.session import SessionConfig
from teleop.supervisors import ScriptedSupervisor
from teleop.tasks.peg import peg_session
from teleop.verify import verify

ROOT = Path(__file__).resolve().parent.parent
NODE_DIR = ROOT / "tests" / "node"
NPM_DIR = ROOT / "build" / "npm"
FORMAT1 = ROOT / "tests" / "data" / "format1.mcap"


@pytest.fixture(scope="session")
def node_modules() -> Path:
    """``build/npm`` with the lock file's packages installed (``npm ci``, once per lock file)."""
    for tool in ("node", "npm"):
        if shutil.which(tool) is None:
            pytest.fail(f"{tool} is not installed; scripts/test installs Debian's nodejs and npm")
    lock = (NODE_DIR / "package-lock.json").read_bytes()
    NPM_DIR.mkdir(parents=True, exist_ok=True)
    stamp = NPM_DIR / "node_modules" / ".teleop-lock"
    if not (stamp.is_file() and stamp.read_bytes() == lock):
        for name in ("package.json", "package-lock.json"):
            shutil.copyfile(NODE_DIR / name, NPM_DIR / name)
        proc = subprocess.run(["npm", "ci", "--no-audit", "--no-fund", "--loglevel=error"], cwd=NPM_DIR,
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, f"npm ci failed:\n{proc.stdout}\n{proc.stderr}"
        stamp.write_bytes(lock)
    for name in ("read_mcap.js", "dump_schemas.js"):
        shutil.copyfile(NODE_DIR / name, NPM_DIR / name)
    return NPM_DIR


def _node(npm_dir: Path, script: str, *args: str) -> Any:
    proc = subprocess.run(["node", script, *args], cwd=npm_dir, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


@pytest.fixture(scope="session")
def published(node_modules: Path) -> dict[str, Any]:
    """``{"version", "schemas": {name: schema}}`` as the npm package publishes them."""
    return _node(node_modules, "dump_schemas.js", "FrameTransforms", "SceneUpdate")


@pytest.fixture(scope="module")
def session_file(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, int]:
    """A scripted session of three trials, the last to another slot; with the wall clock around it."""
    path = tmp_path_factory.mktemp("fox") / "session.mcap"
    s = peg_session(SessionConfig(slot="upper", seed=3))
    s.set_supervisor(ScriptedSupervisor(s.task.geometry, s.task.sim.config))
    before = time.time_ns()
    start_recording(s, path)
    s.run_trial()
    s.update(slot="middle")  # from the next trial to begin: the third
    s.run_trial()
    s.run_trial()
    stop_recording(s)
    return path, before, time.time_ns()


def _messages(path: Path) -> dict[str, list[tuple[Any, Any, dict[str, Any]]]]:
    """Per topic: (schema, message, decoded JSON), read with the mcap library alone."""
    out: dict[str, list[tuple[Any, Any, dict[str, Any]]]] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((schema, message, json.loads(message.data)))
    return out


def _validator(schema: dict[str, Any]) -> jsonschema.protocols.Validator:
    cls = jsonschema.validators.validator_for(schema, default=jsonschema.Draft202012Validator)
    cls.check_schema(schema)
    return cls(schema)


def test_vendored_schemas_are_the_published_ones(published: dict[str, Any]) -> None:
    assert published["version"] == FOXGLOVE_SCHEMAS_VERSION
    for name, schema in published["schemas"].items():
        assert json.loads(foxglove_schema(name)) == schema, name


def test_scene_channels_validate_against_foxglove_schemas(session_file: tuple[Path, int, int],
                                                          published: dict[str, Any]) -> None:
    msgs = _messages(session_file[0])
    assert set(msgs) == set(CHANNEL_FIELDS) | set(SCENE_CHANNELS)
    for topic, schema_name in SCENE_CHANNELS.items():
        check = _validator(published["schemas"][schema_name.removeprefix("foxglove.")])
        assert msgs[topic], topic
        for schema, message, data in msgs[topic]:
            assert schema.name == schema_name and schema.encoding == "jsonschema"
            assert json.loads(schema.data) == published["schemas"][schema_name.removeprefix("foxglove.")]
            check.validate(data)
    # The project's own channels against the schemas they carry, with a full validator too.
    for topic in CHANNEL_FIELDS:
        check = _validator(CHANNEL_SCHEMAS[topic])
        for schema, _message, data in msgs[topic]:
            assert json.loads(schema.data) == CHANNEL_SCHEMAS[topic]
            check.validate(data)


def test_a_message_that_breaks_the_schema_is_caught(published: dict[str, Any]) -> None:
    """The validation above can fail: Foxglove's schema refuses a transform without its rotation."""
    check = _validator(published["schemas"]["FrameTransforms"])
    bad = {"transforms": [{"timestamp": {"sec": 1, "nsec": 0}, "parent_frame_id": "world", "child_frame_id": "peg",
                           "translation": {"x": 0.0, "y": 0.0, "z": 0.0}}]}
    with pytest.raises(jsonschema.ValidationError, match="rotation"):
        check.validate(bad)
    events = _validator(CHANNEL_SCHEMAS["/events"])
    with pytest.raises(jsonschema.ValidationError, match="outcome"):
        events.validate({"t": 0.0, "kind": "trial_end", "slot": "upper"})
    with pytest.raises(jsonschema.ValidationError, match="where"):
        events.validate({"t": 0.0, "kind": "note", "where": 1})


def test_log_times_are_the_wall_clock_and_t_stays_in_the_messages(session_file: tuple[Path, int, int]) -> None:
    path, before, after = session_file
    rec = read_recording(path)
    origin = rec.log_time_origin_ns
    assert before <= origin <= after  # a fresh session: its time 0 is when recording began
    assert rec.format_version == 2
    for m in rec.messages:
        if m.channel in CHANNEL_FIELDS:  # the Foxglove channels carry no t (their stamps: below)
            assert m.log_time_ns == origin + round(m.data["t"] * 1e9), m.channel
    with open(path, "rb") as f:
        stats = make_reader(f).get_summary().statistics
    assert stats.message_start_time == origin
    for topic in SCENE_CHANNELS:  # the scene's stamps are its log times
        for _schema, message, data in _messages(path)[topic]:
            stamps = [e["timestamp"] for e in data.get("entities", []) + data.get("transforms", [])
                      + data.get("deletions", [])]
            assert stamps and all(s["sec"] * 10**9 + s["nsec"] == message.log_time for s in stamps)


def test_the_scene_shows_the_arm_peg_and_board_moving_and_the_target(session_file: tuple[Path, int, int]) -> None:
    path = session_file[0]
    rec = read_recording(path)
    msgs = _messages(path)
    (_, _, scene), = msgs["/scene"]
    frames = {e["frame_id"] for e in scene["entities"]}
    ids = {e["id"] for e in scene["entities"]}
    assert {"board", "stand", "peg", "upper_arm", "forearm", "wrist", "hand", "left_finger", "right_finger"} <= ids
    assert all(e["frame_locked"] for e in scene["entities"])
    board = next(e for e in scene["entities"] if e["id"] == "board")
    assert board["frame_id"] == "world" and len(board["cubes"]) == 12  # walls, bars and chamfers
    # Transforms with a /state every TF_PERIOD of session time and after every reset; every moving frame in each.
    tfs = msgs["/tf"]
    states = {m.log_time_ns: m for m in rec.states}
    tf_times = [m.log_time for _, m, _ in tfs]
    assert set(tf_times) <= set(states) and tf_times == sorted(tf_times)
    gaps = np.diff(tf_times) / 1e9
    assert gaps.max() <= TF_PERIOD + 0.05 + 1e-9 and len(tfs) >= len(rec.states) * 0.05 / TF_PERIOD
    resets = [m.log_time_ns for m in rec.inputs if m.data["reset"]]
    dt_ns = round(rec.metadata["control_dt"] * 1e9)
    assert {t + dt_ns for t in resets} <= set(tf_times)  # the state after each reset: the jump where it is
    moving = frames - {"world"}
    assert all({t["child_frame_id"] for t in d["transforms"]} == moving for _, _, d in tfs)
    # The peg's frame is where its free joint puts it (qpos[5:8] after the arm and fingers).
    sim = peg_session(SessionConfig()).task.sim
    adr = sim._peg_qadr
    for (_, msg, d), st in zip(tfs, [states[t] for t in tf_times]):
        peg = next(t for t in d["transforms"] if t["child_frame_id"] == "peg")
        tr, q = peg["translation"], st.data["qpos"]
        assert [tr["x"], tr["y"], tr["z"]] == pytest.approx(q[adr:adr + 3], abs=1e-12)
    path_xz = np.array([[t["translation"]["x"], t["translation"]["z"]] for _, _, d in tfs
                        for t in d["transforms"] if t["child_frame_id"] == "peg"])
    assert np.ptp(path_xz[:, 0]) > 0.2  # carried from the stand into the board
    # The target: one marker per slot in force, at its site.
    targets = [(m.log_time, d) for _, m, d in msgs["/scene/target"]]
    slots = [m.data["slot"] for m in rec.inputs]
    assert slots[0] == "upper" and slots[-1] == "middle"
    assert [d["entities"][0]["metadata"][0]["value"] for _, d in targets] == ["upper", "middle"]
    m = sim.model
    for _, d in targets:
        ent = d["entities"][0]
        slot = ent["metadata"][0]["value"]
        site = m.site(TARGET_SITES[slot]).id
        mujoco.mj_kinematics(m, sim.data)
        tip = ent["arrows"][0]["pose"]["position"]
        length = ent["arrows"][0]["shaft_length"] + ent["arrows"][0]["head_length"]
        assert [tip["x"] + length, tip["y"], tip["z"]] == pytest.approx(sim.data.site_xpos[site].tolist())
        assert slot in ent["texts"][0]["text"]
    first_middle = next(m.log_time_ns for m in rec.inputs if m.data["slot"] == "middle")
    assert targets[1][0] == first_middle


def test_the_typescript_reader_reads_what_the_python_reader_reads(session_file: tuple[Path, int, int],
                                                                 node_modules: Path) -> None:
    path = session_file[0]
    ts = _node(node_modules, "read_mcap.js", str(path))
    rec = read_recording(path)
    assert ts["streamed"]["done"] and ts["streamed"]["channels"] == sorted(rec.channels)
    assert ts["streamed"]["records"]["Message"] == len(rec.messages)
    idx = ts["indexed"]
    assert idx["messageCount"] == len(rec.messages)
    assert sorted(idx["metadata"]) == ["initial_state", "parameters", "teleop"]
    assert set(idx["attachments"]) == set(rec.attachments)
    for topic, msgs in rec.channels.items():
        t = idx["topics"][topic]
        assert t["count"] == t["parsed"] == len(msgs), topic
        assert int(t["first"]) == min(m.log_time_ns for m in msgs) and int(t["last"]) == max(m.log_time_ns for m in msgs)
        assert t["messageEncoding"] == "json" and t["encoding"] == "jsonschema"
    assert {t: idx["topics"][t]["schema"] for t in SCENE_CHANNELS} == dict(SCENE_CHANNELS)
    assert int(idx["messageStartTime"]) == rec.log_time_origin_ns


def test_a_recording_of_format_1_still_reads_and_replays() -> None:
    """Made by teleop before log times were wall clock: log time = session time, no scene channels."""
    rec = read_recording(FORMAT1)
    assert rec.format_version == 1 and rec.log_time_origin_ns == 0
    assert [m.log_time_ns for m in rec.inputs] == [round(m.data["t"] * 1e9) for m in rec.inputs]
    result = verify(FORMAT1, jobs=1)
    assert result.max_deviation == 0.0 and result.steps == len(rec.inputs) > 100


def test_the_distribution_name_is_one_pypi_does_not_have_for_another_project() -> None:
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert meta["name"] == teleop.DISTRIBUTION == "teleop-sac"
    assert version(teleop.DISTRIBUTION) == teleop.__version__ == meta["version"]
    scripts = {ep.name: ep.value for ep in distribution(teleop.DISTRIBUTION).entry_points
               if ep.group == "console_scripts"}
    assert scripts["teleop"] == "teleop.cli:main"  # the command keeps its name


def test_the_drawn_geometry_is_where_mujoco_puts_it(session_file: tuple[Path, int, int]) -> None:
    """Each cube and cylinder, placed by its entity's frame at a recorded step, is at its geom's MuJoCo pose."""
    path = session_file[0]
    msgs = _messages(path)
    (_, _, scene), = msgs["/scene"]
    rec = read_recording(path)
    _, tf_msg, tf_data = msgs["/tf"][len(msgs["/tf"]) // 2]  # mid-session: the arm carries the peg
    i = next(k for k, m in enumerate(rec.states) if m.log_time_ns == tf_msg.log_time)
    tf = {t["child_frame_id"]: t for t in tf_data["transforms"]}
    sim = peg_session(SessionConfig()).task.sim  # visual geoms in: the drawn ones
    m, d = sim.model, sim.data
    d.qpos[:] = rec.states[i].data["qpos"]
    mujoco.mj_kinematics(m, d)

    def world(frame: str, pose: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        p = np.array([pose["position"][k] for k in "xyz"])
        q = np.array([pose["orientation"][k] for k in "wxyz"])
        if frame == "world":
            return p, q
        t = tf[frame]
        tp = np.array([t["translation"][k] for k in "xyz"])
        tq = np.array([t["rotation"][k] for k in "wxyz"])
        out_p, out_q = np.zeros(3), np.zeros(4)
        mujoco.mju_rotVecQuat(out_p, p, tq)
        mujoco.mju_mulQuat(out_q, tq, q)
        return tp + out_p, out_q

    drawn = []
    for e in scene["entities"]:
        for prim in e["cubes"] + e["cylinders"]:
            p, q = world(e["frame_id"], prim["pose"])
            drawn.append((e["id"], np.round(p, 9).tolist(), np.abs(np.round(q, 9)).tolist()))
    expected = []
    for g in range(m.ngeom):
        kind = int(m.geom_type[g])
        if m.geom_group[g] < 3 and kind in (mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CYLINDER,
                                            mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_PLANE):
            q = np.zeros(4)
            mujoco.mju_mat2Quat(q, d.geom_xmat[g])
            p = d.geom_xpos[g].copy()
            if kind == mujoco.mjtGeom.mjGEOM_PLANE:
                p[2] -= 0.001  # drawn as a slab below the plane
            body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g])
            expected.append((body, np.round(p, 9).tolist(), np.abs(np.round(q, 9)).tolist()))
    assert len(drawn) == len(expected) == 27  # floor, pedestal, 3 joint caps, 3 links, palm, 2 pads, 12 board, 3 stand, peg
    for (eb, ep, eq), (db, dp, dq) in zip(sorted(expected), sorted(drawn)):
        assert eb == db
        assert dp == pytest.approx(ep, abs=1e-7) and dq == pytest.approx(eq, abs=1e-7)
