"""Session recording to MCAP: a writer thread fed by a queue, and a tolerant reader.

One ``.mcap`` file per session. The control step only converts its message to
plain Python values and puts it on a queue; a writer thread encodes JSON
(msgspec), fills zstd chunks and flushes them to the OS at least every
``flush_interval`` seconds, so a crash (even SIGKILL) loses at most the last
``flush_interval`` of data. ``fsync`` is not called: a killed process loses
nothing the OS already has; only a power cut could.

File layout (all standard MCAP, readable by Foxglove and the ``mcap`` library
without this project):

* metadata record ``teleop``: ``format_version``, software versions, start
  time and the sha256 of everything else written at the start;
* metadata record ``parameters``: the caller's metadata dict, one key per
  entry, each value JSON-encoded (model sha256, every parameter, seeds);
* metadata record ``initial_state``: the full MuJoCo integration state
  (``mj_getState`` with ``mjSTATE_INTEGRATION``) as base64 of the raw
  little-endian float64 bytes, so it is restored bit for bit;
* one attachment per caller attachment (the MJCF files);
* four JSON channels with jsonschema (draft 2020-12) schemas, see
  :data:`CHANNEL_FIELDS`: ``/inputs``, ``/step``, ``/state``, ``/events``.

Log time of every message is the session time ``t`` (in [ns]); publish time is
the wall clock (Unix epoch, [ns]) at which the control thread handed it over.

Non-finite values are never written silently: a message holding NaN or inf is
written with those values as ``null`` and ``"nonfinite": true``, followed by an
``/events`` message of kind ``nonfinite`` naming the channel and the fields.

Reading (:func:`read_recording`) is a single streaming pass that needs no
footer. The policy for damaged files:

* not an MCAP file (empty, wrong magic, text): :class:`RecordingError`;
* cut off (a crash, a full disk, a partial copy): the records that are
  completely in the file are kept and ``Recording.truncated`` is true; only the
  torn last record is lost;
* damaged inside (any record that lies completely in the file but does not
  parse, a chunk whose CRC or decompression fails, a data-section, summary or
  attachment checksum mismatch): :class:`RecordingError` naming the byte
  offset. In a finished file (one that ends with the MCAP magic) every byte is
  covered by a CRC, so every flipped byte is detected. In a file without a
  footer, chunks (all messages) and attachments are covered; a flip in a
  record's length field can make the rest of the file look cut off (read as a
  truncation), a flip in an unused index record is harmless;
* unsupported ``format_version``: :class:`RecordingError`. Whether the file
  fits a given model is for the replay layer (:attr:`Recording.model_sha256`).
"""

from __future__ import annotations

import base64
import hashlib
import io
import json
import math
import platform
import queue
import struct
import sys
import tempfile
import threading
import time
import zlib
from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, BinaryIO, Collection, Literal, Mapping

import msgspec
import numpy as np
import zstandard
from mcap.opcode import Opcode
from mcap.records import (Attachment, Channel, Chunk, DataEnd, Footer, Message, MessageIndex, Metadata,
                          Schema, Statistics)
from mcap.data_stream import ReadDataStream
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from teleop.errors import ConfigError, RecordingError
from teleop.paths import read_regular

__all__ = [
    "CHANNEL_FIELDS",
    "CHANNEL_SCHEMAS",
    "EVENT_KINDS",
    "FORMAT_VERSION",
    "FieldSpec",
    "RecordedMessage",
    "Recorder",
    "Recording",
    "SUPPORTED_FORMAT_VERSIONS",
    "bench_recording_overhead",
    "read_recording",
    "session_filename",
    "summarize",
]

FORMAT_VERSION = 1
"""Version of the file layout described in this module; bump on any incompatible change."""

SUPPORTED_FORMAT_VERSIONS = frozenset({1})
"""The ``format_version`` values :func:`read_recording` accepts."""

_MAGIC = b"\x89MCAP0\r\n"

# Limits on what is read from a file, so that a damaged or hostile length field costs an
# error, not gigabytes. Each is far above what a session writes (a message is a few
# hundred bytes, a chunk at most about chunk_size, the metadata a few kB).
MAX_RECORDING_BYTES = 1 << 30
"""Largest recording file read [bytes] (it is read whole)."""
MAX_CHUNK_BYTES = 64 << 20
"""Largest chunk, compressed or not [bytes]; the Recorder's ``chunk_size`` is kept below it."""
MAX_DECODED_BYTES = 4 << 30
"""Largest total of decompressed chunk content in one file [bytes] (a zstd bomb stops here)."""
MAX_MESSAGE_BYTES = 1 << 20
"""Largest JSON message [bytes]; the Recorder drops (and notes) a larger one instead of writing it."""
MAX_METADATA_BYTES = 16 << 20
"""Largest metadata record [bytes] (parameters, initial state)."""
MAX_ATTACHMENT_BYTES = 256 << 20
"""Largest attachment [bytes] (an MJCF file or mesh, the learner snapshot)."""
MAX_OTHER_RECORD_BYTES = 64 << 20
"""Largest record of any other kind (schemas, channels, indexes, summary) [bytes]."""

FieldKind = Literal["int", "float", "bool", "str", "floats", "any"]


@dataclass(frozen=True)
class FieldSpec:
    """One field of a channel's JSON message."""

    name: str
    """Key in the JSON object."""
    kind: FieldKind
    """``int``, ``float`` (a JSON number), ``bool``, ``str``, ``floats`` (a list of numbers) or ``any``."""
    nullable: bool = False
    """Whether ``None`` (JSON ``null``) is allowed."""
    required: bool = True
    """Whether every message must carry the field."""
    doc: str = ""
    """Meaning and unit, copied into the JSON schema's ``description``."""


CHANNEL_FIELDS: Mapping[str, tuple[FieldSpec, ...]] = {
    "/inputs": (
        FieldSpec("step", "int", doc="control step index within the session"),
        FieldSpec("t", "float", doc="session time [s] at the start of the step"),
        FieldSpec("a", "floats", doc="action applied to the simulator, [vx, vz, grip] ([m/s], [m/s], [0, 1])"),
        FieldSpec("reset", "bool", doc="the simulator was reset to the start of a trial before this step"),
        FieldSpec("slot", "str", nullable=True, doc="target slot (upper, middle, lower) or null"),
        FieldSpec("trial", "int", required=False, doc="trial index within the session"),
    ),
    "/step": (
        FieldSpec("t", "float", doc="session time [s]"),
        FieldSpec("step", "int", required=False, doc="control step index within the session"),
        FieldSpec("trial", "int", required=False, doc="trial index within the session"),
        FieldSpec("s", "floats", doc="learner state s, (x [m], z [m], held)"),
        FieldSpec("aS", "floats", nullable=True, doc="supervisor action, null when not supervising"),
        FieldSpec("aA", "floats", doc="actor action aA = piA(s)"),
        FieldSpec("aE", "floats", doc="exploration aE ~ N(0, sigma)"),
        FieldSpec("k", "float", doc="gain k used in a = k(aA + aE) + (1 - k)aS (Figure 2)"),
        FieldSpec("a", "floats", doc="composite action sent to the environment"),
        FieldSpec("r", "float", doc="reward of the step"),
        FieldSpec("delta", "float", doc="TD error delta"),
        FieldSpec("supervisor_active", "bool", doc="the supervisor gave an action this step"),
    ),
    "/state": (
        FieldSpec("t", "float", doc="session time [s]"),
        FieldSpec("step", "int", required=False, doc="control step index within the session"),
        FieldSpec("qpos", "floats", doc="MuJoCo qpos, (nq,)"),
        FieldSpec("qvel", "floats", doc="MuJoCo qvel, (nv,)"),
    ),
    "/events": (
        FieldSpec("t", "float", doc="session time [s]"),
        FieldSpec("kind", "str", doc="one of EVENT_KINDS"),
    ),
}
"""The fields of every channel. ``t`` is passed separately to the Recorder methods;
every message may also carry ``nonfinite: true`` (set by the writer); ``/events``
messages carry free extra fields."""

EVENT_KINDS: Mapping[str, tuple[str, ...]] = {
    "trial_start": (),
    "trial_end": ("outcome", "slot"),
    "k_change": (),
    "operator_change": (),
    "nonfinite": ("channel", "fields"),
    "note": (),
}
"""Event kinds and the extra fields each requires (any other fields are free)."""

_JSON_TYPES: Mapping[str, Any] = {
    "int": {"type": "integer"},
    "float": {"type": ["number", "null"]},  # null only where a non-finite value was replaced
    "bool": {"type": "boolean"},
    "str": {"type": "string"},
    "floats": {"type": "array", "items": {"type": ["number", "null"]}},
    "any": {},
}


def _json_schema(topic: str, fields: tuple[FieldSpec, ...]) -> dict[str, Any]:
    """The jsonschema (draft 2020-12) of one channel, built from its :class:`FieldSpec` s."""
    props: dict[str, Any] = {}
    for f in fields:
        prop = dict(_JSON_TYPES[f.kind])
        if f.nullable:
            t = prop.get("type", [])
            t = [t] if isinstance(t, str) else list(t)
            prop["type"] = t + (["null"] if "null" not in t else [])
        if f.name == "kind" and topic == "/events":
            prop["enum"] = sorted(EVENT_KINDS)
        prop["description"] = f.doc
        props[f.name] = prop
    props["nonfinite"] = {
        "type": "boolean",
        "description": "set when non-finite values were written as null; see the nonfinite event",
    }
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "teleop" + topic.replace("/", "."),
        "type": "object",
        "properties": props,
        "required": [f.name for f in fields if f.required],
        "additionalProperties": topic == "/events",
    }


CHANNEL_SCHEMAS: Mapping[str, dict[str, Any]] = {
    topic: _json_schema(topic, fields) for topic, fields in CHANNEL_FIELDS.items()
}
"""The jsonschema written for every channel (derived from :data:`CHANNEL_FIELDS`)."""

_SCHEMA_NAMES = {"/inputs": "teleop.Inputs", "/step": "teleop.Step", "/state": "teleop.State",
                 "/events": "teleop.Event"}

# Exact Python types accepted per kind, checked in the caller thread: a set lookup on
# type(value) is the cheapest check there is; anything else takes the slow path.
_EXACT_TYPES: Mapping[str, frozenset[type]] = {
    "int": frozenset({int}),
    "float": frozenset({float, int}),
    "bool": frozenset({bool}),
    "str": frozenset({str}),
    "floats": frozenset({list}),
}


def _accepted(f: FieldSpec) -> frozenset[type] | None:
    """Exact types accepted for ``f`` (None: anything)."""
    if f.kind == "any":
        return None
    return _EXACT_TYPES[f.kind] | ({type(None)} if f.nullable else frozenset())


def _plain(value: Any) -> Any:
    """A copy of ``value`` made of plain Python values (arrays become lists, numpy scalars Python)."""
    if isinstance(value, np.ndarray):
        return value.tolist()  # a copy: later mutation of the array leaves the record alone
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    return value


_ndarray = np.ndarray


def _prepare(topic: str, accept: Mapping[str, frozenset[type] | None], required: frozenset[str],
             t: float, msg: Mapping[str, Any]) -> dict[str, Any]:
    """Validate ``msg`` against the channel's fields and return a plain copy with ``t`` set.

    Arrays become lists (``tolist`` copies, so the caller may reuse its buffers at once),
    lists are copied shallowly (their elements are numbers, immutable).
    """
    out: dict[str, Any] = {"t": t}
    for key, value in msg.items():
        try:
            ok = accept[key]
        except KeyError:
            if key == "t":
                if value != t:
                    raise ValueError(f"{topic}: msg['t'] = {value!r} differs from t = {t!r}") from None
                continue
            raise ValueError(f"{topic}: unknown field {key!r}; allowed: {sorted(accept)}") from None
        tv = type(value)
        if tv is _ndarray:
            value = value.tolist()
            tv = type(value)  # a 0-d array gives a scalar
        elif tv is list:
            value = value.copy()
        if ok is not None and tv not in ok:
            value = _plain(value)  # numpy scalars, tuples, subclasses
            tv = type(value)
            if tv not in ok:
                if value is None:
                    raise ValueError(f"{topic}: field {key!r} may not be None")
                kind = next(f.kind for f in CHANNEL_FIELDS[topic] if f.name == key)
                raise ValueError(f"{topic}: field {key!r} must be {kind}, got {tv.__name__}")
        out[key] = value
    if not required <= out.keys():
        raise ValueError(f"{topic}: missing fields {sorted(required - out.keys())}")
    return out


def _nonfinite_fields(data: Mapping[str, Any], prefix: str = "") -> list[str]:
    """Names of the fields of ``data`` that hold NaN or inf anywhere inside."""
    bad: list[str] = []
    for key, value in data.items():
        if type(value) is float:
            if not math.isfinite(value):
                bad.append(prefix + key)
        elif type(value) is list:
            try:
                total = sum(value)  # fast path: finite elements give a finite sum (bar overflow)
                if math.isfinite(total):
                    continue
            except TypeError:
                pass
            if _any_nonfinite(value):
                bad.append(prefix + key)
        elif type(value) is dict:
            bad.extend(_nonfinite_fields(value, prefix + key + "."))
    return bad


def _any_nonfinite(value: Any) -> bool:
    if isinstance(value, float):
        return not math.isfinite(value)
    if isinstance(value, (list, tuple)):
        return any(_any_nonfinite(v) for v in value)
    if isinstance(value, dict):
        return any(_any_nonfinite(v) for v in value.values())
    return False


def _enc_hook(obj: Any) -> Any:
    """msgspec fallback for values the caller thread left as numpy (e.g. inside event fields)."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"cannot encode {type(obj).__name__} as JSON")


def _software_versions() -> dict[str, str]:
    out = {"python_version": platform.python_version(), "platform": sys.platform}
    for dist in ("teleop", "mujoco", "mcap", "numpy", "msgspec", "zstandard"):
        try:
            out[f"{dist}_version"] = version(dist)
        except PackageNotFoundError:
            out[f"{dist}_version"] = "unknown"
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
_OP_MESSAGE, _OP_MESSAGE_INDEX = int(Opcode.MESSAGE), int(Opcode.MESSAGE_INDEX)
_OP_SCHEMA, _OP_CHANNEL = int(Opcode.SCHEMA), int(Opcode.CHANNEL)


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


_CLOSE = object()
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

    Raises:
        RecordingError: The file cannot be created or its start cannot be written.
        ConfigError: ``flush_interval`` or ``chunk_size`` is out of range.
    """

    def __init__(self, path: str | Path, *, metadata: Mapping[str, Any],
                 attachments: Mapping[str, bytes], initial_state: np.ndarray,
                 flush_interval: float = 0.5, chunk_size: int = 1 << 20) -> None:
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
        self._topics = list(CHANNEL_FIELDS)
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
                self._writer.add_attachment(create_time=now, log_time=0, name=name,
                                            media_type=_media_type(name), data=blob)
            self._channel_ids: dict[str, int] = {}
            for topic in self._topics:
                schema_id = self._writer.register_schema(
                    name=_SCHEMA_NAMES[topic], encoding="jsonschema",
                    data=json.dumps(CHANNEL_SCHEMAS[topic]).encode())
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
        if not (0.0 <= t <= t_after < 1.8e10):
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
        if not (t >= 0.0 and t < 1.8e10):  # log time is an unsigned 64-bit count of ns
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
        self._add(topic, t, pub_ns, payload)
        if bad:
            self._add("/events", t, pub_ns, self._encoder.encode(
                {"t": t, "kind": "nonfinite", "channel": topic, "fields": bad,
                 "sequence": self._sequence[topic] - 1}))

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
            self._writer.add_message(self._channel_ids[topic], round(t * 1e9), payload, pub_ns, seq)
        except Exception as exc:  # noqa: BLE001 - the writer thread must never die silently
            self._fail(exc)
        else:
            self._messages_written += 1


def _sha256_of_mapping(d: Mapping[str, str]) -> str:
    return hashlib.sha256(json.dumps(dict(d), sort_keys=True).encode()).hexdigest()


# ====================================================================== reading


@dataclass(frozen=True)
class RecordedMessage:
    """One message read back from a recording."""

    channel: str
    """Topic, e.g. ``/step``."""
    log_time_ns: int
    """Session time [ns]."""
    publish_time_ns: int
    """Wall clock (Unix epoch) [ns] at which the control thread queued it."""
    sequence: int
    """Index of the message within its channel (0, 1, 2, ...)."""
    data: dict[str, Any]
    """The decoded JSON object."""

    @property
    def t(self) -> float:
        """Session time [s] as recorded (exact float64)."""
        return float(self.data["t"])


@dataclass(frozen=True)
class Recording:
    """A session read back from its ``.mcap`` file."""

    path: Path
    """The file read."""
    format_version: int
    """Layout version of the file (one of :data:`SUPPORTED_FORMAT_VERSIONS`)."""
    metadata: dict[str, Any]
    """The metadata dict given to the Recorder (model sha256, parameters, seeds)."""
    software: dict[str, str]
    """Software versions and start time the Recorder added."""
    attachments: dict[str, bytes]
    """Embedded files (the MJCF), by name."""
    initial_state: np.ndarray
    """Full integration state at the start, (n,) float64, bit-exact."""
    channels: dict[str, list[RecordedMessage]]
    """Messages per topic in file order (the order they were queued)."""
    truncated: bool
    """The file has no complete footer (crash, full disk, partial copy); what was flushed is here."""
    messages: list[RecordedMessage] = field(repr=False, default_factory=list)
    """Every message of every channel in file order."""

    @property
    def model_sha256(self) -> str | None:
        """The ``model_sha256`` entry of the metadata, for the replay layer's model check."""
        value = self.metadata.get("model_sha256")
        return value if isinstance(value, str) else None

    @property
    def inputs(self) -> list[RecordedMessage]:
        """``/inputs`` messages."""
        return self.channels.get("/inputs", [])

    @property
    def steps(self) -> list[RecordedMessage]:
        """``/step`` messages."""
        return self.channels.get("/step", [])

    @property
    def states(self) -> list[RecordedMessage]:
        """``/state`` messages."""
        return self.channels.get("/state", [])

    @property
    def events(self) -> list[RecordedMessage]:
        """``/events`` messages."""
        return self.channels.get("/events", [])


def _torn(data: bytes, pos: int) -> bool:
    """Whether the record starting at ``pos`` runs past the end of the file."""
    if len(data) - pos < 9:
        return True
    _opcode, length = struct.unpack_from("<BQ", data, pos)
    return pos + 9 + length > len(data)


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class _Records(StreamReader):
    """mcap's StreamReader, leaving message index records unparsed.

    The messages are read from their chunks, so the index is not needed; parsing
    it costs as much as the messages themselves. Its bytes are still read (as the
    parent's padding), so the data-section CRC still covers them, and
    :data:`_SKIPPED` is yielded in its place, so the caller's offset moves past it.
    """

    def _read_record(self, opcode: int, length: int) -> Any:
        if opcode == 0:  # reserved by the MCAP spec: zeros where a record should start
            raise _ZeroFill()
        limit = _RECORD_LIMITS.get(opcode, MAX_OTHER_RECORD_BYTES)
        if length > limit:
            raise _TooLarge(f"a record (opcode {opcode:#04x}) of {length} bytes, above the {limit} teleop reads")
        if opcode == _OP_MESSAGE_INDEX:
            return _SKIPPED
        return super()._read_record(opcode, length)


class _ZeroFill(Exception):
    """A record starts with opcode 0: zero bytes (a file system's fill after a crash, or damage)."""


class _TooLarge(Exception):
    """A length field above the limit teleop reads (:data:`MAX_CHUNK_BYTES` and the others)."""


class _Skipped:
    """Stands for a record :class:`_Records` did not parse."""


_SKIPPED = _Skipped()

_RECORD_LIMITS = {int(Opcode.CHUNK): MAX_CHUNK_BYTES, int(Opcode.MESSAGE): MAX_MESSAGE_BYTES,
                  int(Opcode.METADATA): MAX_METADATA_BYTES, int(Opcode.ATTACHMENT): MAX_ATTACHMENT_BYTES}


_RECORD_HEAD = struct.Struct("<BQ")  # opcode, record length
_MESSAGE_FIELDS = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def _chunk_records(chunk: Chunk) -> list[Any]:
    """The records of a chunk, its CRC checked.

    Messages come as ``(channel_id, sequence, log_time, publish_time, data)`` tuples,
    schema and channel records as mcap's. mcap's ``breakup_chunk`` reads every
    message field by field through a stream object (a few µs each); this slices
    the decompressed bytes.

    Raises:
        ValueError: The CRC does not match, or a record runs past the chunk's end.
        zstandard.ZstdError: The data does not decompress.
    """
    if chunk.uncompressed_size > MAX_CHUNK_BYTES:
        raise ValueError(f"it claims {chunk.uncompressed_size} bytes of content, above the {MAX_CHUNK_BYTES} "
                         "teleop reads")
    if chunk.compression == "zstd":
        # zstd allocates what the frame header claims, whatever the output limit: check it first.
        claimed = zstandard.frame_content_size(chunk.data)
        if claimed not in (-1, chunk.uncompressed_size):
            raise ValueError(f"its zstd frame claims {claimed} bytes, the chunk {chunk.uncompressed_size}")
        data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
        if len(data) != chunk.uncompressed_size:
            raise ValueError(f"it decompresses to {len(data)} bytes, not the {chunk.uncompressed_size} it claims")
    elif chunk.compression == "":
        data = chunk.data
    else:  # not written by the Recorder; mcap knows how
        return [(r.channel_id, r.sequence, r.log_time, r.publish_time, r.data) if isinstance(r, Message) else r
                for r in breakup_chunk(chunk, validate_crc=True)]
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError(f"its content fails the chunk's CRC ({zlib.crc32(data)}, recorded {chunk.uncompressed_crc})")
    out: list[Any] = []
    off, n = 0, len(data)
    head, fields = _RECORD_HEAD.unpack_from, _MESSAGE_FIELDS.unpack_from
    while off < n:
        if n - off < 9:
            raise ValueError(f"a record header runs past the end of the chunk at {off}")
        opcode, length = head(data, off)
        body, off = off + 9, off + 9 + length
        if off > n:
            raise ValueError(f"a record runs past the end of the chunk at {body - 9}")
        if opcode == _OP_MESSAGE:
            if length < _MESSAGE_FIELDS.size:
                raise ValueError(f"a message record of {length} bytes at {body - 9}")
            out.append((*fields(data, body), data[body + _MESSAGE_FIELDS.size:off]))
        elif opcode == _OP_SCHEMA or opcode == _OP_CHANNEL:
            stream = ReadDataStream(io.BytesIO(data[body:off]))
            out.append(Schema.read(stream) if opcode == _OP_SCHEMA else Channel.read(stream))
    return out


def read_recording(path: str | Path, *, topics: Collection[str] | None = None) -> Recording:
    """Read a recording, tolerating a missing footer (a crash).

    Args:
        path: A ``.mcap`` file written by :class:`Recorder`.
        topics: Decode only these channels' messages; the others are checked as
            always (CRC, sequence numbers) but not decoded, and their lists in
            ``channels`` stay empty. None decodes every channel.

    Returns:
        The recording; ``truncated`` tells whether the file was cut off.

    Raises:
        RecordingError: The file cannot be read, is not a recording, is damaged
            inside, or has an unsupported ``format_version`` (one line naming the file).
    """
    path = Path(path)
    name = str(path)

    def check_head(head: bytes) -> None:
        if not head:
            raise RecordingError(f"{name!r} is empty, not a recording")
        if len(head) < 8 and _MAGIC.startswith(head):
            raise RecordingError(f"{name!r} was cut off before its metadata; nothing recorded")
        if head != _MAGIC:
            raise RecordingError(f"{name!r} is not an MCAP recording (it starts with {head!r})")

    # Only a regular file, its magic checked before the rest is read (teleop.paths).
    data = read_regular(path, "recording", RecordingError, MAX_RECORDING_BYTES, check_head, len(_MAGIC))
    finished = len(data) >= 16 and data[-8:] == _MAGIC

    def corrupt(pos: int, why: str) -> RecordingError:
        return RecordingError(f"{name!r} is corrupted at byte {pos} of {len(data)}: {why}")

    buf = io.BytesIO(data)
    reader = _Records(buf, emit_chunks=True, validate_crcs=True, record_size_limit=len(data))
    decoded = 0  # bytes of chunk content so far (MAX_DECODED_BYTES)
    records = reader.records
    md: dict[str, dict[str, str]] = {}
    md_at: dict[str, int] = {}  # where each metadata and attachment record starts
    attachments: dict[str, bytes] = {}
    att_at: dict[str, int] = {}
    # The data section's CRC (checked at its end) names no record. When it fails, the
    # records' own checksums below are checked first: they say which one is damaged.
    data_crc_failed: RecordingError | None = None
    schemas: dict[int, Any] = {}
    channel_topics: dict[int, str] = {}
    messages: list[RecordedMessage] = []
    statistics: Statistics | None = None
    footer: Footer | None = None
    data_end: DataEnd | None = None
    next_sequence: dict[int, int] = {}
    n_messages = 0
    wanted = None if topics is None else frozenset(topics)
    truncated = False
    pos = 8
    decode = msgspec.json.decode

    def check_version(teleop_md: Mapping[str, str]) -> int:
        # Checked as soon as the record is read: a newer layout may break every later check.
        try:
            fmt = int(teleop_md.get("format_version", ""))
        except ValueError:
            raise RecordingError(f"{name!r} has an unreadable format_version "
                                 f"{teleop_md.get('format_version')!r}") from None
        if fmt not in SUPPORTED_FORMAT_VERSIONS:
            raise RecordingError(f"{name!r} has format_version {fmt}; this teleop reads "
                                 f"{sorted(SUPPORTED_FORMAT_VERSIONS)}")
        return fmt

    def take(channel_id: int, sequence: int, log_time: int, publish_time: int, payload: bytes, at: int) -> None:
        nonlocal n_messages
        if "teleop" not in md:
            raise RecordingError(f"{name!r} is an MCAP file but not a teleop recording "
                                 "(messages before any 'teleop' metadata)")
        topic = channel_topics.get(channel_id)
        if topic is None:
            raise corrupt(at, f"message on unknown channel id {channel_id}")
        # The Recorder numbers each channel's messages 0, 1, 2, ...: a gap means a record
        # was lost in the middle (e.g. a chunk whose opcode was damaged and got skipped).
        expected = next_sequence.get(channel_id, 0)
        if sequence != expected:
            raise corrupt(at, f"messages missing on {topic} (sequence {expected} expected, found {sequence})")
        next_sequence[channel_id] = expected + 1
        n_messages += 1
        if wanted is not None and topic not in wanted:
            return
        if len(payload) > MAX_MESSAGE_BYTES:
            raise corrupt(at, f"a message on {topic} of {len(payload)} bytes, above the {MAX_MESSAGE_BYTES} "
                              "teleop reads")
        try:
            obj = decode(payload)
        except msgspec.DecodeError as exc:
            raise corrupt(at, f"message on {topic} is not JSON ({exc})") from None
        if not isinstance(obj, dict):
            raise corrupt(at, f"message on {topic} is not a JSON object")
        messages.append(RecordedMessage(topic, log_time, publish_time, sequence, obj))

    def take_records(recs: list[Any], at: int) -> None:
        for r in recs:
            if type(r) is tuple:
                take(*r, at)
            elif isinstance(r, Schema):
                schemas[r.id] = r
            elif isinstance(r, Channel):
                channel_topics[r.id] = r.topic
            elif isinstance(r, Message):
                take(r.channel_id, r.sequence, r.log_time, r.publish_time, r.data, at)

    while True:
        try:
            rec = next(records)
        except StopIteration:
            break
        except CRCValidationError as exc:
            if not isinstance(exc.record, DataEnd):
                raise corrupt(pos, _reason(exc)) from None
            data_crc_failed = corrupt(pos, "the data section fails its CRC, checked here at its end: a byte "
                                           "before this one is damaged, in a record without a checksum of its own")
            break
        except Exception as exc:  # noqa: BLE001 - parsing damaged bytes can raise anything
            if footer is not None and len(data) - pos == 8:
                raise corrupt(pos, "the closing MCAP magic is damaged") from None
            if isinstance(exc, _ZeroFill):
                if not finished and data.count(0, pos) == len(data) - pos:
                    truncated = True  # a zero-filled tail, as a crash can leave: cut off there
                    break
                raise corrupt(pos, "zero bytes where a record should start") from None
            if _torn(data, pos) and not finished:
                truncated = True
                break
            raise corrupt(pos, str(exc) if isinstance(exc, _TooLarge) else _reason(exc)) from None
        if isinstance(rec, Chunk):
            decoded += rec.uncompressed_size
            if decoded > MAX_DECODED_BYTES:
                raise corrupt(pos, f"its chunks hold more than the {MAX_DECODED_BYTES} bytes of messages "
                                   "teleop reads from one file")
            try:
                inner = _chunk_records(rec)
            except Exception as exc:  # noqa: BLE001 - CRC, zstd or parse errors of a damaged chunk
                why = str(exc) if type(exc) is ValueError else _reason(exc)
                raise corrupt(pos, f"a chunk of messages is damaged: {why}") from None
            take_records(inner, pos)
        elif rec is _SKIPPED:
            pass
        elif isinstance(rec, Message):
            take(rec.channel_id, rec.sequence, rec.log_time, rec.publish_time, rec.data, pos)
        elif isinstance(rec, Metadata):
            md[rec.name] = dict(rec.metadata)
            md_at[rec.name] = pos
            if rec.name == "teleop":
                check_version(md["teleop"])
        elif isinstance(rec, Attachment):
            attachments[rec.name] = bytes(rec.data)
            att_at[rec.name] = pos
        elif isinstance(rec, Statistics):
            statistics = rec
        elif isinstance(rec, Footer):
            footer = rec
        elif isinstance(rec, DataEnd):
            data_end = rec  # its CRC over the data section was checked by the StreamReader
        else:
            take_records([rec], pos)  # schema and channel records outside chunks
        pos = buf.tell()
    if footer is None and data_crc_failed is None:
        truncated = True

    if footer is not None and not truncated:
        if data_end is None:
            raise corrupt(pos, "the data-end record is missing, so the data section cannot be checked")
        _check_summary_crc(data, footer, corrupt)
    if statistics is not None and statistics.message_count != n_messages:
        raise corrupt(pos, f"summary counts {statistics.message_count} messages, the chunks hold {n_messages}")

    if "teleop" not in md:
        if data_crc_failed is not None:
            raise data_crc_failed
        if truncated:
            raise RecordingError(f"{name!r} was cut off before its metadata; nothing recorded")
        raise RecordingError(f"{name!r} is an MCAP file but not a teleop recording (no 'teleop' metadata)")
    teleop_md = md["teleop"]
    fmt = check_version(teleop_md)
    if "parameters" not in md or "initial_state" not in md:
        if truncated:
            raise RecordingError(f"{name!r} was cut off before its metadata; nothing recorded")
        raise corrupt(pos, "the parameters or initial_state metadata is missing")
    params_raw = md["parameters"]
    if _sha256_of_mapping(params_raw) != teleop_md.get("parameters_sha256"):
        raise corrupt(md_at.get("parameters", 8), "the parameters metadata does not match its checksum")
    try:
        metadata = {k: json.loads(v) for k, v in params_raw.items()}
        st = md["initial_state"]
        raw = base64.b64decode(st["base64"], validate=True)
        expected_att = json.loads(teleop_md.get("attachments_sha256", "{}"))
        if hashlib.sha256(raw).hexdigest() != teleop_md.get("initial_state_sha256"):
            raise corrupt(md_at.get("initial_state", 8), "the initial state does not match its checksum")
        initial_state = np.frombuffer(raw, dtype=st.get("dtype", "<f8")).astype(np.float64)
    except (ValueError, KeyError, TypeError, AttributeError) as exc:  # the checksums do not cover every field
        raise data_crc_failed or corrupt(md_at.get("parameters", 8),
                                         f"metadata does not decode ({_reason(exc)})") from None
    for att_name, digest in expected_att.items():
        blob = attachments.get(att_name)
        if blob is None:
            if truncated:
                raise RecordingError(f"{name!r} was cut off before its attachments; nothing recorded")
            raise corrupt(8, f"attachment {att_name!r} is missing")
        if hashlib.sha256(blob).hexdigest() != digest:
            raise corrupt(att_at[att_name], f"attachment {att_name!r} does not match its checksum")
    if data_crc_failed is not None:
        raise data_crc_failed

    channels: dict[str, list[RecordedMessage]] = {topic: [] for topic in CHANNEL_FIELDS}
    for m in messages:
        channels.setdefault(m.channel, []).append(m)
    software = {k: v for k, v in teleop_md.items() if not k.endswith("_sha256")}
    return Recording(path=path, format_version=fmt, metadata=metadata, software=software,
                     attachments=attachments, initial_state=initial_state, channels=channels,
                     truncated=truncated, messages=messages)


def _check_summary_crc(data: bytes, footer: Footer, corrupt: Any) -> None:
    """Check the footer's summary CRC (the mcap Python reader does not)."""
    if footer.summary_crc == 0:
        return
    footer_pos = len(data) - 8 - (9 + 20)
    end = footer_pos + 1 + 8 + 8 + 8  # the CRC covers the footer up to its own crc field
    start = footer.summary_start or footer_pos
    if not 0 < start <= footer_pos:
        raise corrupt(footer_pos, f"footer points at summary offset {start} outside the file")
    if zlib.crc32(data[start:end]) != footer.summary_crc:
        raise corrupt(start, "summary section fails its CRC")


# ====================================================================== summary and bench


def summarize(recording: Recording) -> dict[str, Any]:
    """A short summary for ``teleop inspect``.

    Returns:
        ``path``, ``format_version``, ``truncated``, ``duration_s`` (first to last
        message, session time [s]), ``messages`` (count per channel), ``trials``,
        ``outcomes`` (count per outcome of ``trial_end``), ``supervisor_share``
        (fraction of ``/step`` with the supervisor active, None without steps),
        ``nonfinite`` (count of nonfinite events), ``model_sha256``, ``metadata``,
        ``software``, ``attachments`` (name -> size [bytes]), ``initial_state_size``.
    """
    times = [m.log_time_ns for m in recording.messages]
    duration = (max(times) - min(times)) / 1e9 if times else 0.0
    trial_ends = [m.data for m in recording.events if m.data.get("kind") == "trial_end"]
    outcomes = Counter(str(e.get("outcome")) for e in trial_ends)
    steps = recording.steps
    share = (sum(bool(m.data.get("supervisor_active")) for m in steps) / len(steps)) if steps else None
    return {
        "path": str(recording.path),
        "format_version": recording.format_version,
        "truncated": recording.truncated,
        "duration_s": duration,
        "messages": {topic: len(msgs) for topic, msgs in recording.channels.items()},
        "trials": len(trial_ends),
        "outcomes": dict(sorted(outcomes.items())),
        "supervisor_share": share,
        "nonfinite": sum(1 for m in recording.events if m.data.get("kind") == "nonfinite"),
        "model_sha256": recording.model_sha256,
        "metadata": recording.metadata,
        "software": recording.software,
        "attachments": {n: len(b) for n, b in recording.attachments.items()},
        "initial_state_size": int(recording.initial_state.size),
    }


def _busy(n: int) -> int:
    """Fixed GIL-holding work standing in for a control step (sim + learner)."""
    acc = 0
    for i in range(n):
        acc += i * i
    return acc


def bench_recording_overhead(n_steps: int = 2000, *, work_us: float = 300.0,
                             gil_free_fraction: float = 0.8, repeats: int = 5,
                             directory: str | Path | None = None) -> dict[str, float]:
    """Measure what recording adds to a control step, against a baseline from the same run.

    Each fake step does a fixed amount of work (about ``work_us``, standing in
    for a headless session's step): the fraction ``gil_free_fraction`` without
    the GIL (``mj_step`` releases it, and physics is most of a headless step;
    stood in for by hashing a buffer), the rest GIL-holding Python (the
    learner, the session logic). It builds session-sized
    messages (/inputs, /step with 3-vectors, /state with nq = 16, nv = 15); the
    baseline hands them to a no-op, the recording run to a :class:`Recorder`
    (``inputs`` + ``step`` + ``state``, then ``close``). The writer thread runs
    concurrently and competes for the GIL, so its work shows in the step time.
    Wall time is what a session sees but is noisy on a shared machine; process
    CPU time (both threads) is the steadier measure of the same cost. Medians
    over ``repeats`` alternating runs.

    Args:
        n_steps: Control steps per run.
        work_us: Approximate work per step [µs].
        gil_free_fraction: Share of ``work_us`` done without the GIL, in [0, 1]; 0 is
            the worst case, where every µs the writer thread spends is taken from the step.
        repeats: Alternating baseline/recording runs; medians are reported.
        directory: Where to write the temporary recordings; a temporary folder when None.

    Returns:
        ``baseline_us_per_step`` and ``recording_us_per_step`` (wall [µs]),
        ``overhead_ratio`` (their ratio), ``cpu_baseline_us_per_step``,
        ``cpu_recording_us_per_step``, ``cpu_overhead_ratio`` (process CPU),
        ``caller_us_per_step`` (CPU of the control thread in the three calls),
        ``writer_us_per_message`` (CPU of the writer thread per message: encode,
        chunk, compress, write), ``writer_messages_per_s`` (its reciprocal), ``bytes_per_step``.
    """
    if n_steps < 1 or repeats < 1:
        raise ConfigError(f"n_steps and repeats must be >= 1, got {n_steps} and {repeats}")
    if not 0.0 <= gil_free_fraction <= 1.0:
        raise ConfigError(f"gil_free_fraction must be in [0, 1], got {gil_free_fraction}")
    rng = np.random.default_rng(0)
    # A pool of distinct values, so compression sees data like a session's, not one repeated vector.
    pool = 64
    qpos, qvel = rng.standard_normal((pool, 16)), rng.standard_normal((pool, 15))
    vec = rng.standard_normal((pool, 5, 3))
    blob = rng.bytes(1 << 16)
    per_py = per_hash = math.inf
    for _ in range(5):  # calibrate both kinds of work (fastest of five)
        t0 = time.perf_counter()
        _busy(2000)
        per_py = min(per_py, (time.perf_counter() - t0) / 2000)
        t0 = time.perf_counter()
        hashlib.sha256(blob).digest()  # hashlib releases the GIL for large buffers
        per_hash = min(per_hash, time.perf_counter() - t0)
    n_py = int((1.0 - gil_free_fraction) * work_us * 1e-6 / per_py)
    n_hash = int(round(gil_free_fraction * work_us * 1e-6 / per_hash))
    work_buf = blob * max(1, n_hash)

    def work() -> None:
        _busy(n_py)
        if n_hash:
            hashlib.sha256(work_buf).digest()

    def messages(i: int) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
        j = i % pool
        v = vec[j]
        return (
            {"step": i, "a": v[0], "reset": i == 0, "slot": "middle"},
            {"step": i, "s": v[1], "aS": v[2], "aA": v[3], "aE": v[4], "k": 0.5, "a": v[0],
             "r": -1.0, "delta": 0.25, "supervisor_active": True},
            {"step": i, "qpos": qpos[j], "qvel": qvel[j]},
        )

    def noop(t: float, msg: Mapping[str, Any]) -> None:
        return None

    def run(rec: Recorder | None, do_work: bool) -> tuple[float, float, float]:
        """(wall, process CPU, control-thread CPU) per step [µs], including close()."""
        f_in, f_step, f_state = (rec.inputs, rec.step, rec.state) if rec else (noop, noop, noop)
        w0, c0, th0 = time.perf_counter(), time.process_time(), time.thread_time()
        for i in range(n_steps):
            if do_work:
                work()
            m_in, m_step, m_state = messages(i)
            t = i * 0.05
            f_in(t, m_in)
            f_step(t, m_step)
            f_state(t, m_state)
        th = time.thread_time() - th0
        if rec is not None:
            rec.close()
        scale = 1e6 / n_steps
        return ((time.perf_counter() - w0) * scale, (time.process_time() - c0) * scale, th * scale)

    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        def recorder(name: str) -> Recorder:
            return Recorder(Path(tmp) / name, metadata={"bench": True}, attachments={},
                            initial_state=np.zeros(4))
        base, recd, calls, bytes_per_step = [], [], [], 0.0
        for rep in range(repeats):  # alternate, against drift of the machine's load
            base.append(run(None, True))
            recd.append(run(recorder(f"work{rep}.mcap"), True))
            bytes_per_step = (Path(tmp) / f"work{rep}.mcap").stat().st_size / n_steps
            empty = run(None, False)
            calls.append((run(recorder(f"calls{rep}.mcap"), False), empty))
    med = lambda xs: float(np.median(xs))  # noqa: E731
    b_wall, r_wall = med([x[0] for x in base]), med([x[0] for x in recd])
    b_cpu, r_cpu = med([x[1] for x in base]), med([x[1] for x in recd])
    caller = med([c[2] - e[2] for c, e in calls])
    writer = max(0.0, med([c[1] - c[2] for c, _ in calls]) / 3)  # CPU outside the control thread
    return {
        "n_steps": float(n_steps),
        "gil_free_fraction": float(gil_free_fraction),
        "baseline_us_per_step": b_wall,
        "recording_us_per_step": r_wall,
        "overhead_ratio": r_wall / b_wall,
        "cpu_baseline_us_per_step": b_cpu,
        "cpu_recording_us_per_step": r_cpu,
        "cpu_overhead_ratio": r_cpu / b_cpu,
        "caller_us_per_step": caller,
        "writer_us_per_message": writer,
        "writer_messages_per_s": 1e6 / writer if writer > 0 else math.inf,
        "bytes_per_step": bytes_per_step,
    }
