"""The recording format: its version, the limits a reader keeps, and every channel's fields.

See :mod:`teleop.recording` for the file layout. Every channel's JSON schema
(draft 2020-12) is derived from its :class:`FieldSpec` s, so a field is
declared once.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from typing import Any, Literal, Mapping

import numpy as np
from mcap.opcode import Opcode

__all__ = ["CHANNEL_FIELDS", "CHANNEL_SCHEMAS", "EVENT_FIELDS", "EVENT_KINDS", "FORMAT_VERSION", "FieldSpec",
           "SUPPORTED_FORMAT_VERSIONS"]

FORMAT_VERSION = 2
"""Version of the file layout described in this module; bump on any incompatible change.

2: log times are wall clock (``log_time_origin_ns`` in the ``teleop`` metadata plus
the session time), Foxglove scene channels. 1: log times were the session time."""

SUPPORTED_FORMAT_VERSIONS = frozenset({1, 2})
"""The ``format_version`` values :func:`read_recording` accepts (1: its log time origin is 0)."""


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

FieldKind = Literal["int", "float", "bool", "str", "floats", "strs", "any"]


_MAGIC = b"\x89MCAP0\r\n"
_OP_MESSAGE, _OP_MESSAGE_INDEX = int(Opcode.MESSAGE), int(Opcode.MESSAGE_INDEX)
_OP_SCHEMA, _OP_CHANNEL = int(Opcode.SCHEMA), int(Opcode.CHANNEL)

@dataclass(frozen=True)
class FieldSpec:
    """One field of a channel's JSON message."""

    name: str
    """Key in the JSON object."""
    kind: FieldKind
    """``int``, ``float`` (a JSON number), ``bool``, ``str``, ``floats`` (a list of numbers), ``strs``
    (a list of strings) or ``any`` (any JSON value)."""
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
messages carry the fields of :data:`EVENT_FIELDS` that their kind needs."""

EVENT_KINDS: Mapping[str, tuple[str, ...]] = {
    "trial_start": (),
    "trial_end": ("outcome", "slot"),
    "k_change": (),
    "settings": (),
    "operator_change": (),
    "nonfinite": ("channel", "fields"),
    "note": (),
}
"""Event kinds and the extra fields each requires (the others of :data:`EVENT_FIELDS` are optional)."""

EVENT_FIELDS: tuple[FieldSpec, ...] = (
    FieldSpec("trial", "int", required=False, doc="trial index within the session"),
    FieldSpec("slot", "str", nullable=True, required=False,
              doc="target slot (upper, middle, lower); in settings also random; null: as configured"),
    FieldSpec("state", "floats", required=False,
              doc="trial_start: full MuJoCo integration state after the reset (mjSTATE_INTEGRATION)"),
    FieldSpec("controller", "floats", required=False,
              doc="trial_start: the Cartesian controller's own targets after the reset"),
    FieldSpec("outcome", "str", required=False, doc="trial_end: success, timeout, failure or reset"),
    FieldSpec("time_s", "float", required=False, doc="trial_end: trial duration [s]"),
    FieldSpec("steps", "int", required=False, doc="trial_end: control steps in the trial"),
    FieldSpec("return_", "float", required=False, doc="trial_end: sum of the trial's rewards"),
    FieldSpec("s_next", "floats", required=False, doc="trial_end: learner state after the last step"),
    FieldSpec("channel", "str", required=False, doc="nonfinite: topic of the marked message"),
    FieldSpec("fields", "strs", required=False, doc="nonfinite: fields that held NaN or inf"),
    FieldSpec("sequence", "int", required=False, doc="nonfinite: sequence number of the marked message"),
    FieldSpec("text", "str", required=False, doc="note: what happened, in words"),
    FieldSpec("trial_step", "int", required=False, doc="note: control step within the trial"),
    FieldSpec("setting", "str", required=False, doc="note: the setting it concerns (learner, or an older "
                                                    "recording's changed setting)"),
    FieldSpec("value", "any", required=False, doc="note: the new value of the setting (older recordings)"),
    FieldSpec("client_id", "int", nullable=True, required=False,
              doc="operator_change: browser client now steering, null: nobody"),
    FieldSpec("previous", "int", nullable=True, required=False,
              doc="operator_change: browser client that steered before, null: nobody"),
    FieldSpec("k_mode", "str", required=False, doc="settings: where k comes from, slider or auto"),
    FieldSpec("k", "float", required=False, doc="settings, k_change: the slider's gain k"),
    FieldSpec("when_released", "str", required=False,
              doc="settings: nobody supervising, actor (k = 1) or hold (the world holds still)"),
    FieldSpec("learning", "bool", required=False, doc="settings: the learner updates"),
    FieldSpec("exploration", "bool", required=False, doc="settings: exploration noise aE is drawn"),
    FieldSpec("min_weight", "float", required=False, doc="settings: least weight of the supervisor's action"),
    FieldSpec("stochastic_k", "bool", required=False, doc="settings: k is the probability of the actor's action"),
    FieldSpec("max_time", "float", nullable=True, required=False, doc="settings: trial time limit [s]"),
    FieldSpec("mode", "str", required=False, doc="k_change (older recordings): slider or auto"),
    FieldSpec("slider", "float", required=False, doc="k_change (older recordings): the slider's k"),
)
"""Every extra field an ``/events`` message may carry, whatever its kind (the writer refuses others)."""

_JSON_TYPES: Mapping[str, Any] = {
    "int": {"type": "integer"},
    "float": {"type": ["number", "null"]},  # null only where a non-finite value was replaced
    "bool": {"type": "boolean"},
    "str": {"type": "string"},
    "floats": {"type": "array", "items": {"type": ["number", "null"]}},
    "strs": {"type": "array", "items": {"type": "string"}},
    "any": {},
}


def _json_schema(topic: str, fields: tuple[FieldSpec, ...]) -> dict[str, Any]:
    """The jsonschema (draft 2020-12) of one channel, built from its :class:`FieldSpec` s."""
    events = topic == "/events"
    props: dict[str, Any] = {}
    for f in fields + (EVENT_FIELDS if events else ()):
        prop = dict(_JSON_TYPES[f.kind])
        if f.nullable:
            t = prop.get("type", [])
            t = [t] if isinstance(t, str) else list(t)
            prop["type"] = t + (["null"] if "null" not in t else [])
        if f.name == "kind" and events:
            prop["enum"] = sorted(EVENT_KINDS)
        prop["description"] = f.doc
        props[f.name] = prop
    props["nonfinite"] = {
        "type": "boolean",
        "description": "set when non-finite values were written as null; see the nonfinite event",
    }
    schema: dict[str, Any] = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "teleop" + topic.replace("/", "."),
        "type": "object",
        "properties": props,
        "required": [f.name for f in fields if f.required],
        "additionalProperties": False,
    }
    if events:  # what each kind requires besides t and kind
        schema["allOf"] = [{"if": {"properties": {"kind": {"const": kind}}},
                            "then": {"required": list(needed)}} for kind, needed in EVENT_KINDS.items() if needed]
    return schema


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



def _sha256_of_mapping(d: Mapping[str, str]) -> str:
    return hashlib.sha256(json.dumps(dict(d), sort_keys=True).encode()).hexdigest()


