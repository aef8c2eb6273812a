"""Recording a session: an observer that turns its trials and steps into a recording.

:func:`start_recording` adds a :class:`SessionRecorder` to a session on the peg
task; it writes what re-simulation needs (``/inputs``, the full state at every
trial start), what the learner saw (``/step``), the state for playback
(``/state``) and the events (trial starts and ends, settings, operators). The
session knows nothing of it: the recorder hears of the session like any other
observer (:class:`teleop.session.Observer`).

Every message's ``t`` is the session clock (control steps since the session
started times ``control_dt``), one monotonic time for all channels; per-trial
times restart at 0 and cannot order a file. /inputs and /step carry the start
of their step, /state its end, events the moment they happen. The log time is
that clock on the wall: the session's start (the wall clock when recording
began, less the session time so far) plus ``t``. The Foxglove scene channels
are drawn from the MJCF with its visual geoms, also when the session runs
without them.
"""

from __future__ import annotations

import gzip
import hashlib
import logging
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import asdict
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from teleop.errors import ConfigError, ModelError
from teleop.paths import read_regular, scene_path
from teleop.recording.foxglove import SceneChannels
from teleop.recording.writer import Recorder, session_filename
from teleop.sim import load_model

_log = logging.getLogger(__name__)

__all__ = ["LEARNER_ATTACHMENT", "SessionRecorder", "model_files", "model_sha256", "recording_of", "recording_path", "start_recording",
           "stop_recording"]

LEARNER_ATTACHMENT = "learner.npz.gz"
"""Name of the attachment holding the learner as it was when the recording started
(its ``.npz`` file, gzip-compressed: mostly untouched initial weights, ~1 MB becomes a few kB)."""

MAX_MODEL_FILE_BYTES = 128 << 20
"""Largest MJCF file (or mesh, texture) read into a recording or checked against one [bytes]."""


def model_files(scene: str | Path | None = None) -> dict[str, bytes]:
    """The MJCF scene and every file it pulls in (includes, meshes, textures), by relative name.

    Args:
        scene: The scene file; None for the built-in ``models/scene.xml``.

    Returns:
        ``{name: bytes}``, names relative to the scene's folder (posix style),
        the scene itself first.

    Raises:
        ModelError: A file is missing or is not XML.
    """
    scene = Path(scene) if scene is not None else scene_path()
    root_dir = scene.resolve().parent
    out: dict[str, bytes] = {}
    todo = [scene.resolve()]
    while todo:
        path = todo.pop(0)
        name = path.relative_to(root_dir).as_posix() if path.is_relative_to(root_dir) else path.name
        if name in out:
            continue
        # A regular file only (an include naming a FIFO or /dev/zero would hang here).
        blob = read_regular(path, "model file", ModelError, MAX_MODEL_FILE_BYTES)
        out[name] = blob
        if path.suffix.lower() != ".xml":
            continue
        try:
            tree = ET.fromstring(blob)
        except ET.ParseError as exc:
            raise ModelError(f"model file {str(path)!r} is not XML: {exc}") from None
        for el in tree.iter():
            ref = el.get("file")
            if ref:
                # MuJoCo resolves includes and assets against the main file's folder.
                todo.append((root_dir / ref).resolve())
    return out


def model_sha256(files: dict[str, bytes]) -> str:
    """sha256 over the model's files (name, length and content of each, sorted by name).

    The MJCF text, not the compiled model, so that the same scene has the same
    digest under every MuJoCo version.
    """
    h = hashlib.sha256()
    for name in sorted(files):
        blob = files[name]
        h.update(name.encode())
        h.update(b"\0")
        h.update(len(blob).to_bytes(8, "little"))
        h.update(blob)
    return h.hexdigest()


def _scene_of(sim: Any, digest: str) -> SceneChannels | None:
    """The Foxglove scene of ``sim``'s world, drawn from its MJCF with the visual geoms (a headless
    session compiles it without them); None, with a warning, if it cannot be built.

    A session with the visual geoms (the browser's) lends its model (only read); otherwise the
    compiled model is kept per model digest: compiling it at every recording would stall a
    live session (this runs under its lock) for tens of ms.
    """
    try:
        model = sim.model if getattr(sim, "visual", False) else _VISUAL_MODELS.get(digest)
        if model is None:
            model = load_model(sim.model_path)
            if (model.nq, model.nbody) != (sim.model.nq, sim.model.nbody):
                model = sim.model  # not the same world: draw what the session has
            if len(_VISUAL_MODELS) >= 8:
                _VISUAL_MODELS.clear()
            _VISUAL_MODELS[digest] = model
        return SceneChannels(model)
    except Exception as exc:  # noqa: BLE001 - the recording matters more than its drawing
        _log.warning("recording without the Foxglove scene channels: %s", exc)
        return None


_VISUAL_MODELS: dict[str, mujoco.MjModel] = {}


def _settings_fields(settings: Any) -> dict[str, Any]:
    return asdict(settings)


class SessionRecorder:
    """Records a session on the peg task to an MCAP file (a session observer).

    Created by :func:`start_recording`; :meth:`stop` closes the file.

    Attributes:
        recorder: The file writer.
        path: The file being written.
    """

    def __init__(self, session: Any, path: Path) -> None:
        sim = session.task.sim
        if session._trial_steps > 0:
            # After mj_step the derived kinematics the controller reads (site pose,
            # Jacobian) are one physics step older than qpos, and mj_getState does
            # not hold them. Recomputing them here makes the recorded start state
            # reproducible (replay runs the same mj_forward); between trials they
            # are fresh already and this is skipped, so the session is unchanged.
            mujoco.mj_forward(sim.model, sim.data)
            session._obs = None  # derived kinematics changed: observe afresh
        files = model_files(sim.model_path)
        state, controller = sim.integration_state(), sim.controller_state()
        cfg = session.config
        digest = model_sha256(files)
        metadata: dict[str, Any] = {
            "model_sha256": digest,
            "model_files": list(files),
            "parameters": session.parameters(),
            "learner": asdict(session.learner.config),
            "seeds": {"master": cfg.seed,
                      "derivation": "np.random.SeedSequence(master).spawn(3): slot draw, task (peg jitter), learner"},
            "supervisor": None if session.supervisor is None else session.supervisor.name,
            "settings": _settings_fields(session.settings),
            "state_layout": {"integration": int(state.size), "controller": int(controller.size),
                             "spec": "mjSTATE_INTEGRATION"},
            "start": {"step": session.steps, "trial": session.trial, "trial_step": session._trial_steps},
            "control_dt": sim.config.control_dt,
        }
        with tempfile.TemporaryDirectory() as tmp:
            snap = Path(tmp) / LEARNER_ATTACHMENT
            session.learner.save(snap)
            # mtime=0: the same learner gives the same bytes.
            learner_blob = gzip.compress(snap.read_bytes(), 6, mtime=0)
        origin = time.time_ns() - round(session.session_time * 1e9)
        self.recorder = Recorder(path, metadata=metadata, attachments={**files, LEARNER_ATTACHMENT: learner_blob},
                                 initial_state=np.concatenate([state, controller]), scene=_scene_of(sim, digest),
                                 log_time_origin_ns=max(origin, 0))
        self.path = self.recorder.path
        self._learner = session.learner
        self._sim = sim
        if session._trial_steps == 0:
            self.on_trial_start(session)
        else:
            self.recorder.event(session.session_time, "note", text="recording started mid-trial",
                                trial=session.trial, trial_step=session._trial_steps)

    # -- observer hooks (called under the session's lock) -----------------------------------
    def on_trial_start(self, session: Any) -> None:
        # A reset draws a new peg jitter: replay restores this post-reset state
        # (physics and controller) instead of drawing again.
        self.recorder.event(session.session_time, "trial_start", trial=session.trial, slot=session.task.target,
                            state=self._sim.integration_state(), controller=self._sim.controller_state())

    def on_step(self, session: Any, rec: Any) -> None:
        """Queue the step's /inputs, /step and /state messages, in one item."""
        r = self.recorder
        step = session.steps - 1  # this step's index in the session, from 0
        dt = session.control_dt
        t = step * dt
        if session.learner is not self._learner:  # replaced without a word: the bars' snapshot ends here
            r.event(t, "note", text="learner replaced", setting="learner")
            self._learner = session.learner
        d = self._sim.data
        r.control_step(t, t + dt, step=step, trial=rec.trial, reset=session._trial_steps == 1,
                       slot=session.task.target, a=rec.a, s=rec.s, a_super=rec.a_super, a_actor=rec.a_actor,
                       a_explore=rec.a_explore, k=rec.k, r=rec.r, delta=rec.delta,
                       supervisor_active=rec.supervisor_active, qpos=d.qpos, qvel=d.qvel)

    def on_trial_end(self, session: Any, result: Any) -> None:
        # s_next: the learner state after the trial's last step, which that step's
        # update saw; the next /step message is already past the reset.
        self.recorder.event(session.session_time, "trial_end", trial=result.trial, slot=result.slot,
                            outcome=result.outcome, time_s=result.time_s, steps=result.steps,
                            return_=result.return_, s_next=session.task.observe().s)

    def on_event(self, session: Any, kind: str, fields: dict[str, Any]) -> None:
        if kind == "note" and fields.get("setting") == "learner":
            self._learner = session.learner
        self.recorder.event(session.session_time, kind, **fields)

    def on_settings(self, session: Any, settings: Any) -> None:
        self.recorder.event(session.session_time, "settings", **_settings_fields(settings))

    def stop(self, session: Any) -> Path:
        """Stop hearing the session and close the file; returns its path.

        Raises:
            RecordingError: Writing failed at some point (the file holds what was written).
        """
        with session.lock:
            if self in session.observers:
                session.remove_observer(self)
                self.recorder.event(session.session_time, "note", text="recording stopped")
        self.recorder.close()  # outside the lock: it waits for the writer thread
        return self.path


def recording_of(session: Any) -> SessionRecorder | None:
    """The recorder observing ``session``, or None."""
    return next((o for o in list(session.observers) if isinstance(o, SessionRecorder)), None)


def recording_path(session: Any) -> Path | None:
    """The file ``session`` is being recorded to, or None."""
    rec = recording_of(session)
    return None if rec is None else rec.path


def start_recording(session: Any, path: str | Path) -> Path:
    """Start recording ``session`` to an ``.mcap`` file (any thread).

    The file starts with the metadata (every parameter, seeds, versions, model
    sha256), the MJCF files and a snapshot of the learner as attachments, and the
    full initial state. Called between trials (as ``teleop run --record`` does)
    the current trial is recorded whole; called mid-trial, the recording starts
    at the next control step.

    Args:
        session: A session on the peg task.
        path: The file to create, or an existing directory: then a new file named
            by the start time (``session-YYYYmmdd-HHMMSS.mcap``).

    Returns:
        The file being written (its recorder: :func:`recording_of`).

    Raises:
        RecordingError: The file cannot be created (exists, no permission, ...).
        ConfigError: A recording is already running.
    """
    p = Path(path)
    if p.is_dir():
        p = session_filename(p)
    with session.lock:
        running = recording_of(session)
        if running is not None:
            raise ConfigError(f"already recording to {str(running.path)!r}; stop that recording first")
        rec = SessionRecorder(session, p)
        session.add_observer(rec)
    return rec.path


def stop_recording(session: Any) -> Path | None:
    """Stop the recording of ``session``, if any; returns its file.

    Raises:
        RecordingError: Writing failed at some point (the file holds what was written).
    """
    rec = recording_of(session)
    return None if rec is None else rec.stop(session)
