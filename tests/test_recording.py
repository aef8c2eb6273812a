"""Tests for teleop.recording: writer thread, crash safety, tolerant reader, bad files."""

from __future__ import annotations

import errno
import io
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

import teleop
from importlib.metadata import version

from teleop.bench import bench_recording_overhead
from teleop.errors import ConfigError, RecordingError
from teleop.recording import (
    CHANNEL_FIELDS,
    CHANNEL_SCHEMAS,
    EVENT_FIELDS,
    EVENT_KINDS,
    FORMAT_VERSION,
    Recorder,
    Recording,
    read_recording,
    session_filename,
    summarize,
)
from teleop.recording import writer as recmod

META = {"model_sha256": "ab" * 32, "seed": 7, "learner": {"alpha": 0.1, "sigma": [0.1, 0.2]}}
ATTACH = {"scene.xml": b"<mujoco><worldbody/></mujoco>", "arm.xml": b"<mujoco/>" * 50}


def _random_floats(rng: np.random.Generator, n: int) -> np.ndarray:
    """Finite float64 values with arbitrary bit patterns (subnormals, huge, tiny, -0.0)."""
    bits = rng.integers(0, 2**63, size=4 * n, dtype=np.int64) * rng.choice([1, -1], size=4 * n)
    x = bits.view(np.float64)
    return x[np.isfinite(x)][:n]


def _write_session(path: Path, n_steps: int = 60, *, chunk_size: int = 1 << 20,
                   seed: int = 0) -> dict[str, Any]:
    """Record a small fake session; return what was given, for comparison."""
    rng = np.random.default_rng(seed)
    state0 = _random_floats(rng, 40)
    sent: dict[str, list[dict[str, Any]]] = {topic: [] for topic in CHANNEL_FIELDS}
    created_ns = time.time_ns()
    with Recorder(path, metadata=META, attachments=ATTACH, initial_state=state0,
                  chunk_size=chunk_size) as rec:
        rec.event(0.0, "trial_start", trial=0, slot="upper")
        sent["/events"].append({"t": 0.0, "kind": "trial_start", "trial": 0, "slot": "upper"})
        for i in range(n_steps):
            t = i * 0.05
            a = _random_floats(rng, 3)
            m_in = {"step": i, "a": a, "reset": i == 0, "slot": "upper"}
            m_step = {"s": rng.standard_normal(3), "aS": None if i % 3 else rng.standard_normal(3),
                      "aA": rng.standard_normal(3), "aE": rng.standard_normal(3), "k": float(i % 2),
                      "a": a, "r": -1.0, "delta": float(rng.standard_normal()),
                      "supervisor_active": i % 3 == 0, "step": i}
            m_state = {"qpos": rng.standard_normal(12), "qvel": rng.standard_normal(11)}
            rec.inputs(t, m_in)
            rec.step(t, m_step)
            rec.state(t, m_state)
            for topic, m in (("/inputs", m_in), ("/step", m_step), ("/state", m_state)):
                sent[topic].append({"t": t, **{k: v.tolist() if isinstance(v, np.ndarray) else v
                                               for k, v in m.items()}})
        t_end = n_steps * 0.05
        rec.event(t_end, "trial_end", outcome="success", slot="upper", trial=0)
        sent["/events"].append({"t": t_end, "kind": "trial_end", "outcome": "success", "slot": "upper",
                                "trial": 0})
    return {"state0": state0, "sent": sent, "created_ns": created_ns}


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any], Recording]:
    """A finished recording split into many small chunks."""
    path = tmp_path_factory.mktemp("ref") / "ref.mcap"
    given = _write_session(path, n_steps=80, chunk_size=3000)
    return path, given, read_recording(path)


# ---------------------------------------------------------------- round trip


def test_round_trip_is_exact(reference: tuple[Path, dict[str, Any], Recording]) -> None:
    path, given, rec = reference
    assert not rec.truncated
    assert rec.format_version == FORMAT_VERSION
    assert rec.metadata == META
    assert rec.model_sha256 == META["model_sha256"]
    assert rec.attachments == ATTACH
    assert rec.initial_state.dtype == np.float64
    assert rec.initial_state.tobytes() == given["state0"].tobytes()  # bit for bit
    for key in ("teleop_version", "mujoco_version", "mcap_version", "numpy_version", "python_version"):
        assert rec.software[key], key
    assert rec.software["mcap_version"] == "1.6.0"
    for topic, sent in given["sent"].items():
        got = [m.data for m in rec.channels[topic]]
        assert got == sent, topic
        assert [m.sequence for m in rec.channels[topic]] == list(range(len(sent)))
    # /inputs floats survive bit for bit (re-simulation depends on it).
    a_sent = np.array([m["a"] for m in given["sent"]["/inputs"]])
    a_got = np.array([m.data["a"] for m in rec.inputs])
    assert a_got.tobytes() == a_sent.tobytes()
    # Log times are the wall clock: the origin (Unix epoch, when the recorder started) plus the session time.
    origin = rec.log_time_origin_ns
    assert abs(origin - given["created_ns"]) < 60e9
    assert [m.log_time_ns - origin for m in rec.inputs] == [round(i * 0.05 * 1e9) for i in range(80)]
    assert rec.software["teleop_version"] == teleop.__version__ == version(teleop.DISTRIBUTION)
    assert len(rec.messages) == sum(len(v) for v in rec.channels.values())


def test_readable_by_the_mcap_library_alone(reference: tuple[Path, dict[str, Any], Recording]) -> None:
    path, given, _ = reference
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.chunk_count > 5  # the small chunk size made many chunks
        topics = {ch.topic: ch for ch in summary.channels.values()}
        assert set(topics) == set(CHANNEL_FIELDS)
        for ch in topics.values():
            assert ch.message_encoding == "json"
            schema = summary.schemas[ch.schema_id]
            assert schema.encoding == "jsonschema"
            doc = json.loads(schema.data)
            assert doc["$schema"] == "https://json-schema.org/draft/2020-12/schema"
            assert doc == CHANNEL_SCHEMAS[ch.topic]
        n = 0
        for _schema, channel, message in reader.iter_messages():
            _validate(json.loads(message.data), CHANNEL_SCHEMAS[channel.topic])
            n += 1
        assert n == summary.statistics.message_count
        names = {m.name for m in reader.iter_metadata()}
        assert names == {"teleop", "parameters", "initial_state"}
        assert {a.name: a.data for a in reader.iter_attachments()} == ATTACH


def _validate(obj: Any, schema: dict[str, Any]) -> None:
    """Check the subset of jsonschema the channel schemas use (type, items, required, ...)."""
    types = schema.get("type")
    if types is not None:
        types = [types] if isinstance(types, str) else types
        py = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None),
              "integer": int, "number": (int, float)}
        ok = any(isinstance(obj, py[t]) and not (t in ("integer", "number") and isinstance(obj, bool))
                 for t in types)
        assert ok, (obj, types)
    if "enum" in schema:
        assert obj in schema["enum"]
    if isinstance(obj, dict):
        for key in schema.get("required", []):
            assert key in obj, key
        props = schema.get("properties", {})
        if schema.get("additionalProperties") is False:
            assert set(obj) <= set(props), set(obj) - set(props)
        for key, value in obj.items():
            if key in props:
                _validate(value, props[key])
    if isinstance(obj, list) and "items" in schema:
        for value in obj:
            _validate(value, schema["items"])


def test_reading_some_topics_only(reference: tuple[Path, dict[str, Any], Recording]) -> None:
    path, _, full = reference
    part = read_recording(path, topics={"/state", "/events"})
    assert part.inputs == [] and part.steps == []
    assert part.states == full.states and part.events == full.events
    assert part.messages == [m for m in full.messages if m.channel in ("/state", "/events")]
    assert part.metadata == full.metadata and part.attachments == full.attachments


def test_channel_fields_document_every_schema() -> None:
    for topic, fields in CHANNEL_FIELDS.items():
        schema = CHANNEL_SCHEMAS[topic]
        extra = EVENT_FIELDS if topic == "/events" else ()
        assert set(schema["properties"]) == {f.name for f in fields + extra} | {"nonfinite"}
        assert all(f.doc for f in fields + extra)
        assert all(p["description"] for p in schema["properties"].values())
        assert schema["additionalProperties"] is False  # every field is described, /events' too
    assert {"trial_start", "trial_end", "k_change", "settings", "operator_change", "nonfinite", "note"} == set(EVENT_KINDS)


def test_message_is_copied_when_queued(tmp_path: Path) -> None:
    path = tmp_path / "copy.mcap"
    qpos = np.zeros(4)
    with Recorder(path, metadata={}, attachments={}, initial_state=np.zeros(2)) as rec:
        rec.state(0.0, {"qpos": qpos, "qvel": [0.0]})
        qpos[:] = 9.0  # the caller reuses its buffers right away
    assert read_recording(path).states[0].data["qpos"] == [0.0] * 4


def test_nonfinite_values_are_marked_and_reported(tmp_path: Path) -> None:
    path = tmp_path / "nan.mcap"
    with Recorder(path, metadata={}, attachments={}, initial_state=np.zeros(2)) as rec:
        rec.step(0.0, {"s": [0.0, 0.0, 0.0], "aS": None, "aA": [np.nan, 0.0], "aE": [0.0], "k": 1.0,
                       "a": [0.0], "r": -1.0, "delta": np.float64(np.inf), "supervisor_active": False})
        rec.state(0.05, {"qpos": np.array([1.0, -np.inf]), "qvel": [0.0]})
        rec.state(0.10, {"qpos": [1e308, 1e308], "qvel": [0.0]})  # sum overflows, values finite
    rec2 = read_recording(path)
    step = rec2.steps[0].data
    assert step["nonfinite"] is True and step["delta"] is None and step["aA"] == [None, 0.0]
    assert rec2.states[0].data["qpos"] == [1.0, None] and rec2.states[0].data["nonfinite"] is True
    assert "nonfinite" not in rec2.states[1].data
    events = [m.data for m in rec2.events]
    assert [e["kind"] for e in events] == ["nonfinite", "nonfinite"]
    assert events[0]["channel"] == "/step" and sorted(events[0]["fields"]) == ["aA", "delta"]
    assert events[1]["channel"] == "/state" and events[1]["fields"] == ["qpos"]
    assert summarize(rec2)["nonfinite"] == 2


def _control_step_args(rng: np.random.Generator, i: int) -> dict[str, Any]:
    """One session-like control step, as numpy arrays and numpy scalars (the session's types)."""
    return {"step": i, "trial": 1 + i // 4, "reset": i % 4 == 0, "slot": None if i == 5 else "lower",
            "a": _random_floats(rng, 3), "s": rng.standard_normal(3),
            "a_super": None if i % 3 else rng.standard_normal(3), "a_actor": rng.standard_normal(3),
            "a_explore": rng.standard_normal(3), "k": np.float64(i % 3 / 2), "r": -1.0 - i % 2,
            "delta": float(rng.standard_normal()), "supervisor_active": np.bool_(i % 3 == 0),
            "qpos": _random_floats(rng, 12), "qvel": rng.standard_normal(11)}


def _three_calls(rec: Recorder, t: float, t_after: float, v: dict[str, Any]) -> None:
    """What the session recorded per step before ``control_step``: three validated messages."""
    rec.inputs(t, {"step": v["step"], "a": v["a"], "reset": v["reset"], "slot": v["slot"], "trial": v["trial"]})
    rec.step(t, {"step": v["step"], "trial": v["trial"], "s": v["s"], "aS": v["a_super"], "aA": v["a_actor"],
                 "aE": v["a_explore"], "k": v["k"], "a": v["a"], "r": v["r"], "delta": v["delta"],
                 "supervisor_active": v["supervisor_active"]})
    rec.state(t_after, {"step": v["step"], "qpos": v["qpos"], "qvel": v["qvel"]})


def _channel_payloads(path: Path) -> dict[str, list[tuple[int, int, bytes]]]:
    """(log time, sequence, JSON bytes) per topic, read with the mcap library alone."""
    out: dict[str, list[tuple[int, int, bytes]]] = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((message.log_time, message.sequence, message.data))
    return out


def test_control_step_writes_what_the_three_calls_write(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    steps = [_control_step_args(rng, i) for i in range(12)]
    steps[7]["a"][1] = np.nan  # non-finite values take the same path too
    steps[9]["qpos"][0] = -np.inf
    for path, fast in ((tmp_path / "fast.mcap", True), (tmp_path / "three.mcap", False)):
        with Recorder(path, metadata={}, attachments={}, initial_state=np.zeros(2),
                      log_time_origin_ns=1_800_000_000 * 10**9) as rec:
            for v in steps:
                t = v["step"] * 0.05
                if fast:
                    rec.control_step(t, t + 0.05, **v)
                else:
                    _three_calls(rec, t, t + 0.05, v)
    fast, three = _channel_payloads(tmp_path / "fast.mcap"), _channel_payloads(tmp_path / "three.mcap")
    assert fast == three  # same messages, field order and number formatting included
    assert len(fast["/inputs"]) == len(fast["/step"]) == len(fast["/state"]) == 12
    assert len(fast["/events"]) == 3  # nonfinite: /inputs and /step of step 7, /state of step 9


def test_control_step_copies_and_marks_nonfinite(tmp_path: Path) -> None:
    path = tmp_path / "fastnan.mcap"
    v = _control_step_args(np.random.default_rng(0), 0)
    v["a"] = np.array([0.1, np.nan, 1.0])
    v["delta"] = np.float64(np.inf)
    qpos = v["qpos"]
    with Recorder(path, metadata={}, attachments={}, initial_state=np.zeros(2)) as rec:
        rec.control_step(0.0, 0.05, **v)
        qpos[:] = 9.0  # the session reuses MuJoCo's buffers at once
    got = read_recording(path)
    assert got.states[0].data["qpos"] != [9.0] * len(qpos) and "nonfinite" not in got.states[0].data
    assert got.inputs[0].data["a"] == [0.1, None, 1.0] and got.inputs[0].data["nonfinite"] is True
    step = got.steps[0].data
    assert step["nonfinite"] is True and step["delta"] is None and step["a"] == [0.1, None, 1.0]
    events = [m.data for m in got.events]
    assert [(e["kind"], e["channel"], sorted(e["fields"]), e["sequence"]) for e in events] == [
        ("nonfinite", "/inputs", ["a"], 0), ("nonfinite", "/step", ["a", "delta"], 0)]
    assert [m.t for m in got.messages] == [0.0, 0.0, 0.0, 0.0, 0.05]


def test_control_step_rejects_bad_times_and_is_ignored_after_close(tmp_path: Path) -> None:
    v = _control_step_args(np.random.default_rng(0), 0)
    rec = Recorder(tmp_path / "t.mcap", metadata={}, attachments={}, initial_state=np.zeros(1))
    for t, t_after in ((-0.05, 0.0), (0.1, 0.05), (math.nan, 0.05), (0.0, math.inf)):
        with pytest.raises(ValueError, match="t and t_after"):
            rec.control_step(t, t_after, **v)
    rec.close()
    rec.control_step(0.0, 0.05, **v)
    assert read_recording(tmp_path / "t.mcap").messages == []


def test_fast_message_writer_writes_what_mcap_writes() -> None:
    """The recorder's Writer subclass packs messages itself; the bytes must be mcap's own."""
    rng = np.random.default_rng(1)
    files = []
    for cls in (Writer, recmod._Writer):
        out = io.BytesIO()
        w = cls(out, chunk_size=700, compression=recmod.CompressionType.ZSTD, enable_crcs=True,
                enable_data_crcs=True)
        w.start(library="test")
        sid = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
        ids = [w.register_channel(topic=f"/c{i}", message_encoding="json", schema_id=sid) for i in range(3)]
        for i in range(400):
            ch = ids[int(rng.integers(3))]
            log_time = int(rng.integers(0, 10**12)) if i % 50 == 7 else 10**6 + i * 1000  # some out of order
            w.add_message(ch, log_time, rng.bytes(int(rng.integers(0, 90))), 10**18 + i, i)
            if i % 97 == 0:
                w.flush()
        w.finish()
        files.append(out.getvalue())
        rng = np.random.default_rng(1)
    assert files[0] == files[1]


def test_unencodable_event_field_becomes_a_note(tmp_path: Path) -> None:
    path = tmp_path / "enc.mcap"
    with Recorder(path, metadata={}, attachments={}, initial_state=np.zeros(1)) as rec:
        rec.event(0.0, "note", value=object())
        rec.event(0.1, "trial_start", trial=np.int64(1), state=np.arange(2))
    events = [m.data for m in read_recording(path).events]
    assert events[0]["kind"] == "note" and "dropped" in events[0]["text"]
    assert events[1] == {"t": 0.1, "kind": "trial_start", "trial": 1, "state": [0, 1]}


def test_an_event_field_the_schema_does_not_describe_is_refused(tmp_path: Path) -> None:
    with Recorder(tmp_path / "ev.mcap", metadata={}, attachments={}, initial_state=np.zeros(1)) as rec:
        with pytest.raises(ValueError, match="unknown fields.*'where'"):
            rec.event(0.0, "note", text="x", where=1)


def test_every_settings_field_is_an_event_field() -> None:
    """The settings event carries the whole Settings value: a new setting needs its EVENT_FIELDS entry."""
    import dataclasses

    from teleop.session import Settings

    described = {f.name: f for f in EVENT_FIELDS}
    for f in dataclasses.fields(Settings):
        assert f.name in described, f"Settings.{f.name} is not described in EVENT_FIELDS"


@pytest.mark.parametrize("call, match", [
    (lambda r: r.inputs(0.0, {"step": 0, "a": [0.0], "reset": False}), "missing"),
    (lambda r: r.inputs(0.0, {"step": 0, "a": [0.0], "reset": False, "slot": None, "x": 1}), "unknown"),
    (lambda r: r.inputs(0.0, {"step": 0.5, "a": [0.0], "reset": False, "slot": None}), "int"),
    (lambda r: r.state(0.0, {"qpos": 3.0, "qvel": [0.0]}), "floats"),
    (lambda r: r.state(0.0, {"qpos": None, "qvel": [0.0]}), "None"),
    (lambda r: r.state(-1.0, {"qpos": [0.0], "qvel": [0.0]}), "t must be"),
    (lambda r: r.state(0.0, {"t": 1.0, "qpos": [0.0], "qvel": [0.0]}), "differs"),
    (lambda r: r.event(0.0, "party"), "unknown event kind"),
    (lambda r: r.event(0.0, "trial_end", outcome="success"), "slot"),
])
def test_bad_messages_are_rejected_in_the_caller(tmp_path: Path, call: Any, match: str) -> None:
    with Recorder(tmp_path / "v.mcap", metadata={}, attachments={}, initial_state=np.zeros(1)) as rec:
        with pytest.raises(ValueError, match=match):
            call(rec)


def test_close_is_idempotent_and_later_calls_are_ignored(tmp_path: Path) -> None:
    path = tmp_path / "c.mcap"
    rec = Recorder(path, metadata={}, attachments={}, initial_state=np.zeros(1))
    rec.event(0.0, "note", text="hello")
    rec.close()
    size = path.stat().st_size
    rec.close()
    rec.event(1.0, "note", text="late")
    assert path.stat().st_size == size
    got = read_recording(path)
    assert [m.data["text"] for m in got.events] == ["hello"]


def test_existing_file_is_never_replaced(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(RecordingError, match="cannot create"):
        Recorder(path, metadata={}, attachments={}, initial_state=np.zeros(1))
    assert path.read_bytes() == b"precious"


def test_session_filename_is_by_start_time_and_unique(tmp_path: Path) -> None:
    start = datetime(2026, 12, 13, 14, 5, 1)
    first = session_filename(tmp_path, start)
    assert first.name == "session-20261213-140501.mcap"
    first.write_bytes(b"")
    second = session_filename(tmp_path, start)
    assert second.name == "session-20261213-140501-2.mcap"
    assert session_filename(tmp_path).parent == tmp_path


def test_bad_constructor_arguments(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="flush_interval"):
        Recorder(tmp_path / "a.mcap", metadata={}, attachments={}, initial_state=np.zeros(1),
                 flush_interval=0.0)
    with pytest.raises(ValueError, match="float64"):
        Recorder(tmp_path / "a.mcap", metadata={}, attachments={}, initial_state=np.zeros(1, np.float32))
    with pytest.raises(RecordingError, match="cannot create"):
        Recorder(tmp_path / "missing" / "a.mcap", metadata={}, attachments={}, initial_state=np.zeros(1))


class _FailingFile(io.RawIOBase):
    """A file that accepts ``budget`` bytes, then fails like a full disk."""

    def __init__(self, budget: int) -> None:
        self.budget = budget
        self.written = bytearray()

    def writable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        if len(self.written) + len(b) > self.budget:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.written += bytes(b)
        return len(b)

    def tell(self) -> int:
        return len(self.written)


def test_disk_full_is_reported_by_close_not_by_the_control_step(tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    fake = _FailingFile(budget=20_000)
    monkeypatch.setattr(recmod, "_open_output", lambda path: fake)
    rec = Recorder(tmp_path / "full.mcap", metadata={}, attachments={}, initial_state=np.zeros(1),
                   chunk_size=2000)
    big = np.random.default_rng(0).standard_normal(200)
    for i in range(300):  # far more than the budget; none of these calls may raise
        rec.state(i * 0.002, {"qpos": big, "qvel": big})
    deadline = time.monotonic() + 5.0
    while rec.error is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert rec.error is not None and "No space left" in rec.error
    rec.state(1.0, {"qpos": big, "qvel": big})  # still no exception
    with pytest.raises(RecordingError) as info:
        rec.close()
    message = str(info.value)
    assert "\n" not in message and "full.mcap" in message and "No space left" in message
    with pytest.raises(RecordingError):
        rec.close()  # same answer every time


def test_failure_while_writing_the_start_raises_at_once(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(recmod, "_open_output", lambda path: _FailingFile(budget=100))
    with pytest.raises(RecordingError, match="No space left"):
        Recorder(tmp_path / "f.mcap", metadata={}, attachments={"a.xml": b"x" * 1000},
                 initial_state=np.zeros(1))


def test_context_manager_keeps_the_original_exception(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    fake = _FailingFile(budget=3000)
    monkeypatch.setattr(recmod, "_open_output", lambda path: fake)
    with pytest.raises(KeyError) as info:
        with Recorder(tmp_path / "k.mcap", metadata={}, attachments={}, initial_state=np.zeros(1),
                      chunk_size=100) as rec:
            for i in range(100):
                rec.state(i * 0.01, {"qpos": np.ones(50), "qvel": [0.0]})
            raise KeyError("boom")
    assert any("failed" in note for note in getattr(info.value, "__notes__", []))


# ---------------------------------------------------------------- flushing and crashes


def test_messages_reach_the_file_within_the_flush_interval(tmp_path: Path) -> None:
    path = tmp_path / "live.mcap"
    rec = Recorder(path, metadata={}, attachments={}, initial_state=np.zeros(1), flush_interval=0.2)
    for i in range(50):
        rec.state(i * 0.002, {"qpos": [float(i)], "qvel": [0.0]})
    time.sleep(0.4)  # twice the interval, no more messages: the writer flushes on its timer
    live = read_recording(path)  # read while the recorder is still open: no footer yet
    assert live.truncated
    assert [m.data["qpos"][0] for m in live.states] == [float(i) for i in range(50)]
    rec.close()
    assert not read_recording(path).truncated


CHILD = textwrap.dedent("""
    import sys, time
    import numpy as np
    from teleop.recording import Recorder

    rec = Recorder(sys.argv[1], metadata={"seed": 1}, attachments={"scene.xml": b"<mujoco/>" * 100},
                   initial_state=np.arange(50.0))
    vec = np.random.default_rng(0).standard_normal(100)
    start = time.monotonic()
    print("ready", flush=True)
    i = 0
    next_tick = start
    while True:
        t = time.monotonic() - start
        rec.state(t, {"step": i, "qpos": vec[:16], "qvel": vec[16:31]})  # 500 Hz
        if i % 25 == 0:  # 20 Hz control step with ~100 floats
            rec.inputs(t, {"step": i // 25, "a": vec[:3], "reset": i == 0, "slot": "middle"})
            rec.step(t, {"s": vec[12:100], "aS": vec[:3], "aA": vec[3:6], "aE": vec[6:9], "k": 0.5,
                         "a": vec[9:12], "r": -1.0, "delta": 0.25, "supervisor_active": True})
        i += 1
        next_tick += 0.002
        time.sleep(max(0.0, next_tick - time.monotonic()))
""")


def test_sigkill_loses_at_most_the_flush_interval(tmp_path: Path) -> None:
    path = tmp_path / "crash.mcap"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        time.sleep(2.0)
        kill_ns = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    rec = read_recording(path)
    assert rec.truncated
    assert rec.initial_state.tolist() == list(np.arange(50.0))
    vec = np.random.default_rng(0).standard_normal(100).tolist()
    for topic in ("/state", "/inputs", "/step"):
        msgs = rec.channels[topic]
        assert msgs, topic
        assert [m.sequence for m in msgs] == list(range(len(msgs)))  # nothing missing in between
        times = [m.log_time_ns for m in msgs]
        assert times == sorted(times)
    assert all(m.data["qpos"] == vec[:16] and m.data["qvel"] == vec[16:31] for m in rec.states)
    assert all(m.data["s"] == vec[12:100] for m in rec.steps)
    assert [m.data["step"] for m in rec.states] == list(range(len(rec.states)))
    last_ns = max(m.publish_time_ns for m in rec.messages)
    lost_s = (kill_ns - last_ns) / 1e9
    # 0.5 s flush interval plus a margin for a loaded machine (scheduling, the kill itself).
    assert 0.0 <= lost_s <= 0.5 + 0.2, f"lost {lost_s:.3f} s of data at SIGKILL"


# ---------------------------------------------------------------- bad files


def _same_prefix(part: Recording, full: Recording) -> None:
    n = len(part.messages)
    assert [(m.channel, m.sequence, m.data) for m in part.messages] == \
        [(m.channel, m.sequence, m.data) for m in full.messages[:n]]


# 20 cuts: inside the magic, the header, the metadata and attachments, then across the
# chunks, the summary and the footer (fractions of the file size).
CUTS = [1, 7, 12, 200, 900] + np.linspace(0.05, 0.95, 13).tolist() + [0.999, -3]


@pytest.mark.parametrize("cut", CUTS)
def test_truncated_file_reads_as_a_prefix_or_one_clear_error(
        reference: tuple[Path, dict[str, Any], Recording], tmp_path: Path, cut: float) -> None:
    path, _, full = reference
    data = path.read_bytes()
    at = int(len(data) * cut) if isinstance(cut, float) else (cut if cut > 0 else len(data) + cut)
    with open(path, "rb") as f:
        first_chunk = min(c.chunk_start_offset for c in make_reader(f).get_summary().chunk_indexes)
    cut_path = tmp_path / "cut.mcap"
    cut_path.write_bytes(data[:at])
    try:
        part = read_recording(cut_path)
    except RecordingError as exc:
        assert "\n" not in str(exc) and "cut.mcap" in str(exc) and "cut off" in str(exc)
        assert at < first_chunk, f"a cut at {at} of {len(data)} must keep the chunks before it"
        return
    assert at >= first_chunk
    assert part.truncated
    assert part.metadata == full.metadata and part.initial_state.tobytes() == full.initial_state.tobytes()
    assert part.attachments == full.attachments
    _same_prefix(part, full)
    if at > 0.6 * len(data):
        assert len(part.messages) > 0.3 * len(full.messages)


def test_every_cut_after_the_start_keeps_a_prefix(reference: tuple[Path, dict[str, Any], Recording],
                                                  tmp_path: Path) -> None:
    path, _, full = reference
    data = path.read_bytes()
    n_ok = 0
    for cut in range(9, len(data), max(1, len(data) // 150)):
        p = tmp_path / f"c{cut}.mcap"
        p.write_bytes(data[:cut])
        try:
            part = read_recording(p)
        except RecordingError:
            continue
        _same_prefix(part, full)
        n_ok += 1
    assert n_ok > 100


def _flip(data: bytes, pos: int) -> bytes:
    return data[:pos] + bytes([data[pos] ^ 0x5A]) + data[pos + 1:]


@pytest.mark.parametrize("fraction", np.linspace(0.02, 0.98, 12).tolist())
def test_flipped_byte_in_a_finished_file_is_a_clear_error(
        reference: tuple[Path, dict[str, Any], Recording], tmp_path: Path, fraction: float) -> None:
    path, _, _ = reference
    data = path.read_bytes()
    bad = tmp_path / "flip.mcap"
    bad.write_bytes(_flip(data, int(len(data) * fraction)))
    with pytest.raises(RecordingError, match="flip.mcap") as info:
        read_recording(bad)
    assert "\n" not in str(info.value)



def test_a_flipped_byte_is_located_by_the_record_it_damaged(
        reference: tuple[Path, dict[str, Any], Recording], tmp_path: Path) -> None:
    """The data section's CRC at its end says only "somewhere before here"; the records'
    own checksums, checked first, name the damaged one and where it starts."""
    path, _, _ = reference
    data = path.read_bytes()
    bad = tmp_path / "flip.mcap"
    inside = data.index(b"<mujoco/>" * 50) + 100  # in the arm.xml attachment
    bad.write_bytes(_flip(data, inside))
    with pytest.raises(RecordingError, match=r"attachment 'arm.xml' does not match its checksum") as info:
        read_recording(bad)
    at = int(str(info.value).split(" at byte ")[1].split()[0])
    assert inside - 200 < at < inside  # where that record starts, not the data section's end
    # A byte of a record with no checksum of its own (the header's library string).
    bad.write_bytes(_flip(data, data.index(b"teleop") + 1))
    with pytest.raises(RecordingError, match="data section fails its CRC"):
        read_recording(bad)
    # A crashed file has no data-section CRC, and no checksum covers the initial
    # state's dtype field: damaged, it is still one clear error (was numpy's TypeError).
    cut = bytearray(data[: len(data) * 6 // 10])
    cut[cut.index(b"<f8") + 1] ^= 0x10
    bad.write_bytes(bytes(cut))
    with pytest.raises(RecordingError, match="metadata does not decode"):
        read_recording(bad)

def test_every_flipped_byte_of_a_finished_file_is_detected(tmp_path: Path) -> None:
    path = tmp_path / "small.mcap"
    _write_session(path, n_steps=4, chunk_size=500)
    data = path.read_bytes()
    bad = tmp_path / "bad.mcap"
    # Every third byte, plus every byte of every top-level record header (opcode and
    # length) and of the end of the file (data end, summary offsets, footer, magic).
    positions = set(range(0, len(data), 3)) | set(range(len(data) - 120, len(data)))
    pos = 8
    while pos + 9 <= len(data):
        positions |= set(range(pos, pos + 9))
        pos += 9 + int.from_bytes(data[pos + 1:pos + 9], "little")
    for pos in sorted(positions):
        bad.write_bytes(_flip(data, pos))
        with pytest.raises(RecordingError):
            read_recording(bad)


def test_flipped_byte_in_a_crashed_file_never_changes_a_message(tmp_path: Path) -> None:
    """Without a footer there is no data-section CRC: a damaged length field can read as a cut.

    Every flip must give a RecordingError or a truncated prefix of the messages, never
    altered or reordered messages (chunks carry CRCs, sequence numbers catch gaps).
    """
    path = tmp_path / "small.mcap"
    _write_session(path, n_steps=4, chunk_size=500)
    crashed = path.read_bytes()
    crashed = crashed[: len(crashed) * 6 // 10]
    whole = tmp_path / "crashed.mcap"
    whole.write_bytes(crashed)
    full = read_recording(whole)
    bad = tmp_path / "bad.mcap"
    for pos in range(0, len(crashed), 2):
        bad.write_bytes(_flip(crashed, pos))
        try:
            part = read_recording(bad)
        except RecordingError:
            continue
        assert part.truncated and part.metadata == full.metadata
        assert part.attachments == full.attachments
        _same_prefix(part, full)


def test_flipped_byte_inside_a_chunk_of_a_crashed_file_is_an_error(
        reference: tuple[Path, dict[str, Any], Recording], tmp_path: Path) -> None:
    path, _, _ = reference
    data = path.read_bytes()
    crashed = data[: int(len(data) * 0.7)]  # no footer, no data-section CRC
    with open(path, "rb") as f:
        chunk_offsets = [c.chunk_start_offset for c in make_reader(f).get_summary().chunk_indexes]
    inside = chunk_offsets[len(chunk_offsets) // 3] + 60  # inside the compressed records
    bad = tmp_path / "crashflip.mcap"
    bad.write_bytes(_flip(crashed, inside))
    with pytest.raises(RecordingError, match="corrupted"):
        read_recording(bad)


@pytest.mark.parametrize("content, match", [
    (b"", "empty"),
    (b"hello, this is a text file\n" * 20, "not an MCAP"),
    (b"\x89MCAP", "cut off before its metadata"),
    (bytes(range(256)) * 4, "not an MCAP"),
])
def test_not_a_recording(tmp_path: Path, content: bytes, match: str) -> None:
    p = tmp_path / "thing.mcap"
    p.write_bytes(content)
    with pytest.raises(RecordingError, match=match):
        read_recording(p)


def test_missing_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="cannot read"):
        read_recording(tmp_path / "nope.mcap")
    with pytest.raises(RecordingError, match="cannot read"):
        read_recording(tmp_path)


def _plain_mcap(path: Path, teleop_md: dict[str, str] | None) -> None:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        if teleop_md is not None:
            w.add_metadata("teleop", teleop_md)
        sid = w.register_schema("s", "jsonschema", b"{}")
        cid = w.register_channel("/other", "json", sid)
        w.add_message(cid, 0, b"{}", 0)
        w.finish()


def test_unsupported_format_version(tmp_path: Path) -> None:
    p = tmp_path / "future.mcap"
    _plain_mcap(p, {"format_version": "99"})
    with pytest.raises(RecordingError, match="format_version 99"):
        read_recording(p)


def test_foreign_mcap_file(tmp_path: Path) -> None:
    p = tmp_path / "foreign.mcap"
    _plain_mcap(p, None)
    with pytest.raises(RecordingError, match="not a teleop recording"):
        read_recording(p)


# ---------------------------------------------------------------- summary and bench


def test_summarize(reference: tuple[Path, dict[str, Any], Recording]) -> None:
    _, _, rec = reference
    s = summarize(rec)
    assert s["messages"] == {"/inputs": 80, "/step": 80, "/state": 80, "/events": 2}
    assert s["trials"] == 1 and s["outcomes"] == {"success": 1}
    assert s["duration_s"] == pytest.approx(4.0)
    assert s["supervisor_share"] == pytest.approx(27 / 80)
    assert s["model_sha256"] == META["model_sha256"] and s["truncated"] is False
    assert s["attachments"] == {n: len(b) for n, b in ATTACH.items()}
    json.dumps(s)  # printable as JSON by `teleop inspect`


def test_bench_reports_ratios(tmp_path: Path) -> None:
    out = bench_recording_overhead(200, work_us=50.0, directory=tmp_path)
    for key in ("baseline_us_per_step", "recording_us_per_step", "overhead_ratio",
                "caller_us_per_step", "writer_messages_per_s", "bytes_per_step"):
        assert np.isfinite(out[key]) and out[key] > 0 or key == "caller_us_per_step", (key, out)
    assert out["bytes_per_step"] > 0
    assert list(tmp_path.iterdir()) == []  # temporary files removed
