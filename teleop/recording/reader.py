"""The recording reader: one streaming pass that tolerates a missing footer, and its damage policy.

The policy for damaged files:

* not an MCAP file (empty, wrong magic, text): :class:`RecordingError`;
* cut off (a crash, a full disk, a partial copy): the records that are
  completely in the file are kept and ``Recording.truncated`` is true; only the
  torn last record is lost;
* damaged inside (any record that lies completely in the file but does not
  parse, a chunk whose CRC or decompression fails, a data-section, summary or
  attachment checksum mismatch): :class:`RecordingError` naming the byte
  offset. In a finished file every byte is covered by a CRC, so every flipped
  byte is detected; in a file without a footer, chunks and attachments are;
* a length field above the limits of :mod:`teleop.recording.schema`: refused
  before anything is allocated for it;
* unsupported ``format_version``: :class:`RecordingError`. Whether the file
  fits a given model is for the replay layer (:attr:`Recording.model_sha256`).

mcap's reader parses records one field at a time; two things here are the
project's own: the limits (checked where mcap's stream reader reads a record's
length, :class:`_Records`) and a chunk parser that slices messages out of the
decompressed bytes (:func:`_chunk_records`), which keeps ``replay --verify``'s
read time to a fraction of its re-simulation.
"""

from __future__ import annotations

import base64
import hashlib
import io
import json
import struct
import zlib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Collection, Mapping

import msgspec
import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Message, Metadata, Schema, Statistics
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from teleop.errors import RecordingError
from teleop.paths import read_regular
from teleop.recording.schema import (CHANNEL_FIELDS, MAX_ATTACHMENT_BYTES, MAX_CHUNK_BYTES, MAX_DECODED_BYTES,
                                     MAX_MESSAGE_BYTES, MAX_METADATA_BYTES, MAX_OTHER_RECORD_BYTES,
                                     MAX_RECORDING_BYTES, SUPPORTED_FORMAT_VERSIONS, _MAGIC, _OP_CHANNEL,
                                     _OP_MESSAGE, _OP_MESSAGE_INDEX, _OP_SCHEMA, _sha256_of_mapping)

__all__ = ["RecordedMessage", "Recording", "read_recording", "summarize"]


@dataclass(frozen=True)
class RecordedMessage:
    """One message read back from a recording."""

    channel: str
    """Topic, e.g. ``/step``."""
    log_time_ns: int
    """MCAP log time [ns]: :attr:`Recording.log_time_origin_ns` plus the session time (Unix epoch;
    format 1: the session time alone). The session time itself is :attr:`t`."""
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
    def log_time_origin_ns(self) -> int:
        """Wall clock (Unix epoch) [ns] at session time 0, which every log time counts from; 0 in format 1."""
        try:
            return int(self.software.get("log_time_origin_ns", 0))
        except ValueError:
            return 0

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



def summarize(recording: Recording) -> dict[str, Any]:
    """A short summary for ``teleop inspect``.

    Returns:
        ``path``, ``format_version``, ``truncated``, ``duration_s`` (first to last
        message [s]; log times differ by session time), ``messages`` (count per channel), ``trials``,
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


