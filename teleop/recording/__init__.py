"""Session recording to MCAP: a writer thread fed by a queue, a tolerant reader, a session observer.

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
  :data:`CHANNEL_FIELDS`: ``/inputs``, ``/step``, ``/state``, ``/events``;
* when the recorder is given a scene, three more in Foxglove's published
  schemas (:mod:`~teleop.recording.foxglove`): ``/scene``, ``/tf``, ``/scene/target``.

Log time of every message is the wall clock (Unix epoch, [ns]): the
``log_time_origin_ns`` of the ``teleop`` metadata plus the session time ``t``,
which the message also carries (format 1 wrote the session time alone);
publish time is the wall clock at which the control thread handed it over.

Non-finite values are never written silently: a message holding NaN or inf is
written with those values as ``null`` and ``"nonfinite": true``, followed by an
``/events`` message of kind ``nonfinite`` naming the channel and the fields.

The package: :mod:`~teleop.recording.schema` (format and channel fields),
:mod:`~teleop.recording.writer` (:class:`Recorder`), :mod:`~teleop.recording.reader`
(:func:`read_recording` and its damage policy) and
:mod:`~teleop.recording.session` (:class:`SessionRecorder`, the observer that
records a session's steps).
"""

from teleop.recording.reader import RecordedMessage, Recording, read_recording, summarize
from teleop.recording.schema import (CHANNEL_FIELDS, CHANNEL_SCHEMAS, EVENT_FIELDS, EVENT_KINDS, FORMAT_VERSION,
                                     SUPPORTED_FORMAT_VERSIONS, FieldSpec)
from teleop.recording.writer import Recorder, session_filename

__all__ = [
    "CHANNEL_FIELDS",
    "CHANNEL_SCHEMAS",
    "EVENT_FIELDS",
    "EVENT_KINDS",
    "FORMAT_VERSION",
    "FieldSpec",
    "RecordedMessage",
    "Recorder",
    "Recording",
    "SUPPORTED_FORMAT_VERSIONS",
    "read_recording",
    "session_filename",
    "summarize",
]
