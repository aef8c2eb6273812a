"""Recorded sessions read for replay: checked against the model, laid out step by step.

A recording (:mod:`teleop.recording`) holds, per control step, the action the
simulator received (``/inputs``), the learner's view of the step (``/step``) and
the state after it (``/state``); at every trial start the full post-reset state
(``mj_getState`` with ``mjSTATE_INTEGRATION`` plus the Cartesian controller's
own state, :meth:`teleop.sim.ArmSim.controller_state`). This module

* checks that a recording belongs to the model at hand (:func:`check_model`,
  sha256 over the MJCF files) and extracts its MJCF (:func:`extract_model`);
* lays it out for replay (:func:`load`), with the settings the person changed
  and a supervisor that plays the recorded one back (:func:`replayed_supervisor`);
* rebuilds the bars the person saw (:func:`recorded_bars`) by replaying the
  learner's recorded updates from the learner snapshot attached at the start;
* summarises it (:func:`format_summary`, ``teleop inspect``).

Re-simulation is :mod:`teleop.verify`; learning from recordings, :mod:`teleop.train`.
"""

from __future__ import annotations

import logging
import math
import tempfile
import zlib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, NamedTuple

import mujoco
import numpy as np

from teleop.errors import ConfigError, RecordingError
from teleop.paths import write_files
from teleop.recording.session import LEARNER_ATTACHMENT, model_files, model_sha256

if TYPE_CHECKING:
    from teleop.recording import Recording
    from teleop.sim import SimConfig

_log = logging.getLogger(__name__)

__all__ = [
    "LEARNER_ATTACHMENT",
    "RecordedSession",
    "RecordedStep",
    "STATE_SPEC",
    "integration_size",
    "recorded_start",
    "transitions",
    "check_model",
    "extract_model",
    "format_summary",
    "load",
    "model_files",
    "model_sha256",
    "replayed_supervisor",
    "recorded_bars",
    "sim_config_of",
]


STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION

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
    from teleop.recording import CHANNEL_FIELDS, read_recording

    rec = read_recording(path, topics=CHANNEL_FIELDS)  # the Foxglove scene channels are for Foxglove
    if check:
        check_model(rec, model_path)
    name = str(rec.path)
    n_int = integration_size(rec)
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


def integration_size(rec: Recording) -> int:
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


# ====================================================================== learning from recordings


def transitions(rs: RecordedSession) -> Iterable[tuple[RecordedStep, np.ndarray, bool, bool]]:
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
    trans = {st.step: (s_next, terminal) for st, s_next, terminal, _ in transitions(rs)}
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
