"""Replay of recorded sessions: bit-exact re-simulation, playback data, learning from recordings.

A recording (:mod:`teleop.recording`) holds, per control step, the action the
simulator received (``/inputs``), the learner's view of the step (``/step``) and
the state after it (``/state``); at every trial start the full post-reset state
(``mj_getState`` with ``mjSTATE_INTEGRATION`` plus the Cartesian controller's
own state, :meth:`teleop.sim.ArmSim.controller_state`). This module

* opens a session's recording (:func:`open_session_recording`: metadata,
  MJCF and learner snapshot attachments, initial state);
* checks that a recording belongs to the model at hand (:func:`check_model`,
  sha256 over the MJCF files, :func:`model_sha256`);
* re-simulates it (:func:`verify`): the same :meth:`ArmSim.step`, the same
  action per step, the recorded post-reset state restored at every trial start
  (a reset draws a random peg jitter, which replay must not draw again), and
  reports the largest deviation of qpos from the recorded ``/state``. On the
  same MuJoCo version and machine it is exactly 0. Trials are independent given
  their start states, so they are re-simulated in parallel processes;
* rebuilds the bars the person saw (:func:`recorded_bars`) by replaying the
  learner's recorded updates from the learner snapshot attached at the start;
* trains a fresh learner from recordings (:func:`train`).

"As recorded" in :func:`train`: the recorded transitions (s, aS, aE, k, r, s')
are fed to a fresh learner, but its actor's own ``aA = πA(s)`` is recomputed,
so the supervisory error of Eq. 1 is ``aS − aA_fresh`` (the recorded aA belongs
to another actor and would teach the fresh one the old actor's mistakes), and
the TD error is the fresh critic's δ on the recorded reward and states (the
recorded δ came from the old critic). The recorded aE and k are used as they
were, so the exploration term ``k δ aE`` credits the exploration that actually
happened.
"""

from __future__ import annotations

import functools
import logging
import math
import multiprocessing
import os
import pickle
import tempfile
import threading
import time
import zlib
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, NamedTuple, Sequence

import mujoco
import numpy as np

from teleop.errors import ConfigError, RecordingError
from teleop.paths import scene_path, write_files
from teleop.recording.session import LEARNER_ATTACHMENT, model_files, model_sha256

if TYPE_CHECKING:
    from teleop.learner import SupervisedActorCritic
    from teleop.recording import Recording
    from teleop.sim import ArmSim, SimConfig

_log = logging.getLogger(__name__)

__all__ = [
    "LEARNER_ATTACHMENT",
    "RecordedSession",
    "RecordedStep",
    "TrainResult",
    "VerifyResult",
    "recorded_start",
    "check_model",
    "extract_model",
    "format_summary",
    "load",
    "model_files",
    "model_sha256",
    "replayed_supervisor",
    "recorded_bars",
    "sim_config_of",
    "train",
    "verify",
]


_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION

MAX_LEARNER_SNAPSHOT_BYTES = 1 << 30
"""Largest learner snapshot decompressed from a recording [bytes] (a gzip bomb stops here)."""


# ====================================================================== model identity


def check_model(recording: Recording, model_path: str | Path | None = None) -> str:
    """Check that ``recording`` was made with the model at ``model_path``.

    Args:
        recording: A recording read by :func:`teleop.recording.read_recording`.
        model_path: The scene to replay with; None for the built-in one.

    Returns:
        The model's sha256.

    Raises:
        RecordingError: The digests differ or the recording has none (one line).
    """
    current = model_sha256(model_files(model_path))
    recorded = recording.model_sha256
    where = "the built-in scene" if model_path is None else repr(str(model_path))
    if recorded is None:
        raise RecordingError(f"{str(recording.path)!r} names no model_sha256; it cannot be checked against {where}")
    if recorded != current:
        names = ", ".join(sorted(n for n in recording.attachments if n != LEARNER_ATTACHMENT)) or "none"
        raise RecordingError(
            f"{str(recording.path)!r} was recorded with a different model (sha256 {recorded[:12]}...) than "
            f"{where} (sha256 {current[:12]}...); pass that scene with --model (the recording holds "
            f"its MJCF files, {names}: teleop inspect FILE --extract-model DIR writes them out)"
        )
    return current


def _model_mismatch(recording: Recording, model_path: str | Path | None = None) -> str | None:
    """Why ``recording`` does not fit the model (:func:`check_model`'s message), or None if it does."""
    try:
        check_model(recording, model_path)
    except RecordingError as exc:
        return str(exc)
    return None


def extract_model(path: str | Path, directory: str | Path) -> Path:
    """Write the MJCF files a recording holds to ``directory``; returns the scene's path.

    For a recording made with another version of the scene: replay it with
    ``--model DIRECTORY/scene.xml``. Existing files are never replaced.

    Raises:
        RecordingError: Not a recording, it holds no MJCF, or a file exists already.
    """
    from teleop.recording import read_recording

    rec = read_recording(path)
    names = [n for n in rec.metadata.get("model_files") or [] if n in rec.attachments]
    if not names:
        raise RecordingError(f"{str(rec.path)!r} holds no MJCF files")
    out = Path(directory)
    if out.exists() and not out.is_dir():
        raise RecordingError(f"--extract-model: {str(out)!r} is a file; give a folder (new, or one without those files)")
    targets = []
    for name in names:  # every check before the first file is written: a refusal leaves nothing behind
        target = (out / name).resolve()
        if not target.is_relative_to(out.resolve()):
            raise RecordingError(f"{str(rec.path)!r} names a model file outside its folder: {name!r}")
        if target.exists():
            raise RecordingError(f"{str(target)!r} exists already; extract into an empty folder")
        targets.append(target)
    def writer(blob: bytes) -> Callable[[Path], None]:
        return lambda p: p.write_bytes(blob)

    try:  # whole files or none, whatever signal arrives; never over an existing file
        write_files({target: writer(rec.attachments[name]) for name, target in zip(names, targets)},
                    replace=False)
    except OSError as exc:
        why = "exists already; extract into an empty folder" if isinstance(exc, FileExistsError) \
            else f"cannot be written: {exc.strerror or exc}"
        raise RecordingError(f"{str(exc.filename2 or exc.filename or out)!r} {why}") from None
    return out / names[0]


# ====================================================================== writing


# ====================================================================== reading


@dataclass(frozen=True, eq=False)
class RecordedStep:
    """One control step of a recording, from its /inputs, /step and /state messages."""

    step: int
    """Index of the step in the session."""
    trial: int
    """Trial number (from 1)."""
    t: float
    """Session time at the start of the step [s]."""
    reset: bool
    """The step is the first of its trial (the world was reset before it)."""
    slot: str | None
    """Target slot."""
    a: np.ndarray
    """Action applied, (3,)."""
    s: np.ndarray | None
    """Learner state, (3,); None if the /step message is missing (cut-off file)."""
    a_super: np.ndarray | None
    """aS, (3,), or None when not supervising."""
    a_actor: np.ndarray | None
    """aA, (3,)."""
    a_explore: np.ndarray | None
    """aE, (3,)."""
    k: float
    """Gain used."""
    r: float
    """Reward."""
    delta: float
    """TD error as recorded."""
    qpos: np.ndarray | None
    """MuJoCo qpos after the step, (nq,); None if /state is missing."""
    learning: bool
    """Learning was on in this step (from the settings and their change events)."""
    changes: tuple[tuple[str, Any], ...] = ()
    """Runtime settings changed just before this step, in order: ``("k_mode", "slider")``,
    ``("k", 0.4)``, ``("learning", False)``, ``("exploration", ...)``, ``("when_released", ...)``."""


@dataclass
class RecordedSession:
    """A recording laid out for replay: steps in order, trial starts and ends."""

    recording: Recording
    """The file as read."""
    steps: list[RecordedStep]
    """Every step with its /inputs message, in order."""
    trial_starts: dict[int, dict[str, Any]]
    """trial -> its trial_start event (``state``, ``controller``, ``slot``)."""
    trial_ends: dict[int, dict[str, Any]]
    """trial -> its trial_end event (``outcome``, ``s_next``, ...)."""
    events: list[dict[str, Any]]
    """Every /events message, in order."""
    initial_state: np.ndarray
    """Integration state at the start, (n,)."""
    initial_controller: np.ndarray
    """Controller state at the start, (4,)."""
    learner_valid_until: int = field(default=-1)
    """Steps (from 0) up to which the attached learner snapshot plus recorded updates
    reproduce the session's learner (a "learner replaced" note ends it)."""

    @property
    def metadata(self) -> dict[str, Any]:
        return self.recording.metadata

    @property
    def control_dt(self) -> float:
        return float(self.metadata.get("control_dt") or self.metadata["parameters"]["sim"]["control_dt"])

    def trials(self) -> list[int]:
        """Trial numbers that have steps, in order."""
        seen: dict[int, None] = {}
        for st in self.steps:
            seen.setdefault(st.trial, None)
        return list(seen)


def _vec(x: Any) -> np.ndarray | None:
    if x is None:
        return None
    # null inside a list was a non-finite value (the writer marks it): NaN here.
    return np.array([math.nan if v is None else v for v in x], dtype=np.float64)


def _num(x: Any) -> float:
    return math.nan if x is None else float(x)


class RecordedStart(NamedTuple):
    """What ``teleop run --supervisor replay:FILE`` starts from (:func:`recorded_start`)."""

    slot: str | None
    """The target slot of the first recorded trial; None when no trial started."""
    parameters: dict[str, Any]
    """Every recorded parameter (``Session.parameters``; empty when the metadata has none)."""
    slots: list[str]
    """The target slot of every trial that started and stepped in the recording, in order."""
    same_model: bool
    """Whether it was recorded with the model given (the built-in one for None)."""


def recorded_start(path: str | Path, model_path: str | Path | None = None) -> RecordedStart:
    """The target slots of a recording's trials, its session's parameters, and whether
    it was recorded with the model at ``model_path`` (None: the built-in one).

    What ``teleop run --supervisor replay:FILE`` starts from unless told otherwise.
    Reads only the metadata, ``/events`` and ``/inputs``.

    Raises:
        RecordingError: Not a recording, damaged or incompatible (one line).
    """
    from teleop.recording import read_recording

    rec = read_recording(path, topics=("/events", "/inputs"))
    stepped = {m.data.get("trial") for m in rec.inputs}  # the next trial starts as the last one ends
    slots = [m.data.get("slot") for m in rec.events
             if m.data.get("kind") == "trial_start" and m.data.get("trial") in stepped]
    slots = [x for x in slots if isinstance(x, str)]
    params = rec.metadata.get("parameters") or {}
    return RecordedStart(slots[0] if slots else None, dict(params) if isinstance(params, dict) else {}, slots,
                         _model_mismatch(rec, model_path) is None)


def load(path: str | Path, model_path: str | Path | None = None, *, check: bool = True) -> RecordedSession:
    """Read a recording and lay it out for replay.

    Args:
        path: The ``.mcap`` file.
        model_path: The scene it should belong to; None for the built-in one.
        check: Check the model's sha256 (:func:`check_model`).

    Raises:
        RecordingError: Not a recording, damaged, incompatible, or a different model (one line).
    """
    from teleop.recording import read_recording

    rec = read_recording(path)
    if check:
        check_model(rec, model_path)
    name = str(rec.path)
    n_int = _integration_size(rec)
    try:
        md = rec.metadata
        settings = _settings(md.get("settings") or {})
        learning = bool(settings.get("learning", md["parameters"]["session"].get("learning", True)))
        in_force = dict(settings)
        steps_by: dict[int, dict[str, Any]] = {}
        order: list[int] = []
        starts: dict[int, dict[str, Any]] = {}
        ends: dict[int, dict[str, Any]] = {}
        events: list[dict[str, Any]] = []
        learning_at: dict[int, bool] = {}
        changes_at: dict[int, tuple[tuple[str, Any], ...]] = {}
        pending: list[tuple[str, Any]] = []
        valid_until: int | None = None
        for m in rec.messages:
            d = m.data
            if m.channel == "/events":
                events.append(d)
                kind = d.get("kind")
                if kind == "trial_start":
                    starts[int(d["trial"])] = d
                elif kind == "trial_end":
                    ends[int(d["trial"])] = d
                elif kind == "settings":  # the whole value: what changed is what differs
                    new = _settings(d)
                    pending += [(k, v) for k, v in new.items() if in_force.get(k) != v]
                    in_force.update(new)
                    learning = bool(in_force.get("learning", learning))
                elif kind == "k_change":  # recordings before the settings event
                    pending += [("k_mode", d["mode"]), ("k", float(d["slider"]))]
                elif kind == "note" and d.get("setting") in _OLD_NOTED:
                    pending.append((d["setting"], d["value"]))
                    if d["setting"] == "learning":
                        learning = bool(d["value"])
                elif kind == "note" and d.get("setting") == "learner" and valid_until is None:
                    valid_until = len(order)
                continue
            i = int(d["step"])
            entry = steps_by.get(i)
            if entry is None:
                entry = steps_by[i] = {}
                order.append(i)
                learning_at[i] = learning
                changes_at[i] = tuple(pending)  # emitted just before the step's messages
                pending = []
            entry[m.channel] = d
        steps: list[RecordedStep] = []
        for i in order:
            e = steps_by[i]
            inp = e.get("/inputs")
            if inp is None:
                continue  # /step or /state without its /inputs: a cut-off tail
            st = e.get("/step") or {}
            state = e.get("/state")
            steps.append(RecordedStep(
                step=i, trial=int(inp.get("trial", st.get("trial", 0))), t=float(inp["t"]),
                reset=bool(inp["reset"]), slot=inp.get("slot"), a=_vec(inp["a"]),
                s=_vec(st.get("s")), a_super=_vec(st.get("aS")), a_actor=_vec(st.get("aA")),
                a_explore=_vec(st.get("aE")), k=_num(st.get("k", math.nan)), r=_num(st.get("r", math.nan)),
                delta=_num(st.get("delta", math.nan)),
                qpos=None if state is None else _vec(state["qpos"]), learning=learning_at[i],
                changes=changes_at[i],
            ))
        for i in range(1, len(steps)):
            if steps[i].step <= steps[i - 1].step:
                raise RecordingError(f"{name!r}: control steps out of order ({steps[i - 1].step} then {steps[i].step})")
    except RecordingError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise RecordingError(f"{name!r} is not a usable session recording: missing or malformed "
                             f"field ({type(exc).__name__}: {exc})") from None
    return RecordedSession(
        recording=rec, steps=steps, trial_starts=starts, trial_ends=ends, events=events,
        initial_state=rec.initial_state[:n_int].copy(), initial_controller=rec.initial_state[n_int:].copy(),
        learner_valid_until=len(steps) if valid_until is None else valid_until,
    )


_OLD_NOTED = ("learning", "exploration", "when_released", "min_weight", "stochastic_k", "max_time")
"""Settings that recordings before the settings event noted one by one."""
_SETTING_NAMES = ("k_mode", "k", "slot", "when_released", "learning", "exploration", "min_weight", "stochastic_k",
                  "max_time")


def _settings(d: dict[str, Any]) -> dict[str, Any]:
    """The runtime settings a recorded dict holds, by :class:`teleop.session.Settings` names."""
    out = {k: d[k] for k in _SETTING_NAMES if k in d}
    if "k_slider" in d:  # the name in recordings before the settings event
        out["k"] = d["k_slider"]
    if "k" in out:
        out["k"] = float(out["k"])
    return out


def replayed_supervisor(path: str | Path) -> Any:
    """A :class:`~teleop.supervisors.ReplayedSupervisor` of a recording's supervisor actions and settings.

    Raises:
        RecordingError: The file is not a usable recording (one line).
    """
    from teleop.supervisors import ReplayedSupervisor

    rs = load(path, check=False)  # supervisor actions fit any model; the session checks its own
    settings = _settings(dict(rs.metadata.get("settings") or {}))
    settings.pop("slot", None)  # the replayed trials' slots are set one by one (next_slot)
    by_trial: dict[int, list[np.ndarray | None]] = {}
    changes: dict[int, list[tuple]] = {}
    slots: dict[int, str | None] = {}
    ks: dict[int, list[float]] = {}
    for st in rs.steps:
        step_changes = tuple((k, v) for k, v in st.changes if k != "slot")
        if st.trial not in rs.trial_starts:
            settings.update(step_changes)  # joined mid-trial: skipped, its settings carry on
            continue
        by_trial.setdefault(st.trial, []).append(st.a_super)
        ks.setdefault(st.trial, []).append(st.k)
        changes.setdefault(st.trial, []).append(step_changes)
        slots.setdefault(st.trial, st.slot)
    order = sorted(by_trial)
    if not order:
        raise RecordingError(f"{str(path)!r} holds no recorded trial to replay as a supervisor"
                             + (" (cut off before its first flush)" if rs.recording.truncated else ""))
    if rs.recording.truncated:
        _log.warning("replayed supervisor from %s: the file was cut off (crash or partial copy); "
                     "its last trial ends where the recording does", path)
    resets = [rs.trial_ends.get(t, {}).get("outcome") == "reset" for t in order]
    return ReplayedSupervisor([by_trial[t] for t in order], [slots[t] for t in order],
                              changes=[changes[t] for t in order], initial_settings=settings, resets=resets,
                              metadata=rs.metadata, source=str(path), ks=[ks[t] for t in order])


def _integration_size(rec: Recording) -> int:
    """How many numbers of the initial state are MuJoCo's (the rest is the controller's).

    Raises:
        RecordingError: The layout is missing or does not fit the initial state.
    """
    name = str(rec.path)
    try:
        layout = rec.metadata["state_layout"]
        n_int, n_ctrl = int(layout["integration"]), int(layout["controller"])
    except (KeyError, TypeError, ValueError) as exc:
        raise RecordingError(f"{name!r} is not a usable session recording: missing or malformed "
                             f"field ({type(exc).__name__}: {exc})") from None
    if rec.initial_state.size != n_int + n_ctrl:
        raise RecordingError(f"{name!r}: initial state has {rec.initial_state.size} numbers, "
                             f"the layout says {n_int} + {n_ctrl}")
    return n_int


def sim_config_of(session: RecordedSession | Recording) -> SimConfig:
    """The recorded controller settings as a :class:`~teleop.sim.SimConfig`.

    Raises:
        RecordingError: A recorded setting is unknown to this version (incompatible).
    """
    from teleop.sim import SimConfig

    rec = session.recording if isinstance(session, RecordedSession) else session
    try:
        values = rec.metadata["parameters"]["sim"]
    except (KeyError, TypeError) as exc:
        raise RecordingError(f"{str(rec.path)!r} is not a usable session recording: missing or malformed "
                             f"field ({type(exc).__name__}: {exc})") from None
    return _config(SimConfig, values, str(rec.path))


def _config(cls: type, values: dict[str, Any], name: str) -> Any:
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise RecordingError(f"{name!r} was recorded with {cls.__name__} settings this teleop does not know: "
                             f"{unknown}; it is incompatible with this version")
    try:
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})
    except (TypeError, ConfigError) as exc:
        raise RecordingError(f"{name!r} has unusable {cls.__name__} settings: {exc}") from None


# ====================================================================== re-simulation


@dataclass(frozen=True)
class VerifyResult:
    """The outcome of :func:`verify`."""

    path: Path
    """The recording."""
    steps: int
    """Control steps re-simulated."""
    compared: int
    """Steps whose qpos was compared with the recorded /state."""
    trials: int
    """Trials (segments starting at a recorded state) re-simulated."""
    max_deviation: float
    """Largest |qpos − recorded qpos| over every compared step and coordinate."""
    worst_step: int | None
    """Session step of the largest deviation (None when it is 0)."""
    sim_seconds: float
    """Simulated time re-simulated [s]."""
    wall_seconds: float
    """Wall time of the re-simulation, reading included [s]."""
    resim_seconds: float
    """Wall time of the re-simulation alone [s]."""
    jobs: int
    """Processes used."""
    truncated: bool
    """The file was cut off (a crash); its prefix was verified."""
    skipped: int
    """Steps not compared: the last step of an ``unstable`` trial (its recorded state
    is already the reset one) and steps whose /state was cut off."""

    @property
    def speed(self) -> float:
        """Simulated seconds per wall second (reading included)."""
        return self.sim_seconds / self.wall_seconds if self.wall_seconds > 0 else math.inf

    @property
    def exact(self) -> bool:
        return self.max_deviation == 0.0 and self.compared > 0


@dataclass(frozen=True)
class _Segment:
    state: np.ndarray
    controller: np.ndarray
    actions: np.ndarray  # (n, 3)
    expected: np.ndarray  # (n, nq), NaN rows where nothing is compared
    compare: np.ndarray  # (n,) bool
    step_ids: np.ndarray  # (n,)


_WORKER_SIM: dict[tuple[str, str], ArmSim] = {}


def _worker_sim(model_path: str, sim_config: SimConfig, visual: bool = False) -> ArmSim:
    """This process's simulator for re-simulation, loaded once; without what only draws
    unless ``visual`` (the same physics, ~5 % faster: ``load_model``)."""
    from teleop.sim import ArmSim

    key = (model_path, repr(sim_config), visual)
    sim = _WORKER_SIM.get(key)
    if sim is None:
        sim = _WORKER_SIM[key] = ArmSim(model_path, sim_config, visual=visual)
    return sim


def _start_segment(sim: ArmSim, seg: _Segment) -> None:
    """Put ``sim`` in the recorded start state of ``seg`` (physics and controller)."""
    m, d = sim.model, sim.data
    mujoco.mj_setState(m, d, seg.state, _STATE_SPEC)
    # The live session ran mj_forward on this state too (ArmSim.reset, or
    # Session.start_recording): the controller reads the derived kinematics.
    mujoco.mj_forward(m, d)
    sim.set_controller_state(seg.controller)


def _resimulate(model_path: str, sim_config: SimConfig, seg: _Segment, visual: bool = False) -> tuple[float, int]:
    """Re-simulate one segment; returns (max deviation, index of it in the segment)."""
    sim = _worker_sim(model_path, sim_config, visual)
    m, d = sim.model, sim.data
    _start_segment(sim, seg)
    n = len(seg.actions)
    out = np.empty((n, m.nq))
    step = sim.step
    qpos = d.qpos
    for i in range(n):
        step(seg.actions[i])
        out[i] = qpos
    if not seg.compare.any():
        return 0.0, -1
    dev = np.abs(out[seg.compare] - seg.expected[seg.compare]).max(axis=1)
    j = int(np.argmax(dev))
    return float(dev[j]), int(np.flatnonzero(seg.compare)[j])


_VERIFY_TOPICS = frozenset({"/inputs", "/state", "/events"})
"""What re-simulation reads: the actions, the states to compare with, the trial starts and ends (not /step)."""


def _segments(rec: Recording, nq: int) -> tuple[list[_Segment], int]:
    """The recording as re-simulation segments, one per trial; and the count of steps not compared.

    Each segment starts at its recorded ``trial_start`` state (the first may start at
    the initial state). Works on the raw messages, with one array conversion per
    segment, so that reading costs little next to the physics.

    Raises:
        RecordingError: Steps out of order, a trial without its start state, malformed fields.
    """
    name = str(rec.path)
    n_int = _integration_size(rec)
    try:
        starts: dict[int, dict[str, Any]] = {}
        unstable: set[int] = set()
        for m in rec.events:
            d = m.data
            kind = d.get("kind")
            if kind == "trial_start":
                starts[int(d["trial"])] = d
            elif kind == "trial_end":
                (unstable.add if d.get("outcome") == "unstable" else unstable.discard)(int(d["trial"]))
        qpos_of = {int(m.data["step"]): m.data["qpos"] for m in rec.states}
        inputs = [m.data for m in rec.inputs]
        if any("trial" not in d for d in inputs):
            # "trial" is optional in /inputs; /step names it too (read only when needed).
            from teleop.recording import read_recording

            steps = rec.steps or read_recording(rec.path).steps
            trial_of = {int(m.data["step"]): int(m.data.get("trial", 0)) for m in steps}
            inputs = [d if "trial" in d else {**d, "trial": trial_of.get(int(d["step"]), 0)} for d in inputs]
        segs: list[_Segment] = []
        skipped = 0
        start = (rec.initial_state[:n_int].copy(), rec.initial_state[n_int:].copy())
        cur: list[dict[str, Any]] = []
        last = -1

        def close() -> None:
            nonlocal skipped
            if not cur:
                return
            n = len(cur)
            ids = [int(d["step"]) for d in cur]
            expected = np.full((n, nq), np.nan)
            compare = np.zeros(n, dtype=bool)
            rows, values = [], []
            end_unstable = int(cur[-1]["trial"]) in unstable
            for j, i in enumerate(ids):
                q = qpos_of.get(i)
                # The last step of an unstable trial: its recorded state is already the reset one.
                if q is None or len(q) != nq or (end_unstable and j == n - 1):
                    skipped += 1
                    continue
                rows.append(j)
                values.append(q)
            if rows:
                expected[rows] = np.array(values, dtype=np.float64)  # null (non-finite) becomes NaN
                compare[rows] = True
            actions = np.array([d["a"] for d in cur], dtype=np.float64)
            segs.append(_Segment(start[0], start[1], actions, expected, compare, np.array(ids)))

        for d in inputs:
            i = int(d["step"])
            if i <= last:
                raise RecordingError(f"{name!r}: control steps out of order ({last} then {i})")
            last = i
            if d["reset"]:
                close()
                cur = []
                ev = starts.get(int(d["trial"]))
                if ev is not None:
                    start = (np.asarray(ev["state"], dtype=np.float64),
                             np.asarray(ev["controller"], dtype=np.float64))
                elif segs:  # only the very first trial may start from the initial state alone
                    raise RecordingError(f"{name!r}: trial {d['trial']} has no trial_start state; cannot re-simulate")
            cur.append(d)
        close()
    except RecordingError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise RecordingError(f"{name!r} is not a usable session recording: missing or malformed "
                             f"field ({type(exc).__name__}: {exc})") from None
    return segs, skipped


def _fork_map(fn: Callable[[Any], Any], items: Sequence[Any], jobs: int) -> list[Any]:
    """``[fn(x) for x in items]`` in this process and ``jobs - 1`` forked children.

    Every process takes the next item from a counter in shared memory, so they
    share the work however long each item takes, and this process works too
    instead of waiting. The children inherit ``fn`` and ``items`` (nothing is
    pickled on the way out) and send their results back through a pipe. Items a
    child took but did not deliver (it died) are computed here.

    Raises:
        Exception: Whatever ``fn`` raised, in this process or (re-raised here) in a child.
    """
    counter = multiprocessing.RawValue("l", 0)
    lock = multiprocessing.Lock()

    def work() -> list[tuple[int, Any]]:
        out = []
        while True:
            with lock:
                i = counter.value
                counter.value = i + 1
            if i >= len(items):
                return out
            out.append((i, fn(items[i])))

    children = []
    for _ in range(jobs - 1):
        read_fd, write_fd = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: work, report, and leave without running the parent's exit handlers
            code = 0
            try:
                os.close(read_fd)
                try:
                    payload = pickle.dumps((True, work()))
                except Exception as exc:  # noqa: BLE001 - handed to the parent, which raises it
                    payload = pickle.dumps((False, exc))
                with os.fdopen(write_fd, "wb") as f:
                    f.write(payload)
            except BaseException:  # noqa: BLE001 - nothing may escape a forked child
                code = 1
            finally:
                os._exit(code)
        os.close(write_fd)
        children.append((pid, read_fd))
    reports = []
    try:
        results = dict(work())
    finally:  # wait for the children even if this process's share failed
        for pid, read_fd in children:
            with os.fdopen(read_fd, "rb") as f:
                reports.append(f.read())
            os.waitpid(pid, 0)
    for blob in reports:
        try:
            ok, payload = pickle.loads(blob)
        except Exception:  # noqa: BLE001 - the child died before it reported
            continue
        if not ok:
            raise payload
        results.update(payload)
    return [results[i] if i in results else fn(items[i]) for i in range(len(items))]


def verify(path: str | Path, model_path: str | Path | None = None, *, jobs: int | None = None) -> VerifyResult:
    """Re-simulate a recording and compare every qpos with the recorded one.

    Args:
        path: The ``.mcap`` file.
        model_path: The scene it was recorded with; None for the built-in one.
        jobs: Processes to spread the trials over; None uses every core.

    Returns:
        The deviation and speed; ``max_deviation == 0`` on the same MuJoCo and machine.

    Raises:
        RecordingError: Not a recording, damaged, incompatible, a different model,
            or a state that does not fit the model (one line).
    """
    from teleop.recording import read_recording

    t0 = time.perf_counter()
    rec = read_recording(path, topics=_VERIFY_TOPICS)
    check_model(rec, model_path)
    name = str(rec.path)
    sim_config = sim_config_of(rec)
    mp = str(model_path) if model_path is not None else str(scene_path())
    try:
        sim = _worker_sim(mp, sim_config)
    except ConfigError as exc:
        raise RecordingError(f"{name!r}: its settings do not fit the model: {exc}") from None
    need = mujoco.mj_stateSize(sim.model, _STATE_SPEC)
    n_int = _integration_size(rec)
    if n_int != need:
        raise RecordingError(f"{name!r}: recorded state has {n_int} numbers, "
                             f"the model's integration state {need}")
    segs, skipped = _segments(rec, sim.model.nq)
    for seg in segs:
        if seg.state.size != need or seg.controller.shape != (4,):
            raise RecordingError(f"{name!r}: a trial_start state does not fit the model")
    n_jobs = max(1, min(jobs or (os.cpu_count() or 1), len(segs)))
    t1 = time.perf_counter()
    # Longest segments first, so no process is left with a long one at the end.
    order = sorted(range(len(segs)), key=lambda i: -len(segs[i].actions))
    by_length = [segs[i] for i in order]
    resim = functools.partial(_resimulate, mp, sim_config)
    if n_jobs == 1:
        done = [resim(seg) for seg in by_length]
    elif "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1:
        # fork is fast (the children inherit the loaded model and the segments) but
        # unsafe in a process with other threads (a lock held at the fork stays held).
        done = _fork_map(resim, by_length, n_jobs)
    else:
        ctx = multiprocessing.get_context("forkserver" if "forkserver" in multiprocessing.get_all_start_methods()
                                          else "spawn")
        try:
            with ProcessPoolExecutor(n_jobs, mp_context=ctx) as pool:
                done = list(pool.map(resim, by_length))
        except BrokenProcessPool:  # workers could not start (e.g. no importable __main__)
            n_jobs = 1
            done = [resim(seg) for seg in by_length]
    results: list[tuple[float, int]] = [(0.0, -1)] * len(segs)
    for i, r in zip(order, done):
        results[i] = r
    # That ran without the geoms that only draw. Their absence changes nothing in
    # MuJoCo's physics, but a deviation reported must never be its doing: a trial
    # that deviates runs again on the model with everything.
    for i, (dev, _) in enumerate(results):
        if dev != 0:  # NaN too
            results[i] = _resimulate(mp, sim_config, segs[i], visual=True)
    t2 = time.perf_counter()
    worst, worst_step = 0.0, None
    for seg, (dev, j) in zip(segs, results):
        if dev > worst or (math.isnan(dev) and not math.isnan(worst)):
            worst, worst_step = dev, int(seg.step_ids[j])
    n_steps = sum(len(s.actions) for s in segs)
    return VerifyResult(
        path=rec.path, steps=n_steps, compared=sum(int(s.compare.sum()) for s in segs),
        trials=len(segs), max_deviation=worst, worst_step=worst_step,
        sim_seconds=n_steps * sim_config.control_dt, wall_seconds=time.perf_counter() - t0,
        resim_seconds=t2 - t1, jobs=n_jobs, truncated=rec.truncated, skipped=skipped,
    )


# ====================================================================== learning from recordings


def _transitions(rs: RecordedSession) -> Iterable[tuple[RecordedStep, np.ndarray, bool, bool]]:
    """(step, s_next, terminal, first_of_trial) for every step whose transition is complete."""
    steps = rs.steps
    for i, st in enumerate(steps):
        if st.s is None or st.a_explore is None:
            continue
        nxt = steps[i + 1] if i + 1 < len(steps) else None
        first = st.reset or i == 0
        if nxt is not None and nxt.trial == st.trial and not nxt.reset and nxt.s is not None:
            yield st, nxt.s, False, first
            continue
        end = rs.trial_ends.get(st.trial)
        if end is None or end.get("s_next") is None:
            continue  # cut off before the trial's end: the transition is unknown
        # As in Session.step: a reset by hand ends the trial without a terminal update,
        # and a timeout bootstraps (time is not part of the learner's state).
        yield st, _vec(end["s_next"]), end.get("outcome") not in ("reset", "timeout"), first


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train` did."""

    recordings: int
    """Files used."""
    transitions: int
    """Learner updates made (over all epochs)."""
    trials: int
    """Recorded trials passed through (per epoch)."""
    supervised_share: float
    """Share of the transitions with a supervisor action and k < 1."""
    epochs: int
    """Passes over the recordings."""
    cut_off: tuple[str, ...] = ()
    """Files that were cut off (a crash): used up to their last flush."""


def _learner_for(rs: RecordedSession, seed: int | None) -> SupervisedActorCritic:
    from teleop.tasks.peg import make_learner, recorded_configs

    name = str(rs.recording.path)
    try:
        session, setup = recorded_configs(rs.metadata["parameters"])
    except (KeyError, TypeError, ConfigError) as exc:
        raise RecordingError(f"{name!r} has unusable session parameters: {exc}") from None
    seed = session.get("seed", 0) if seed is None else seed
    return make_learner(setup, sim_config_of(rs), np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2]))


def train(paths: Sequence[str | Path], save: str | Path, *, model_path: str | Path | None = None,
          epochs: int = 1, seed: int | None = None) -> TrainResult:
    """Pass recorded sessions through a fresh learner and save it.

    For every recorded step, in order, with ``begin_trial`` at every trial start:
    ``aA = πA(s)`` of the fresh actor, then ``update(s, aA, aE, aS, k, r, s',
    terminal)`` with the recorded aE, aS, k, r and states (see the module
    docstring for why aA is recomputed). Steps of a trial cut off before its end
    are used up to the last complete transition.

    Args:
        paths: Recordings (same model and learner parameters: the first one's are used),
            or one recording.
        save: The ``.npz`` to write the learner to.
        model_path: The scene they were recorded with; None for the built-in one.
        epochs: Passes over all recordings.
        seed: Seed of the fresh learner's generator; None takes the first recording's.

    Raises:
        RecordingError: A file is unusable or from another model.
        ConfigError: No files, or ``epochs`` < 1.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]  # one recording (a string is not a list of its characters)
    if not paths:
        raise ConfigError("teleop train needs at least one recording")
    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise ConfigError(f"epochs must be an integer >= 1, got {epochs!r}")
    sessions = [load(p, model_path) for p in paths]
    learner = _learner_for(sessions[0], seed)
    n = supervised = trials = 0
    for _ in range(epochs):
        trials = 0
        for rs in sessions:
            for st, s_next, terminal, first in _transitions(rs):
                if first:
                    learner.begin_trial()
                    trials += 1
                a_actor = learner.act(st.s)
                learner.update(st.s, a_actor, st.a_explore, st.a_super, st.k, st.r, s_next, terminal)
                n += 1
                supervised += st.a_super is not None and st.k < 1.0
    if n == 0:
        raise RecordingError(f"{', '.join(repr(str(p)) for p in paths)}: no complete control step to learn "
                             "from (cut off before the first flush?); no learner written")
    learner.save(save)
    return TrainResult(recordings=len(sessions), transitions=n, trials=trials,
                       supervised_share=supervised / n, epochs=epochs,
                       cut_off=tuple(str(rs.recording.path) for rs in sessions if rs.recording.truncated))


# ====================================================================== playback data


def _gunzip(blob: bytes, limit: int) -> bytes:
    """gzip-decompressed ``blob``, or OSError if it would exceed ``limit`` bytes."""
    d = zlib.decompressobj(wbits=31)
    out = d.decompress(blob, limit + 1)
    if len(out) > limit or d.unconsumed_tail:
        raise OSError(f"the learner snapshot decompresses to more than {limit} bytes")
    return out


def recorded_bars(rs: RecordedSession, horizon: int | None = None) -> tuple[np.ndarray, int]:
    """The bars the person saw at every step, rebuilt from the learner snapshot.

    The learner attached at the start is loaded and the session's own updates
    are replayed (recorded aA, aE, aS, k, r, states; only where learning was
    on), so its actor is the session's at every step. Each step's rebuilt aA is
    checked against the recorded one; from the first mismatch (or a "learner
    replaced" note) on, no bars are given.

    Args:
        rs: The recording.
        horizon: Steps of the forecast; None = 1 s (as :meth:`Session.predict_steps`).

    Returns:
        ``(bars, n_valid)``: ``bars`` is (n_steps, horizon, 2) [m], NaN where unknown;
        steps ``0 .. n_valid - 1`` have bars.
    """
    from teleop.learner import SupervisedActorCritic
    from teleop.sim import predict

    sim_config = sim_config_of(rs)
    h = horizon if horizon is not None else max(1, round(1.0 / sim_config.control_dt))
    n = len(rs.steps)
    bars = np.full((n, h, 2), np.nan)
    blob = rs.recording.attachments.get(LEARNER_ATTACHMENT)
    if blob is None:
        return bars, 0
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "learner.npz"
        try:
            p.write_bytes(_gunzip(blob, MAX_LEARNER_SNAPSHOT_BYTES))
            learner = SupervisedActorCritic.load(p)
        except (ConfigError, OSError, EOFError, zlib.error):
            return bars, 0
    trans = {st.step: (s_next, terminal) for st, s_next, terminal, _ in _transitions(rs)}
    valid = 0
    for i, st in enumerate(rs.steps[: rs.learner_valid_until]):
        if st.s is None or st.a_actor is None:
            break
        if st.reset:
            learner.begin_trial()
        if not np.array_equal(learner.act(st.s), st.a_actor):
            break
        bars[i] = predict(learner.act, st.s, sim_config, h)
        valid = i + 1
        if st.learning:
            tr = trans.get(st.step)
            if tr is None:
                break
            learner.update(st.s, st.a_actor, st.a_explore, st.a_super, st.k, st.r, tr[0], tr[1])
    return bars, valid


# ====================================================================== inspect


def format_summary(path: str | Path, model_path: str | Path | None = None) -> tuple[str, bool, str | None]:
    """The text ``teleop inspect`` prints: duration, trials and outcomes, supervisor share, metadata.

    Returns:
        ``(text, truncated, model_error)``: the summary, whether the file was cut
        off, and why it does not fit the model at ``model_path`` (None if it does):
        a recording of another model is still summarised.

    Raises:
        RecordingError: Not a recording, damaged or incompatible.
    """
    from teleop.recording import read_recording, summarize

    rec = read_recording(path)
    model_error = _model_mismatch(rec, model_path)
    s = summarize(rec)
    md = rec.metadata
    sw = rec.software
    n_steps = s["messages"].get("/inputs", 0)
    lines = [
        f"{s['path']}: {'CUT OFF (crash or partial copy); everything up to the last flush' if s['truncated'] else 'complete'}",
        f"  duration      {s['duration_s']:.2f} s of session time, {n_steps} control steps",
    ]
    outcomes = ", ".join(f"{k} {v}" for k, v in s["outcomes"].items()) or "none finished"
    lines.append(f"  trials        {s['trials']} finished: {outcomes}")
    share = s["supervisor_share"]
    lines.append(f"  supervisor    {'-' if share is None else f'{100 * share:.1f} % of steps active'}"
                 f" ({md.get('supervisor') or 'none'})")
    if rec.steps:
        ks = np.array([m.data.get("k") or 0.0 for m in rec.steps], dtype=float)
        lines.append(f"  k             mean {ks.mean():.3f}, k = 1 in {100 * np.mean(ks >= 1.0):.1f} % of steps")
    if s["nonfinite"]:
        lines.append(f"  nonfinite     {s['nonfinite']} messages held NaN/inf (written as null)")
    lines.append(f"  recorded      {sw.get('start_time_utc', '?')} with teleop {sw.get('teleop_version', '?')}, "
                 f"mujoco {sw.get('mujoco_version', '?')}, python {sw.get('python_version', '?')} "
                 f"on {sw.get('platform', '?')}")
    where = "the built-in scene" if model_path is None else repr(str(model_path))
    lines.append(f"  model sha256  {s['model_sha256']} ({'matches' if model_error is None else 'not ' + where})")
    seeds = md.get("seeds") or {}
    lines.append(f"  seed          {seeds.get('master', '?')}")
    if md.get("settings"):  # what the person had set when recording began (the session params are its start)
        lines.append("  settings      " + ", ".join(f"{k}={v}" for k, v in md["settings"].items())
                     + "  (in force when recording began)")
    params = md.get("parameters") or {}
    for group in ("session", "sim", "task"):
        vals = params.get(group) or {}
        lines.append(f"  {group:<13} " + ", ".join(f"{k}={v}" for k, v in vals.items()))
    if md.get("learner"):
        lines.append("  learner       " + ", ".join(f"{k}={v}" for k, v in md["learner"].items()))
    lines.append("  attachments   " + ", ".join(f"{n} ({b} B)" for n, b in s["attachments"].items()))
    lines.append("  messages      " + ", ".join(f"{t} {c}" for t, c in s["messages"].items()))
    return "\n".join(lines), bool(s["truncated"]), model_error


# ====================================================================== benchmark
