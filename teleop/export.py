"""Recorded sessions as a Minari dataset (``teleop export FILE... --minari DATASET_ID``).

One episode per recorded trial, as ``teleop/PegInsertion-v0`` (learner
observations) would have given it:

- ``observations``: the learner state s of every step, then the trial's last s'
  (the ``trial_end`` event's ``s_next``), (steps + 1, 3);
- ``actions``: the composite a = k(aA + aE) + (1 - k)aS the simulator received;
- ``rewards``: the task's, as recorded;
- ``terminations``: the last step of a trial ending in success, wrong_slot,
  dropped or unstable; ``truncations``: the last step of a ``timeout`` and of a
  trial ended by hand (``reset``, the browser's button);
- ``infos`` (steps + 1 entries, the first for the reset, as Minari's collector
  lays them out): ``supervisor_action`` (aS; all NaN when the supervisor was not
  supervising), ``supervisor_active``, ``actor_action`` (aA), ``k``, and
  ``outcome`` (-1 until the last entry, then the index in :data:`OUTCOME_CODES`);
  entry t describes the step taken from observation t, the last entry none.

"Its seed" is the episode's reset options (``slot``, ``peg_offset`` [m],
``max_time`` [s]), stored with the episode: ``env.reset(options=...)`` starts
the recorded trial exactly (the peg's shift is recovered from the recorded start
state and checked against the task's reset), and stepping the recorded actions
reproduces the recorded observations bit for bit (a test).

A trial is exported only whole: one the recording began in the middle of, one
still running when it stopped, or one cut off with the file is left out and
named. The datasets root is Minari's (``MINARI_DATASETS_PATH``, else
``~/.minari/datasets``); ``--out DIR`` uses DIR as that root for this export.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from teleop.errors import ConfigError, RecordingError

__all__ = ["OUTCOME_CODES", "ExportConfig", "ExportResult", "TrialEpisode", "export", "recorded_episodes"]

OUTCOME_CODES = ("success", "wrong_slot", "dropped", "timeout", "unstable", "reset")
"""``infos["outcome"]`` at an episode's last entry is the index of its outcome here."""
TERMINAL = ("success", "wrong_slot", "dropped", "unstable")
TRUNCATING = ("timeout", "reset")


@dataclass(frozen=True)
class ExportConfig:
    """What ``teleop export`` turns into which dataset."""

    files: tuple[Path, ...]
    """The recordings (.mcap), in order; their trials become episodes in this order."""
    dataset_id: str
    """Minari's id, e.g. ``teleop/peg/scripted-v0`` (namespace/name-version)."""
    out: Path | None = None
    """Minari's datasets root for this export; None: ``MINARI_DATASETS_PATH`` or ``~/.minari/datasets``."""
    model_path: Path | None = None
    """The scene the recordings were made with; None for the built-in one."""


@dataclass(frozen=True, eq=False)
class TrialEpisode:
    """One recorded trial laid out as an episode."""

    file: Path
    trial: int
    outcome: str
    options: dict[str, Any]
    """Reset options that start this trial again: slot, peg_offset [m], max_time [s]."""
    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    infos: dict[str, np.ndarray]


@dataclass
class ExportResult:
    """What an export wrote and what it left out."""

    path: Path
    """The dataset's folder."""
    root: Path
    """Minari's datasets root it is in (what ``MINARI_DATASETS_PATH`` must name to load it)."""
    episodes: int
    steps: int
    left_out: list[str] = field(default_factory=list)
    """One line per trial left out: file, trial, why."""
    cut_off: list[Path] = field(default_factory=list)
    """Recordings that were cut off (a crash or a partial copy)."""
    outcomes: dict[str, int] = field(default_factory=dict)


def _trial_limits(rs: Any, first: float) -> dict[int, float]:
    """Each trial's time limit [s]: a changed limit applies from the next reset on
    (:meth:`teleop.tasks.peg.PegTask.set_time_limit`)."""
    limit, pending, out = first, None, {}
    for ev in rs.events:
        kind = ev.get("kind")
        value = ev.get("max_time") if kind == "settings" else \
            ev.get("value") if kind == "note" and ev.get("setting") == "max_time" else None  # older recordings
        if value is not None:
            pending = float(value) if float(value) != limit else None  # the last change before a reset counts
        elif kind == "trial_start":
            if pending is not None:
                limit, pending = pending, None
            out[int(ev["trial"])] = limit
    return out


class _StartCheck:
    """Recovers a trial's peg shift from its recorded start state and checks it is the task's reset."""

    def __init__(self, model_path: Path | None, sim: dict[str, Any], task: dict[str, Any]) -> None:
        import mujoco

        from teleop.envs.peg import _config
        from teleop.sim import ArmSim, SimConfig
        from teleop.tasks.peg import PegConfig

        self._mujoco = mujoco
        self.sim = ArmSim(model_path, _config(SimConfig, sim, "sim"), visual=False)
        self.jitter = _config(PegConfig, task, "task").peg_jitter
        self.sim.reset()
        self._home_x = float(self.sim.data.qpos[self.sim._peg_qadr])
        self._scratch = self._mujoco.MjData(self.sim.model)

    def offset(self, state: np.ndarray, controller: np.ndarray) -> float | None:
        """The peg's shift along x that the task's reset turns into ``state``, or None if none does."""
        m, spec = self.sim.model, self._mujoco.mjtState.mjSTATE_INTEGRATION
        if state.shape != (self._mujoco.mj_stateSize(m, spec),):
            return None
        self._mujoco.mj_setState(m, self._scratch, state, spec)
        # Exact: the recorded x is home + dx, and the two are close (Sterbenz).
        dx = float(self._scratch.qpos[self.sim._peg_qadr]) - self._home_x
        if not abs(dx) <= self.jitter:
            return None
        self.sim.reset(peg_offset=(dx, 0.0))
        same = np.array_equal(self.sim.integration_state(), state) and \
            np.array_equal(self.sim.controller_state(), controller)
        return dx if same else None


def recorded_episodes(path: Path, model_path: Path | None = None,
                      expect: dict[str, Any] | None = None) -> tuple[list[TrialEpisode], list[str], bool, dict]:
    """The whole trials of one recording as episodes.

    Args:
        path: The recording.
        model_path: The scene it was recorded with; None for the built-in one.
        expect: The task and controller parameters of the files before (all must agree).

    Returns:
        (episodes, one line per trial left out, whether the file was cut off, its task/sim parameters).

    Raises:
        RecordingError: Not a usable recording, or another model (one line).
        ConfigError: Its task or controller parameters differ from the files before.
    """
    from teleop import replay

    rs = replay.load(path, model_path)
    name = str(path)
    params = rs.metadata.get("parameters") or {}
    try:
        task, sim = dict(params["task"]), dict(params["sim"])
    except (KeyError, TypeError):
        raise RecordingError(f"{name!r} names no task and controller parameters; not a peg recording") from None
    first_limit = float(task.pop("max_time"))
    mine = {"task": task, "sim": sim}
    if expect is not None and expect != mine:
        which = "task" if expect["task"] != task else "controller"
        raise ConfigError(f"{name!r} was recorded with other {which} parameters than the files before it; "
                          "export it into a dataset of its own")
    limits = _trial_limits(rs, first_limit)
    check = _StartCheck(model_path, sim, task)
    by_trial: dict[int, list[Any]] = {}
    for st in rs.steps:
        by_trial.setdefault(st.trial, []).append(st)
    episodes, left_out = [], []
    for trial, steps in by_trial.items():
        start, end = rs.trial_starts.get(trial), rs.trial_ends.get(trial)
        why = None
        if start is None:
            why = "the recording began during it"
        elif end is None:
            why = "cut off with the file" if rs.recording.truncated else "still running when the recording stopped"
        elif any(st.s is None or st.a_actor is None for st in steps) or end.get("s_next") is None:
            why = "steps missing"
        elif end.get("outcome") not in OUTCOME_CODES:
            why = f"unknown outcome {end.get('outcome')!r}"
        if why is None:
            state = np.asarray(start.get("state") or [], dtype=np.float64)
            ctrl = np.asarray(start.get("controller") or [], dtype=np.float64)
            dx = check.offset(state, ctrl)
            if dx is None:
                why = "its start state is not the task's reset (a peg shift within the jitter)"
        if why is not None:
            left_out.append(f"{name}: trial {trial} left out ({why})")
            continue
        limit = limits.get(trial, first_limit)
        if end["outcome"] == "timeout" and round(limit / rs.control_dt) != len(steps):
            # A limit changed while a trial waited at home (it counts from the next reset, but the
            # events cannot tell that wait from a reset): the timeout itself says what it was.
            limit = len(steps) * rs.control_dt
        episodes.append(_episode(path, trial, steps, start, end, dx, limit))
    return episodes, left_out, bool(rs.recording.truncated), mine


def _episode(path: Path, trial: int, steps: list[Any], start: dict[str, Any], end: dict[str, Any], dx: float,
             limit: float) -> TrialEpisode:
    n = len(steps)
    outcome = str(end["outcome"])
    obs = np.array([st.s for st in steps] + [np.asarray(end["s_next"], dtype=np.float64)], dtype=np.float64)
    nan3 = np.full(3, np.nan)
    a_super = np.array([nan3 if st.a_super is None else st.a_super for st in steps] + [nan3])
    infos = {
        "supervisor_action": a_super,
        "supervisor_active": np.array([st.a_super is not None for st in steps] + [False]),
        "actor_action": np.array([st.a_actor for st in steps] + [nan3]),
        "k": np.array([st.k for st in steps] + [np.nan]),
        "outcome": np.array([-1] * n + [OUTCOME_CODES.index(outcome)], dtype=np.int64),
    }
    last = np.zeros(n, dtype=bool)
    last[-1] = True
    return TrialEpisode(
        file=path, trial=trial, outcome=outcome,
        options={"slot": str(start.get("slot") or steps[0].slot), "peg_offset": dx, "max_time": limit},
        observations=obs, actions=np.array([st.a for st in steps], dtype=np.float64),
        rewards=np.array([st.r for st in steps], dtype=np.float64),
        terminations=last & (outcome in TERMINAL), truncations=last & (outcome in TRUNCATING), infos=infos)


@contextlib.contextmanager
def _datasets_root(out: Path | None) -> Iterator[Path]:
    """Minari's datasets root, ``out`` for the duration if given (Minari reads the variable when it writes)."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    if out is not None:
        os.environ["MINARI_DATASETS_PATH"] = str(Path(out).resolve())  # Minari mangles a relative root
    try:
        root = os.environ.get("MINARI_DATASETS_PATH") or str(Path.home() / ".minari" / "datasets")
        yield Path(root)
    finally:
        if out is not None:
            if old is None:
                os.environ.pop("MINARI_DATASETS_PATH", None)
            else:
                os.environ["MINARI_DATASETS_PATH"] = old


def export(config: ExportConfig) -> ExportResult:
    """Write the recordings' whole trials as a Minari dataset.

    Raises:
        ConfigError: No gymnasium or minari, a bad or taken dataset id, no whole trial, parameters that differ.
        RecordingError: A file that is not a usable recording (one line).
    """
    from teleop.envs._gym import INSTALL_HINT, require_gymnasium

    gym = require_gymnasium("teleop export")
    try:
        import minari
        from minari.data_collector import EpisodeBuffer
        from minari.dataset.minari_dataset import parse_dataset_id
    except ImportError:
        raise ConfigError(f"teleop export needs minari, which is not installed: {INSTALL_HINT}") from None
    try:
        parse_dataset_id(config.dataset_id)
    except Exception as exc:  # Minari's own words: a ValueError or an assertion
        raise ConfigError(f"--minari: bad dataset id {config.dataset_id!r} ({exc or 'see Minari'}); "
                          "e.g. teleop/peg/scripted-v0") from None
    episodes: list[TrialEpisode] = []
    left_out: list[str] = []
    cut: list[Path] = []
    params = None
    for path in config.files:
        eps, gone, truncated, params = recorded_episodes(path, config.model_path, params)
        episodes += eps
        left_out += gone
        if truncated:
            cut.append(path)
    if not episodes:
        raise ConfigError("no whole trial in " + ", ".join(repr(str(p)) for p in config.files)
                          + (f" ({'; '.join(d.split(': ', 1)[1] for d in left_out)})" if left_out else ""))
    from teleop.envs import PEG_ID
    from teleop.envs import register_envs

    register_envs()
    kwargs = {"slot": "random", "observation": "learner", "max_time": episodes[0].options["max_time"],
              "task": params["task"], "sim": params["sim"]}
    if config.model_path is not None:
        kwargs["model_path"] = str(Path(config.model_path).resolve())
    env = gym.make(PEG_ID, **kwargs)
    buffers = [EpisodeBuffer(id=i, options=e.options, observations=e.observations, actions=e.actions,
                             rewards=e.rewards, terminations=e.terminations, truncations=e.truncations,
                             infos=e.infos) for i, e in enumerate(episodes)]
    with _datasets_root(config.out) as root:
        target = root / config.dataset_id
        if target.exists():
            raise ConfigError(f"dataset {config.dataset_id!r} exists already in {str(root)!r}; "
                              "choose another id (or version) or remove it")
        import mujoco

        outcomes: dict[str, int] = {}
        for e in episodes:
            outcomes[e.outcome] = outcomes.get(e.outcome, 0) + 1
        try:
            with warnings.catch_warnings():
                # Minari asks for an author, an e-mail and a code permalink: not known here.
                warnings.filterwarnings("ignore", category=UserWarning, module=r"minari\.")
                minari.create_dataset_from_buffers(
                    dataset_id=config.dataset_id, buffer=buffers, env=env, algorithm_name="teleop session recording",
                    description=("Teleoperation sessions of the peg task (supervised actor-critic, Rosenstein & "
                                 "Barto 2002): one episode per recorded trial. infos: supervisor_action (NaN: not "
                                 "supervising), supervisor_active, actor_action, k, outcome (-1, then the index in "
                                 f"{list(OUTCOME_CODES)}). Reset with the episode's options to start it again."),
                    requirements=[f"mujoco=={mujoco.__version__}"])
        except BaseException as exc:
            shutil.rmtree(target, ignore_errors=True)  # no half-written dataset left behind (Ctrl-C too)
            if isinstance(exc, (ValueError, OSError)):
                raise ConfigError(f"minari could not write {config.dataset_id!r} in {str(root)!r}: {exc}") from None
            raise
        finally:
            env.close()
    return ExportResult(path=target, root=root, episodes=len(episodes),
                        steps=int(sum(len(e.actions) for e in episodes)), left_out=left_out, cut_off=cut,
                        outcomes=outcomes)
