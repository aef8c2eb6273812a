"""The recording writer: one session to one MCAP file, from its own thread."""

from __future__ import annotations

import base64
import hashlib
import json
import math
import platform
import queue
import struct
import sys
import threading
import time
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, BinaryIO, Mapping

import msgspec
import numpy as np
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

from teleop import DISTRIBUTION
from teleop.errors import ConfigError, RecordingError
from teleop.recording.foxglove import SCENE_CHANNELS, TF_PERIOD, SceneChannels, foxglove_schema
from teleop.recording.schema import (CHANNEL_FIELDS, CHANNEL_SCHEMAS, EVENT_FIELDS, EVENT_KINDS, FORMAT_VERSION,
                                     MAX_ATTACHMENT_BYTES, MAX_CHUNK_BYTES, MAX_MESSAGE_BYTES, MAX_METADATA_BYTES,
                                     _OP_MESSAGE, _OP_MESSAGE_INDEX, _SCHEMA_NAMES, _accepted, _enc_hook,
                                     _nonfinite_fields, _plain, _prepare, _sha256_of_mapping)

_ndarray = np.ndarray

__all__ = ["Recorder", "session_filename"]


def _software_versions() -> dict[str, str]:
    out = {"python_version": platform.python_version(), "platform": sys.platform}
    for key, dist in (("teleop", DISTRIBUTION), ("mujoco", "mujoco"), ("mcap", "mcap"), ("numpy", "numpy"),
                      ("msgspec", "msgspec"), ("zstandard", "zstandard")):
        try:
            out[f"{key}_version"] = version(dist)
        except PackageNotFoundError:
            out[f"{key}_version"] = "unknown"
    return out


def _media_type(name: str) -> str:
    return "application/xml" if name.lower().endswith((".xml", ".mjcf")) else "application/octet-stream"


def _open_output(path: Path) -> BinaryIO:
    """Open ``path`` for writing, never replacing an existing file (a seam for tests)."""
    return open(path, "xb")


def session_filename(directory: str | Path, start_time: datetime | float | None = None) -> Path:
    """A fresh file name for a session, named by its local start time.

    ``session-20261213-140501.mcap``; if that exists, ``session-20261213-140501-2.mcap``
    and so on, so an existing file is never overwritten. The directory is not created.

    Args:
        directory: Folder for the recording.
        start_time: Start of the session, a datetime or Unix time [s]; now when None.

    Returns:
        A path inside ``directory`` that does not exist yet.
    """
    if start_time is None:
        start = datetime.now()
    elif isinstance(start_time, datetime):
        start = start_time
    else:
        start = datetime.fromtimestamp(float(start_time))
    stem = start.strftime("session-%Y%m%d-%H%M%S")
    directory = Path(directory)
    candidate = directory / f"{stem}.mcap"
    n = 2
    while candidate.exists():
        candidate = directory / f"{stem}-{n}.mcap"
        n += 1
    return candidate


class _MessageIndex(MessageIndex):
    """mcap's message index record, written in two ``struct.pack`` calls instead of two per message."""

    def write(self, stream: Any) -> None:
        n = len(self.records)
        stream.write(_INDEX_HEAD.pack(_OP_MESSAGE_INDEX, 6 + 16 * n, self.channel_id, 16 * n))
        stream.write(struct.pack(f"<{2 * n}Q", *[x for pair in self.records for x in pair]))


_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, record length, channel id, length of the (time, offset) array
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time


class _Writer(Writer):
    """mcap's ``Writer`` whose ``add_message`` writes the same bytes with far less Python.

    mcap's own ``add_message`` builds a record object and packs it field by field
    (a few µs a message, most of the writer thread's time); this one packs the
    record header in one call, appends it and the payload to the chunk in
    progress and keeps the same statistics and message index, so the file is the
    same byte for byte (a test checks it against mcap's own method). It reaches
    into the parent's private state: that is why ``mcap`` is pinned to one version.
    """

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        chunk = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if chunk is None:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        stats = self._Writer__statistics  # type: ignore[attr-defined]
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        if chunk.num_messages == 0 or log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        if log_time > chunk.message_end_time:
            chunk.message_end_time = log_time
        index = chunk.message_indices.get(channel_id)
        if index is None:
            index = chunk.message_indices[channel_id] = _MessageIndex(channel_id=channel_id, records=[])
        out = chunk.record_writer
        offset = out.count
        index.records.append((log_time, offset))
        chunk.num_messages += 1
        out.write(_MESSAGE_HEAD.pack(_OP_MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time))
        out.write(data)
        if offset + _MESSAGE_HEAD.size + len(data) > self._Writer__chunk_size:  # type: ignore[attr-defined]
            self._Writer__finalize_chunk()  # type: ignore[attr-defined]


_EVENT_FIELD_NAMES = frozenset(f.name for f in EVENT_FIELDS)

_CLOSE = object()
_NOTHING = object()  # no target shown yet
_CONTROL_STEP = "control step"  # queue items of Recorder.control_step: three messages in one
_POLL = 0.005  # [s] the writer's sleep while the queue is empty
_SLICE = 0.0005  # [s] longest the writer works through a backlog before it pauses
_PAUSE = 0.0002  # [s] the pause: a real sleep, so the control thread gets the GIL


def _floats(x: Any) -> Any:
    """A plain copy of a vector (a float64 array is the common case: ``tolist``)."""
    if type(x) is _ndarray:
        return x.tolist()
    return None if x is None else _plain(x)


class Recorder:
    """Writes one session to an MCAP file from its own thread.

    ``inputs``, ``step``, ``state`` and ``event`` validate and copy the message
    in the calling thread (a few µs) and put it on a queue; ``control_step``
    queues a session step's three messages at once, unchecked field by field
    (the session's fast path). None of them touches the disk or raises because of it. The writer thread encodes, chunks
    (zstd) and flushes so that every message is handed to the OS at most
    ``flush_interval`` after it was queued (the writer aims at 0.8 of it to
    leave room for compression). If writing fails (full disk, permissions,
    I/O error), the thread records the error and stops writing; :attr:`error`
    tells, and :meth:`close` raises :class:`RecordingError`. Calls after
    :meth:`close` are ignored. The queue is unbounded: if the disk cannot keep
    up, memory grows rather than the control step waiting. The thread is a
    daemon: a process that exits without :meth:`close` leaves a file without
    footer, which :func:`read_recording` reads as truncated.

    Args:
        path: The file to create; an existing file is never replaced.
        metadata: Session metadata (model sha256 under ``model_sha256``, every
            parameter, seeds); JSON-encodable values (numpy allowed). Software
            versions and ``format_version`` are added by the recorder.
        attachments: Files to embed, ``{name: bytes}`` (the MJCF files).
        initial_state: Full integration state, ``mj_getState(..., mjSTATE_INTEGRATION)``, (n,) float64.
        flush_interval: Longest time [s] a message may wait before it is written to the OS.
        chunk_size: Chunk size [bytes] above which a chunk is written before the flush is due.
        scene: Also write the Foxglove scene channels (``/scene``, ``/tf``, ``/scene/target``,
            :mod:`teleop.recording.foxglove`), built from this model; None writes none.
        log_time_origin_ns: Wall clock (Unix epoch) [ns] at session time 0: every message's
            log time is this plus its session time. None: now, when the recorder is made.

    Raises:
        RecordingError: The file cannot be created or its start cannot be written.
        ConfigError: ``flush_interval`` or ``chunk_size`` is out of range.
    """

    def __init__(self, path: str | Path, *, metadata: Mapping[str, Any],
                 attachments: Mapping[str, bytes], initial_state: np.ndarray,
                 flush_interval: float = 0.5, chunk_size: int = 1 << 20, scene: SceneChannels | None = None,
                 log_time_origin_ns: int | None = None) -> None:
        if not (isinstance(flush_interval, (int, float)) and 0.0 < flush_interval < math.inf):
            raise ConfigError(f"flush_interval must be a positive number of seconds, got {flush_interval!r}")
        if not (isinstance(chunk_size, int) and 1 <= chunk_size <= MAX_CHUNK_BYTES // 2):
            # A chunk ends one message past chunk_size: half the reader's limit leaves room.
            raise ConfigError(f"chunk_size must be a number of bytes in [1, {MAX_CHUNK_BYTES // 2}], "
                              f"got {chunk_size!r}")
        state = np.asarray(initial_state)
        if state.ndim != 1 or state.dtype != np.float64:
            raise ValueError(f"initial_state must be a 1-D float64 array, got shape {state.shape} {state.dtype}")
        for name, blob in attachments.items():
            if not isinstance(name, str) or not isinstance(blob, (bytes, bytearray, memoryview)):
                raise ValueError(f"attachments must map str to bytes, got {name!r}: {type(blob).__name__}")
            if len(blob) > MAX_ATTACHMENT_BYTES - (1 << 16):  # what read_recording would refuse
                raise RecordingError(f"attachment {name!r} is {len(blob)} bytes; a recording holds at most "
                                     f"{MAX_ATTACHMENT_BYTES - (1 << 16)}")
        self.path = Path(path)
        self.flush_interval = float(flush_interval)
        self._period = 0.8 * self.flush_interval
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._error: str | None = None
        self._closed = False
        self._close_lock = threading.Lock()
        self._messages_written = 0
        origin = time.time_ns() if log_time_origin_ns is None else log_time_origin_ns
        if not (isinstance(origin, int) and 0 <= origin < 1 << 62):
            raise ConfigError(f"log_time_origin_ns must be a Unix time in [ns], got {log_time_origin_ns!r}")
        self.log_time_origin_ns = origin
        # Log time is an unsigned 64-bit count of ns: origin + t must stay below 2**64.
        self._t_max = min(1.8e10, ((1 << 64) - 1 - origin) / 1e9 - 1.0)
        self._scene = scene
        self._scene_started = False
        self._target_shown: Any = _NOTHING
        self._tf_due = -math.inf  # session time from which the next /tf is written
        self._topics = list(CHANNEL_FIELDS) + (list(SCENE_CHANNELS) if scene is not None else [])
        self._accept = {topic: {f.name: _accepted(f) for f in fields if f.name != "t"}
                        for topic, fields in CHANNEL_FIELDS.items()}
        self._required = {topic: frozenset(f.name for f in fields if f.required)
                          for topic, fields in CHANNEL_FIELDS.items()}
        self._encoder = msgspec.json.Encoder(enc_hook=_enc_hook)
        self._sequence = dict.fromkeys(self._topics, 0)

        params_json = {str(k): json.dumps(_plain(v), sort_keys=True) for k, v in metadata.items()}
        raw_state = state.astype("<f8").tobytes()
        md_size = max(sum(len(k) + len(v) for k, v in params_json.items()), 4 * len(raw_state) // 3)
        if md_size > MAX_METADATA_BYTES - (1 << 16):
            raise RecordingError(f"the session's metadata is {md_size} bytes; a recording holds at most "
                                 f"{MAX_METADATA_BYTES - (1 << 16)}")
        att = {name: bytes(blob) for name, blob in attachments.items()}
        software = _software_versions()
        teleop_md = {
            "format_version": str(FORMAT_VERSION),
            **software,
            "start_time_utc": datetime.now(timezone.utc).isoformat(timespec="milliseconds"),
            "log_time_origin_ns": str(origin),
            "parameters_sha256": _sha256_of_mapping(params_json),
            "initial_state_sha256": hashlib.sha256(raw_state).hexdigest(),
            "attachments_sha256": json.dumps({n: hashlib.sha256(b).hexdigest() for n, b in att.items()},
                                             sort_keys=True),
        }
        try:
            self._file = _open_output(self.path)
        except OSError as exc:
            raise RecordingError(f"cannot create recording {str(self.path)!r}: {exc.strerror or exc}") from None
        try:
            self._writer = _Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD,
                                  enable_crcs=True, enable_data_crcs=True)
            self._writer.start(library=f"teleop/{software['teleop_version']}; "
                                       f"mcap-python/{software['mcap_version']}")
            self._writer.add_metadata("teleop", teleop_md)
            self._writer.add_metadata("parameters", params_json)
            self._writer.add_metadata("initial_state", {
                "dtype": "<f8", "size": str(state.size),
                "base64": base64.b64encode(raw_state).decode("ascii"),
            })
            now = time.time_ns()
            for name, blob in att.items():
                self._writer.add_attachment(create_time=now, log_time=origin, name=name,
                                            media_type=_media_type(name), data=blob)
            self._channel_ids: dict[str, int] = {}
            schema_ids: dict[str, int] = {}  # one record per schema: SceneUpdate's is 36 kB
            for topic in self._topics:
                if topic in CHANNEL_SCHEMAS:
                    name, data = _SCHEMA_NAMES[topic], json.dumps(CHANNEL_SCHEMAS[topic]).encode()
                else:  # Foxglove's published schema: Foxglove knows the type by its name
                    name = SCENE_CHANNELS[topic]
                    data = foxglove_schema(name)
                schema_id = schema_ids.get(name)
                if schema_id is None:
                    schema_id = schema_ids[name] = self._writer.register_schema(name=name, encoding="jsonschema",
                                                                                data=data)
                self._channel_ids[topic] = self._writer.register_channel(
                    topic=topic, message_encoding="json", schema_id=schema_id)
            self._writer.flush()  # the start of the file is on disk before the first step
        except OSError as exc:
            self._file.close()
            raise RecordingError(f"cannot write recording {str(self.path)!r}: {exc.strerror or exc}") from None
        self._thread = threading.Thread(target=self._run, name=f"recorder:{self.path.name}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ caller side

    def inputs(self, t: float, msg: Mapping[str, Any]) -> None:
        """Queue an ``/inputs`` message: what re-simulation needs for the step.

        Args:
            t: Session time [s] (log time of the message).
            msg: ``step``, ``a`` (3,), ``reset``, ``slot``; see :data:`CHANNEL_FIELDS`.
        """
        self._put("/inputs", t, msg)

    def step(self, t: float, msg: Mapping[str, Any]) -> None:
        """Queue a ``/step`` message: the learner's view of the step (Figure 2).

        Args:
            t: Session time [s].
            msg: ``s``, ``aS`` (or None), ``aA``, ``aE``, ``k``, ``a``, ``r``, ``delta``,
                ``supervisor_active`` (optional ``step``, ``trial``).
        """
        self._put("/step", t, msg)

    def state(self, t: float, msg: Mapping[str, Any]) -> None:
        """Queue a ``/state`` message for playback.

        Args:
            t: Session time [s].
            msg: ``qpos`` (nq,), ``qvel`` (nv,) (optional ``step``).
        """
        self._put("/state", t, msg)

    def event(self, t: float, kind: str, **fields: Any) -> None:
        """Queue an ``/events`` message.

        Args:
            t: Session time [s].
            kind: One of :data:`EVENT_KINDS`.
            **fields: Free JSON-encodable fields; ``trial_end`` needs ``outcome`` and ``slot``.
        """
        needed = EVENT_KINDS.get(kind)
        if needed is None:
            raise ValueError(f"unknown event kind {kind!r}; allowed: {sorted(EVENT_KINDS)}")
        missing = [n for n in needed if n not in fields]
        if missing:
            raise ValueError(f"event {kind!r} needs fields {missing}")
        if "t" in fields or "kind" in fields:
            raise ValueError("event fields may not be named 't' or 'kind'")
        unknown = fields.keys() - _EVENT_FIELD_NAMES
        if unknown:  # the /events schema describes every field (teleop.recording.schema.EVENT_FIELDS)
            raise ValueError(f"event {kind!r}: unknown fields {sorted(unknown)}; declare them in EVENT_FIELDS")
        self._enqueue("/events", t, {"t": t, "kind": kind, **{k: _plain(v) for k, v in fields.items()}})

    def control_step(self, t: float, t_after: float, *, step: int, trial: int, reset: bool,
                     slot: str | None, a: Any, s: Any, a_super: Any, a_actor: Any, a_explore: Any,
                     k: float, r: float, delta: float, supervisor_active: bool, qpos: Any,
                     qvel: Any) -> None:
        """Queue the ``/inputs``, ``/step`` and ``/state`` messages of one control step at once.

        The session's fast path: one queue put per step instead of three validated
        messages. The arrays are copied here (``tolist``) and the scalars converted
        to Python numbers, so the field types are right by construction and no
        field is checked one by one; the writer thread builds the three messages
        with the same fields, in the same order, as :meth:`inputs`, :meth:`step`
        and :meth:`state` would, and marks non-finite values in the same way.

        Args:
            t: Session time at the start of the step [s] (``/inputs`` and ``/step``).
            t_after: Session time at its end [s] (``/state``: the state after the step).
            step: Control step index within the session.
            trial: Trial index within the session.
            reset: The simulator was reset to the start of a trial before this step.
            slot: Target slot, or None.
            a: Composite action sent to the environment, (3,).
            s: Learner state, (3,).
            a_super: Supervisor action (3,), or None when not supervising.
            a_actor: Actor action, (3,).
            a_explore: Exploration, (3,).
            k: Gain used.
            r: Reward.
            delta: TD error.
            supervisor_active: The supervisor gave an action this step.
            qpos: MuJoCo qpos after the step, (nq,).
            qvel: MuJoCo qvel after the step, (nv,).
        """
        if self._closed:
            return
        t, t_after = float(t), float(t_after)
        if not (0.0 <= t <= t_after < self._t_max):
            raise ValueError(f"control_step: t and t_after must be session times with 0 <= t <= t_after [s], "
                             f"got {t!r} and {t_after!r}")
        self._queue.put((_CONTROL_STEP, t, time.time_ns(), time.monotonic(), (
            t_after, int(step), int(trial), bool(reset), slot, _floats(a), _floats(s), _floats(a_super),
            _floats(a_actor), _floats(a_explore), float(k), float(r), float(delta), bool(supervisor_active),
            _floats(qpos), _floats(qvel))))

    def _put(self, topic: str, t: float, msg: Mapping[str, Any]) -> None:
        if self._closed:
            return
        t = float(t)
        self._enqueue(topic, t, _prepare(topic, self._accept[topic], self._required[topic], t, msg))

    def _enqueue(self, topic: str, t: float, data: dict[str, Any]) -> None:
        if self._closed:
            return
        if not (t >= 0.0 and t < self._t_max):  # log time is an unsigned 64-bit count of ns
            raise ValueError(f"{topic}: t must be a finite session time >= 0 [s], got {t!r}")
        self._queue.put((topic, t, time.time_ns(), time.monotonic(), data))

    @property
    def error(self) -> str | None:
        """Why writing stopped, or None while everything is fine."""
        return self._error

    @property
    def messages_written(self) -> int:
        """Messages handed to the MCAP writer so far (including writer-made nonfinite events)."""
        return self._messages_written

    def close(self) -> None:
        """Write everything queued, the footer and close the file. Idempotent.

        Raises:
            RecordingError: Writing failed at some point; the file holds what was written before.
        """
        with self._close_lock:
            if not self._closed:
                self._closed = True
                self._queue.put(_CLOSE)
                self._thread.join()
        if self._error is not None:
            raise RecordingError(f"recording {str(self.path)!r} failed: {self._error}")

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type: Any, exc: BaseException | None, tb: Any) -> None:
        if exc is None:
            self.close()
            return
        try:
            self.close()
        except RecordingError as rec_exc:
            exc.add_note(str(rec_exc))  # keep the original exception, mention the recording's

    # ------------------------------------------------------------------ writer thread

    def _run(self) -> None:
        # The thread polls instead of blocking on the queue: waking it for every item
        # would cost the control thread a futex wake per put (and on a busy machine a
        # woken writer can preempt it). Each wake drains what was queued, holding the
        # GIL, and the control thread coming back from mj_step (which releases it)
        # waits until the writer lets go: CPython forces a switch only after
        # sys.getswitchinterval() (5 ms). So the polls are frequent enough for a batch
        # to be a few steps' worth (tens of µs), and a backlog is drained in slices
        # with a real sleep in between, since only a blocking call hands the GIL over.
        poll = min(_POLL, self._period / 4)
        pending_since: float | None = None  # enqueue time of the oldest message not yet flushed
        get, monotonic = self._queue.get_nowait, time.monotonic
        busy_since = monotonic()
        while True:
            due = None if pending_since is None else pending_since + self._period
            try:
                item = get()
            except queue.Empty:
                now = monotonic()
                if due is not None and now >= due:
                    self._flush()
                    pending_since = None
                else:
                    time.sleep(poll if due is None else min(poll, due - now))
                    busy_since = monotonic()
                continue
            now = monotonic()
            if due is not None and now >= due:
                self._flush()  # now, even if a backlog is still queued
                pending_since = None
            elif now - busy_since > _SLICE and not self._closed:  # closing: nobody waits for the GIL
                time.sleep(_PAUSE)
                busy_since = monotonic()
            if item is _CLOSE:
                break
            if self._error is not None:
                continue  # writing stopped; drop what is still queued
            try:
                if item[0] is _CONTROL_STEP:
                    self._write_control_step(*item)
                else:
                    self._write(*item)
            except Exception as exc:  # noqa: BLE001 - a bug here must not kill the thread silently
                self._error = f"internal error while writing: {type(exc).__name__}: {exc}"
            if pending_since is None:
                pending_since = item[3]
        if self._error is None:
            self._guard(self._writer.finish)
        try:
            self._file.close()
        except OSError as exc:
            if self._error is None:
                self._error = f"closing the file: {exc.strerror or exc}"

    def _flush(self) -> None:
        """Write the chunk in progress to the OS."""
        if self._error is None:
            self._guard(self._writer.flush)

    def _guard(self, fn: Any, *args: Any) -> None:
        """Run a writer call; on failure remember the error and stop writing."""
        try:
            fn(*args)
        except Exception as exc:  # noqa: BLE001 - the writer thread must never die silently
            self._fail(exc)

    def _fail(self, exc: Exception) -> None:
        """Remember why writing failed (writing stops)."""
        if isinstance(exc, OSError):
            self._error = f"{exc.strerror or exc} (errno {exc.errno})" if exc.errno else str(exc)
        else:
            self._error = f"{type(exc).__name__}: {exc}"

    def _write(self, topic: str, t: float, pub_ns: int, _mono: float, data: dict[str, Any]) -> None:
        try:
            payload = self._encoder.encode(data)
        except (TypeError, OverflowError) as exc:
            self._add(topic="/events", t=t, pub_ns=pub_ns, payload=self._encoder.encode(
                {"t": t, "kind": "note", "text": f"message on {topic} dropped: cannot encode: {exc}"}))
            return
        # msgspec writes NaN and inf as null, so a payload without "null" is all finite:
        # the per-field search runs only for messages that hold a null at all.
        bad = _nonfinite_fields(data) if b"null" in payload else []
        if bad:
            data["nonfinite"] = True
            payload = self._encoder.encode(data)
        if self._scene is not None:  # checked inline: this runs for every message
            if topic == "/state":
                if t >= self._tf_due:
                    self._write_scene(topic, t, pub_ns, data)
            elif topic == "/inputs" and (data["reset"] or data["slot"] != self._target_shown):
                self._write_scene(topic, t, pub_ns, data)
        self._add(topic, t, pub_ns, payload)
        if bad:
            self._add("/events", t, pub_ns, self._encoder.encode(
                {"t": t, "kind": "nonfinite", "channel": topic, "fields": bad,
                 "sequence": self._sequence[topic] - 1}))

    def _write_scene(self, topic: str, t: float, pub_ns: int, data: dict[str, Any]) -> None:
        """The Foxglove scene messages due with an /inputs or /state message (see :meth:`_write`)."""
        stamp = self.log_time_origin_ns + round(t * 1e9)
        enc = self._encoder.encode
        scene: SceneChannels = self._scene  # type: ignore[assignment]
        try:
            if topic == "/state":
                tf = scene.transforms(stamp, data["qpos"])
                if tf is not None:
                    self._add("/tf", t, pub_ns, enc(tf))
                    self._tf_due = t + TF_PERIOD - 1e-9  # steps of 0.05 s: every fourth
                return
            if not self._scene_started:
                self._scene_started = True
                self._add("/scene", t, pub_ns, enc(scene.scene(stamp)))
            if data["reset"]:
                self._tf_due = -math.inf  # the state after a reset: the jump is shown where it happens
            slot = data["slot"]
            if slot != self._target_shown:
                self._target_shown = slot
                self._add("/scene/target", t, pub_ns, enc(scene.target(stamp, slot)))
        except Exception as exc:  # noqa: BLE001 - a drawing problem must not end the recording
            self._scene = None
            self._add("/events", t, pub_ns, enc({"t": t, "kind": "note",
                                                 "text": f"scene channels stopped: {type(exc).__name__}: {exc}"}))

    def _write_control_step(self, _topic: str, t: float, pub_ns: int, _mono: float, v: tuple[Any, ...]) -> None:
        """The three messages of a :meth:`control_step` item, as the three public calls make them."""
        (t_after, step, trial, reset, slot, a, s, a_super, a_actor, a_explore, k, r, delta, active,
         qpos, qvel) = v
        self._write("/inputs", t, pub_ns, _mono, {"t": t, "step": step, "a": a, "reset": reset,
                                                  "slot": slot, "trial": trial})
        self._write("/step", t, pub_ns, _mono, {
            "t": t, "step": step, "trial": trial, "s": s, "aS": a_super, "aA": a_actor, "aE": a_explore,
            "k": k, "a": a, "r": r, "delta": delta, "supervisor_active": active})
        self._write("/state", t_after, pub_ns, _mono, {"t": t_after, "step": step, "qpos": qpos, "qvel": qvel})

    def _add(self, topic: str, t: float, pub_ns: int, payload: bytes) -> None:
        if len(payload) > MAX_MESSAGE_BYTES:  # read_recording would refuse the file for it
            payload = self._encoder.encode({"t": t, "kind": "note", "text": f"message on {topic} dropped: "
                                            f"{len(payload)} bytes, above {MAX_MESSAGE_BYTES}"})
            topic = "/events"
        seq = self._sequence[topic]
        self._sequence[topic] = seq + 1
        try:
            self._writer.add_message(self._channel_ids[topic], self.log_time_origin_ns + round(t * 1e9), payload,
                                     pub_ns, seq)
        except Exception as exc:  # noqa: BLE001 - the writer thread must never die silently
            self._fail(exc)
        else:
            self._messages_written += 1


