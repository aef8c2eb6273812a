"""The control step: supervisor + actor + k -> simulation -> learning -> recording.

This module is the one place where a control step happens (Figure 2 of the
paper). The web app, the headless runner, replay and the benchmarks all call
:meth:`Session.step`; nothing else moves the simulation.

Each step, for the learner state s = (x, z, held):

* ``aA = πA(s)`` from the actor, ``aE ~ N(0, σ)`` if exploration is on,
  ``aS`` from the supervisor (or ``None`` when it is not supervising);
* ``k`` from the gain scheduler: the slider (constant), the state-visitation
  histogram (section 3.1), and "supervisor inactive -> actor alone (k = 1)" or
  "hold still", by setting;
* ``a = k(aA + aE) + (1 − k)aS`` goes to the Cartesian controller;
* the critic learns by TD(λ) and the actor by Eq. 1 (or Eq. 2).
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import mujoco
import numpy as np

from teleop.errors import ConfigError, check_count, check_number
from teleop.gain import ConstantGain, VisitationGain
from teleop.learner import LearnerConfig, SupervisedActorCritic, load_extra
from teleop.sim import ArmSim, SimConfig, predict
from teleop.tasks.peg import SLOTS, PegConfig, PegTask
from teleop.tiles import TileCoder

_log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from teleop.recording import Recorder
    from teleop.supervisors import Supervisor

__all__ = [
    "SessionConfig",
    "SessionStatus",
    "Session",
    "StepRecord",
    "TrialResult",
    "make_learner",
]

K_MODES = ("slider", "auto")
FAILURES = ("dropped", "wrong_slot", "unstable")
"""Outcomes charged the rest of the time cap (see Session.step)."""
WHEN_RELEASED = ("actor", "hold")
NOTED_SETTINGS = ("learning", "exploration", "when_released", "min_weight", "stochastic_k", "max_time")
"""Runtime settings recorded as ``note`` events when they change (k has its ``k_change``)."""


@dataclass(frozen=True)
class SessionConfig:
    """Everything that defines a session; recorded with every recording."""

    slot: str = "upper"
    """Target slot: upper, middle, lower, or random (drawn per trial from the session's rng)."""
    k: float | Literal["auto"] = "auto"
    """Gain: a constant k in [0, 1] (the slider) or "auto" for the visitation histogram."""
    learning: bool = True
    """Update critic and actor every step."""
    exploration: bool = True
    """Add aE ~ N(0, σ) to the actor's action."""
    when_released: Literal["actor", "hold"] = "actor"
    """When the supervisor returns None: the actor drives alone (k = 1), or the arm holds still."""
    seed: int = 0
    """Master seed: the learner's, the task's and the slot draw's generators derive from it."""
    alpha: float = 0.1
    """Actor step size α (section 3)."""
    beta: float = 0.3
    """Critic step size β (section 3)."""
    lam: float = 0.7
    """Eligibility-trace decay λ (section 3)."""
    gamma: float = 1.0
    """Discount factor γ; the task is episodic with reward −1 per step."""
    sigma: tuple[float, float, float] = (0.005, 0.005, 0.02)
    """Exploration std of (vx [m/s], vz [m/s], grip [-]); small, because the slots leave
    only 3 mm of clearance and an actor at k = 1 must still insert the peg."""
    td_scale: float = 0.05
    """Footnote 3: scale on δ in the actor update (δ is in control steps here)."""
    rule: Literal["eq1", "eq2"] = "eq1"
    """Actor update: Eq. 1 (this paper) or Eq. 2 (Benbrahim & Franklin)."""
    critic_init: float = -150.0
    """Initial V(s) everywhere [reward units]: about minus the scripted supervisor's time in
    control steps, as the ship's critic starts at -1000 near its supervisor's -1111. An
    optimistic 0 makes unvisited states look better than the demonstrated path."""
    tile_width_xz: float = 0.03
    """CMAC tile width along x and z for actor and critic [m]."""
    n_tilings: int = 25
    """Tilings per CMAC (section 3)."""
    histogram_increment: float = 0.002
    """Visitation histogram: added once per trial to every tile visited in it."""
    histogram_decay: float = 0.999
    """Visitation histogram: per-trial decay of every tile (section 3.1)."""
    histogram_failure_cut: float = 0.0
    """Beyond the paper: a failed or timed-out trial cuts the histogram weights of the tiles
    it visited by this fraction (autonomy is taken back where the actor fails); 0 = paper."""

    actor_delta_clip: float = 0.0
    """Beyond the paper: the actor's update uses clip(δ, −c, c), the critic the real δ, so a
    failure's large charge in one step cannot throw the actor far off; 0 = paper."""
    stall_cut: float = 0.0
    """Beyond the paper: while learning with the histogram, if the gripper moved less than
    ``stall_distance`` over the last ``stall_window`` s where k(s) >= ``stall_k`` and a
    supervisor is there, the histogram weights at s lose this fraction at once: the
    supervisor takes over where the actor is stuck; 0 = paper."""
    stall_window: float = 2.0
    """Stall test: the window of gripper positions [s]."""
    stall_distance: float = 0.01
    """Stall test: net displacement over the window below which the actor is stuck [m]."""
    stall_k: float = 0.5
    """Stall test: only where the histogram's k(s) is at least this."""
    supervisor_min_weight: float = 0.0
    """While the supervisor acts, its action keeps at least this weight: k <= 1 - w. 0 = the
    paper (k as the schedule says); 1 = whoever supervises takes over (k = 0), the browser's
    rule for a person's drag (section 2: the supervisor "can set k = 0 whenever it loses
    confidence in the autonomous behaviour of the actor")."""
    stochastic_k: bool = False
    """Footnote 2: k is the probability of the actor's action, a = aA + aE with probability k
    and a = aS otherwise (and the update uses the k drawn, 0 or 1)."""
    wait_for_start: bool = False
    """Each trial waits at home, no step taken, until the supervisor acts
    (``wants_to_start``) or :meth:`Session.start_trial` is called: the browser's rule, so
    that nobody's absence runs trials."""
    idle_speed: float = 0.01
    """A step in which the actor drives alone counts as a visit of the visitation histogram
    only if the actor commands at least this speed [m/s]: an actor that sits still has not
    driven, so idle time grants no autonomy. Steps that hold still never count."""

    def __post_init__(self) -> None:
        if self.slot not in (*SLOTS, "random"):
            raise ConfigError(
                f"unknown slot {self.slot!r}; valid slots: {', '.join((*SLOTS, 'random'))}"
            )
        if self.k != "auto":
            if isinstance(self.k, (bool, np.bool_)) or not isinstance(self.k, (int, float, np.floating, np.integer)) \
                    or not np.isfinite(self.k) or not 0.0 <= self.k <= 1.0:
                raise ConfigError(f"k must be 'auto' or a number in [0, 1], got {self.k!r}")
        if self.when_released not in WHEN_RELEASED:
            raise ConfigError(
                f"when_released must be one of {', '.join(WHEN_RELEASED)}, got {self.when_released!r}"
            )
        if self.rule not in ("eq1", "eq2"):
            raise ConfigError(f"rule must be eq1 or eq2, got {self.rule!r}")
        if not isinstance(self.sigma, (tuple, list, np.ndarray)) or len(self.sigma) != 3 or any(
                isinstance(s, (bool, str)) or not np.isfinite(s) or s < 0 for s in self.sigma):
            raise ConfigError(f"sigma must be three non-negative numbers, got {self.sigma!r}")
        for name in ("actor_delta_clip", "stall_distance", "alpha", "beta", "td_scale", "histogram_increment",
                     "idle_speed"):
            check_number(name, getattr(self, name), lo=0)
        for name in ("stall_cut", "stall_k", "lam", "gamma", "histogram_decay", "histogram_failure_cut",
                     "supervisor_min_weight"):
            check_number(name, getattr(self, name), lo=0, hi=1)
        for name in ("stall_window", "tile_width_xz"):
            check_number(name, getattr(self, name), positive=True)
        check_count("n_tilings", self.n_tilings, 1)
        check_count("seed", self.seed, 0)
        # A string is not a bool: "no" would have meant learning on.
        _flag("learning", self.learning)
        _flag("exploration", self.exploration)
        _flag("stochastic_k", self.stochastic_k)
        _flag("wait_for_start", self.wait_for_start)


@dataclass(frozen=True)
class StepRecord:
    """What happened in one control step (the /step channel of a recording)."""

    trial: int
    """Trial number, from 1."""
    t: float
    """Time within the trial at the start of the step [s]."""
    s: np.ndarray
    """Learner state (x [m], z [m], held), (3,)."""
    a_super: np.ndarray | None
    """Supervisor action aS, (3,), or None when it was not supervising."""
    a_actor: np.ndarray
    """Actor action aA = πA(s), (3,)."""
    a_explore: np.ndarray
    """Exploration aE, (3,); zeros when exploration is off."""
    k: float
    """Gain in force for this step (after "supervisor inactive" and the stochastic draw)."""
    a: np.ndarray
    """Composite action sent to the controller, (3,)."""
    r: float
    """Reward."""
    delta: float
    """TD error δ (0 when learning is off)."""
    supervisor_active: bool
    """The supervisor returned an action this step."""
    outcome: str | None
    """The trial's outcome if this step ended it."""


@dataclass(frozen=True)
class TrialResult:
    """One finished trial (a row of results.json)."""

    trial: int
    slot: str
    outcome: str
    time_s: float
    steps: int
    mean_k: float
    supervisor_active_share: float
    k1_share: float
    """Share of steps with k = 1 (full autonomy)."""
    return_: float


@dataclass(frozen=True)
class SessionStatus:
    """A snapshot for the status panel."""

    trial: int
    t: float
    k: float
    k_mode: str
    slot: str
    supervisor_active: bool
    supervisor_share: float
    """Share of this trial's steps so far with the supervisor active."""
    last_outcomes: tuple[str, ...]
    learning: bool
    exploration: bool
    when_released: str
    steps: int
    """Control steps since the session started."""
    max_time: float = math.inf
    """A trial's time limit [s] (then it ends as a timeout)."""
    awaiting_release: bool = False
    """The peg is in the target slot, deep enough, and still held: letting go succeeds."""
    k_learned: float = 0.0
    """The visitation histogram's k at the current state: the autonomy the actor has earned here."""
    waiting: bool = False
    """The trial waits at home for the supervisor (``SessionConfig.wait_for_start``)."""
    min_weight: float = 0.0
    """The supervisor's least weight while it acts (``SessionConfig.supervisor_min_weight``)."""
    stochastic_k: bool = False
    """Footnote 2's draw is on."""


def _reset(supervisor: Any, slot: str) -> None:
    """Tell a supervisor a trial starts, if it wants to know (``reset`` is optional)."""
    reset = getattr(supervisor, "reset", None)
    if reset is not None:
        reset(slot)


def _flag(name: str, on: Any) -> bool:
    """A bool setting: a string such as "off" is refused, not taken as True."""
    if not isinstance(on, (bool, np.bool_)):
        raise ConfigError(f"{name} must be True or False, got {on!r}")
    return bool(on)


_LEARNER_FIELDS = ("alpha", "beta", "gamma", "lam", "sigma", "td_scale", "rule", "critic_init", "actor_delta_clip")
"""SessionConfig fields that :func:`make_learner` hands to the learner (which then owns them)."""


def make_learner(config: SessionConfig, sim_config: SimConfig, rng: np.random.Generator) -> SupervisedActorCritic:
    """The peg task's actor and critic: CMACs over (x, z, held).

    ``held`` is coded with a tile width of 1 on [0, 1], so held and not-held
    states never share a tile: carrying the peg is a different skill.
    """
    x0, x1, z0, z1 = sim_config.workspace
    w = config.tile_width_xz
    tiles = TileCoder(
        low=(x0, z0, 0.0), high=(x1, z1, 1.0), widths=(w, w, 1.0), n_tilings=config.n_tilings
    )
    speed = sim_config.max_speed
    learner_config = LearnerConfig(
        alpha=config.alpha,
        beta=config.beta,
        gamma=config.gamma,
        lam=config.lam,
        sigma=tuple(config.sigma),
        td_scale=config.td_scale,
        rule=config.rule,
        critic_init=config.critic_init,
        actor_delta_clip=config.actor_delta_clip,
        actor_init=(0.0, 0.0, 0.0),
        action_low=(-speed, -speed, 0.0),
        action_high=(speed, speed, 1.0),
    )
    return SupervisedActorCritic(tiles, tiles, learner_config, rng)


class Session:
    """A teleoperation session: the task, the learner, the gain and a supervisor.

    Args:
        config: The session's parameters.
        supervisor: Who supervises (scripted, intermittent, mouse, replayed), or
            None for the actor alone.
        learner: An existing learner to continue with (e.g. loaded from a file);
            a fresh one otherwise.
        model_path: An MJCF scene other than the built-in one.
        sim_config: Controller settings.
        task_config: Trial rules (time limit, success and failure tests).
        recorder: Where to record every step, or None.
        visual: False compiles the model without what only draws (``load_model``):
            the same physics bit for bit, ~5 % faster, for sessions nobody watches.
    """

    def __init__(
        self,
        config: SessionConfig = SessionConfig(),
        *,
        supervisor: Supervisor | None = None,
        learner: SupervisedActorCritic | None = None,
        model_path: str | Path | None = None,
        sim_config: SimConfig | None = None,
        task_config: PegConfig | None = None,
        recorder: Recorder | None = None,
        visual: bool = True,
    ) -> None:
        self.config = config
        seeds = np.random.SeedSequence(config.seed).spawn(3)
        self._slot_rng = np.random.default_rng(seeds[0])
        self.sim = ArmSim(model_path, sim_config or SimConfig(), visual=visual)
        self.task = PegTask(
            self.sim, self._first_slot(), task_config or PegConfig(), rng=np.random.default_rng(seeds[1])
        )
        self.learner = learner if learner is not None else make_learner(
            config, self.sim.config, np.random.default_rng(seeds[2])
        )
        self.gain: VisitationGain = VisitationGain(
            self.learner.critic_tiles,
            increment=config.histogram_increment,
            decay=config.histogram_decay,
            failure_cut=config.histogram_failure_cut,
        )
        self.supervisor: Supervisor | None = None  # set_supervisor below, once the first trial exists
        self.recorder = recorder
        self.last_recording: Path | None = None
        """The file of the last recording stopped (:meth:`stop_recording`)."""
        self._max_steps = round(self.task.config.max_time / self.sim.config.control_dt)
        self.lock = threading.RLock()

        self._k_mode = "auto" if config.k == "auto" else "slider"
        self._k_slider = 0.0 if config.k == "auto" else float(config.k)
        self._slider_gain = ConstantGain(self._k_slider)
        self._learning = config.learning
        self._exploration = config.exploration
        self._when_released = config.when_released
        self._min_weight = float(config.supervisor_min_weight)
        self._stochastic_k = bool(config.stochastic_k)
        self._pending_slot: str | None = None
        self._pending_reset = False
        self._pending_max_time: float | None = None
        self._waiting = False
        self._start_requested = False
        self._learners = 0  # fresh learners made by new_learner(), for their seeds

        self.trial = 0
        self.steps = 0
        # Gripper positions of the current trial's last stall_window seconds (stall_cut).
        self._stall_track: deque[tuple[float, float]] = deque(
            maxlen=max(1, round(config.stall_window / self.sim.config.control_dt)))
        self.stalls = 0
        """Times the stall cut took autonomy back (``stall_cut``)."""
        self.results: list[TrialResult] = []
        self.learning_curve: list[tuple[int, float]] = []
        self._last_outcomes: deque[str] = deque(maxlen=10)
        self._last_k = 0.0
        self._last_grip = 0.0
        self._last_supervisor_active = False
        self._zero3 = np.zeros(3)
        self._obs = None
        self._begin_trial(self.task.slot)
        if supervisor is not None:
            self.set_supervisor(supervisor)  # bound (intermittent, replayed) as if set afterwards

    # -- trials ----------------------------------------------------------------
    def _first_slot(self) -> str:
        return self._draw_slot() if self.config.slot == "random" else self.config.slot

    def _draw_slot(self) -> str:
        return SLOTS[int(self._slot_rng.integers(len(SLOTS)))]

    def _begin_trial(self, slot: str) -> None:
        self.trial += 1
        if self._pending_max_time is not None:
            self.task.config = replace(self.task.config, max_time=self._pending_max_time)
            self._max_steps = round(self._pending_max_time / self.sim.config.control_dt)
            self._pending_max_time = None
        self._waiting = self.config.wait_for_start
        self._start_requested = False
        self._obs = self.task.reset(slot=slot)
        self._last_grip = 0.0  # the fingers start open: "hold still" must not close them again
        self.learner.begin_trial()
        if self.supervisor is not None:
            _reset(self.supervisor, slot)
        self._stall_track.clear()
        self._last_k = 0.0
        self._last_supervisor_active = False
        self._trial_steps = 0
        self._trial_k_sum = 0.0
        self._trial_k1 = 0
        self._trial_super = 0
        self._trial_return = 0.0
        if self.recorder is not None:
            self._record_trial_start()

    def _end_trial(self, outcome: str) -> TrialResult:
        steps = max(self._trial_steps, 1)
        result = TrialResult(
            trial=self.trial,
            slot=self.task.slot,
            outcome=outcome,
            time_s=self._trial_steps * self.sim.config.control_dt,
            steps=self._trial_steps,
            mean_k=self._trial_k_sum / steps,
            supervisor_active_share=self._trial_super / steps,
            k1_share=self._trial_k1 / steps,
            return_=self._trial_return,
        )
        self.results.append(result)
        self._last_outcomes.append(outcome)
        if outcome == "success":
            self.learning_curve.append((self.trial, result.time_s))
        if self._learning:
            # With histogram_failure_cut = 0 (the paper) success makes no difference.
            self.gain.end_trial(success=outcome not in (*FAILURES, "timeout"))
        if self.recorder is not None:
            self._record_trial_end(result)
        return result

    def _next_slot(self) -> str:
        if self._pending_slot is not None:
            slot, self._pending_slot = self._pending_slot, None
            return slot
        return self._draw_slot() if self.config.slot == "random" else self.task.slot

    # -- the control step ------------------------------------------------------
    def step(self) -> StepRecord | None:
        """One control step of Figure 2; starts the next trial when one ends.

        Returns None, and takes no step, while the trial waits for its start
        (``SessionConfig.wait_for_start``).
        """
        with self.lock:
            if self._pending_reset:
                self._pending_reset = False
                self._end_trial("reset")
                self._begin_trial(self._next_slot())
            if self._waiting:
                wants = getattr(self.supervisor, "wants_to_start", None)
                if not (self._start_requested or (wants is not None and wants())):
                    return None
                self._waiting = False
                self.record_event("note", text="trial started", trial_step=self._trial_steps)
            return self._step_locked()

    def _step_locked(self) -> StepRecord:
        # The last step's (or reset's) observation is this state's: no second observe.
        obs = self._obs if self._obs is not None else self.task.observe()
        s = obs.s
        a_actor = self.learner.act(s)
        a_super = self._supervisor_action(obs) if self.supervisor is not None else None
        a_explore = self.learner.explore() if self._exploration else self._zero3
        supervisor_active = a_super is not None

        if supervisor_active:
            k_sched = self._slider_gain.k(s) if self._k_mode == "slider" else self.gain.k(s)
            # A supervisor may cap k for a step (a grip press is a takeover: 0).
            limit = getattr(self.supervisor, "k_limit", None)
            if limit is not None:
                k_sched = min(k_sched, limit)
            # The supervisor's authority: its action keeps at least min_weight.
            k = min(k_sched, 1.0 - self._min_weight) if self._min_weight > 0.0 else k_sched
            a, k_used = self.learner.composite(a_actor, a_explore, a_super, k, stochastic=self._stochastic_k)
            driven = True
        elif self._when_released == "actor":
            a, k_used = self.learner.composite(a_actor, a_explore, None, 1.0)
            # An actor that sits still has not driven: idle time earns no autonomy.
            driven = math.hypot(float(a_actor[0]), float(a_actor[1])) >= self.config.idle_speed
        else:
            # Hold still: nobody drives. k = 0 with no aS makes the actor update
            # zero (Eq. 1), so holding teaches the actor nothing.
            a = np.array([0.0, 0.0, self._last_grip])
            k_used = 0.0
            driven = False

        if self._learning and driven:
            self.gain.observe(s)
            if self.config.stall_cut > 0 and supervisor_active and self._k_mode == "auto":
                self._check_stall(s, k_sched)
        t = obs.time
        next_obs, r, outcome = self.task.step(a)
        self._obs = next_obs
        terminal = outcome is not None
        if outcome in FAILURES:
            # As in the ship task: a failure is charged the rest of the time cap, so
            # every failed trial returns -(cap) and failing early is never cheaper
            # than going on (otherwise V(terminal) = 0 makes a quick drop look good).
            r -= max(self._max_steps - self._trial_steps - 1, 0)
        elif outcome == "timeout":
            # Time is not part of the learner's state: the state at the cap is not
            # terminal for the critic, it bootstraps from V(s').
            terminal = False
        delta = 0.0
        if self._learning:
            delta = self.learner.update(s, a_actor, a_explore, a_super, k_used, r, next_obs.s, terminal)

        self.steps += 1
        self._trial_steps += 1
        self._trial_k_sum += k_used
        self._trial_k1 += k_used >= 1.0
        self._trial_super += supervisor_active
        self._trial_return += r
        self._last_k = k_used
        self._last_grip = float(a[2])
        self._last_supervisor_active = supervisor_active

        record = StepRecord(
            trial=self.trial, t=t, s=s, a_super=a_super, a_actor=a_actor, a_explore=a_explore,
            k=k_used, a=a, r=r, delta=delta, supervisor_active=supervisor_active, outcome=outcome,
        )
        if self.recorder is not None:
            self._record(record)
        if outcome is not None:
            self._end_trial(outcome)
            self._begin_trial(self._next_slot())
        return record

    def _check_stall(self, s: np.ndarray, k: float) -> None:
        """Beyond the paper (``stall_cut``): take autonomy back where the actor is stuck.

        A gripper that moved less than ``stall_distance`` (net) over the last
        ``stall_window`` seconds, at a state the histogram hands to the actor (k(s) >=
        ``stall_k``), is stuck there: every later trial would time out at the same
        place, because visiting it keeps raising k. Its tiles lose ``stall_cut`` of
        their weight at once and the supervisor takes over; autonomy grows back at
        the normal rate. ``k`` is the histogram's k(s) of this step.
        """
        track = self._stall_track
        track.append((float(s[0]), float(s[1])))
        cfg = self.config
        if len(track) == track.maxlen and k >= cfg.stall_k:
            (x0, z0), (x1, z1) = track[0], track[-1]
            if math.hypot(x1 - x0, z1 - z0) < cfg.stall_distance:
                self.gain.cut(s, cfg.stall_cut)
                self.stalls += 1
                track.clear()

    # -- recording ---------------------------------------------------------------
    # Every log time is the session clock (control steps since the session started
    # times control_dt), one monotonic time for all channels; per-trial times restart
    # at 0 and cannot order a file. /inputs and /step carry the start of their step,
    # /state the end (it is the state after the step), events the moment they happen.
    _rec_settings: tuple[Any, ...] | None = None
    _rec_learner: SupervisedActorCritic | None = None

    @property
    def session_time(self) -> float:
        """Session clock: control steps since the session started times ``control_dt`` [s]."""
        return self.steps * self.sim.config.control_dt

    @property
    def recording(self) -> Path | None:
        """The file being recorded to, or None."""
        rec = self.recorder
        return None if rec is None else rec.path

    def start_recording(self, path: str | Path) -> Path:
        """Start recording this session to an ``.mcap`` file (any thread).

        The file starts with the metadata (every parameter, seeds, versions, model
        sha256), the MJCF files and a snapshot of the learner as attachments, and
        the full initial state (``mj_getState`` with ``mjSTATE_INTEGRATION``
        followed by the controller's own state). Called between trials (as
        ``teleop run --record`` does) the current trial is recorded whole;
        called mid-trial, the recording starts at the next control step.

        Args:
            path: The file to create, or an existing directory: then a new file
                named by the start time (``session-YYYYmmdd-HHMMSS.mcap``).

        Returns:
            The file being written.

        Raises:
            RecordingError: The file cannot be created (exists, no permission, ...).
            ConfigError: A recording is already running.
        """
        from teleop.recording import session_filename
        from teleop.replay import open_session_recording

        p = Path(path)
        if p.is_dir():
            p = session_filename(p)
        with self.lock:
            if self.recorder is not None:
                raise ConfigError(f"already recording to {str(self.recorder.path)!r}; stop that recording first")
            if self._trial_steps > 0:
                # After mj_step the derived kinematics the controller reads (site pose,
                # Jacobian) are one physics step older than qpos, and mj_getState does
                # not hold them. Recomputing them here makes the recorded start state
                # reproducible (replay runs the same mj_forward); between trials they
                # are fresh already and this is skipped, so the session is unchanged.
                mujoco.mj_forward(self.sim.model, self.sim.data)
                self._obs = None  # derived kinematics changed: observe afresh
            self.recorder = open_session_recording(self, p)
            self._rec_settings = self._recorded_settings()
            self._rec_learner = self.learner
            if self._trial_steps == 0:
                self._record_trial_start()
            else:
                self.recorder.event(self.session_time, "note", text="recording started mid-trial",
                                    trial=self.trial, trial_step=self._trial_steps)
        return p

    def stop_recording(self) -> Path | None:
        """Stop recording and close the file (any thread); returns its path, or None.

        Raises:
            RecordingError: Writing failed at some point (the file holds what was written).
        """
        with self.lock:
            rec, self.recorder = self.recorder, None
            if rec is not None:
                rec.event(self.session_time, "note", text="recording stopped")
        if rec is None:
            return None
        self.last_recording = rec.path
        rec.close()  # outside the lock: it waits for the writer thread
        return rec.path

    def record_event(self, kind: str, **fields: Any) -> None:
        """Add an ``/events`` message (e.g. ``operator_change``) if recording; else nothing."""
        with self.lock:
            if self.recorder is not None:
                self.recorder.event(self.session_time, kind, trial=self.trial, **fields)

    def _recorded_settings(self) -> tuple[Any, ...]:
        max_time = self._pending_max_time if self._pending_max_time is not None else self.task.config.max_time
        return (self._k_mode, self._k_slider, self._learning, self._exploration, self._when_released,
                self._min_weight, self._stochastic_k, max_time)

    def _record_trial_start(self) -> None:
        # A reset draws a new peg jitter: replay restores this post-reset state
        # (physics and controller) instead of drawing again.
        self.recorder.event(
            self.session_time, "trial_start", trial=self.trial, slot=self.task.slot,
            state=self.sim_state(), controller=self.sim.controller_state(),
        )

    def _record_trial_end(self, result: TrialResult) -> None:
        # s_next: the learner state after the trial's last step, which that step's
        # update saw; the next /step message is already past the reset.
        self.recorder.event(
            self.session_time, "trial_end", trial=result.trial, slot=result.slot,
            outcome=result.outcome, time_s=result.time_s, steps=result.steps,
            return_=result.return_, s_next=self.task.observe().s,
        )

    def _record(self, rec: StepRecord) -> None:
        """Queue the step's /inputs, /step and /state messages, in one item (called after the step)."""
        r = self.recorder
        step = self.steps - 1  # this step's index in the session, from 0
        dt = self.sim.config.control_dt
        t = step * dt
        settings = self._recorded_settings()
        if settings != self._rec_settings:
            old = self._rec_settings or (None,) * len(settings)
            if settings[:2] != old[:2]:
                r.event(t, "k_change", mode=settings[0], slider=settings[1])
            for name, new, was in zip(NOTED_SETTINGS, settings[2:], old[2:]):
                if new != was:
                    r.event(t, "note", text="setting changed", setting=name, value=new)
            self._rec_settings = settings
        if self.learner is not self._rec_learner:
            r.event(t, "note", text="learner replaced", setting="learner")
            self._rec_learner = self.learner
        d = self.sim.data
        r.control_step(t, t + dt, step=step, trial=rec.trial, reset=self._trial_steps == 1, slot=self.task.slot,
                       a=rec.a, s=rec.s, a_super=rec.a_super, a_actor=rec.a_actor, a_explore=rec.a_explore,
                       k=rec.k, r=rec.r, delta=rec.delta, supervisor_active=rec.supervisor_active,
                       qpos=d.qpos, qvel=d.qvel)

    def _supervisor_action(self, obs: Any) -> np.ndarray | None:
        """The supervisor's action as 3 finite floats (a copy), inside the action bounds; or None.

        What a supervisor returns goes into Eq. 1, so it is checked here: the wrong
        number of entries or something not numeric is a ConfigError naming the
        supervisor; NaN or inf counts as not supervising this step (logged, and
        noted in a recording), since one such value would ruin the actor's weights;
        values outside the action bounds (a grip of 5) are clipped to them.
        """
        raw = self.supervisor.act(obs)
        if raw is None:
            return None
        name = type(self.supervisor).__name__  # (for the messages below)
        try:
            a = np.array(raw, dtype=np.float64)  # a copy: a supervisor may reuse its buffer
        except (TypeError, ValueError):
            raise ConfigError(f"supervisor {name} returned {raw!r}; an action is 3 numbers [vx, vz, grip]") from None
        if a.shape != (3,):
            raise ConfigError(f"supervisor {name} returned an action of shape {a.shape}; "
                              "an action is 3 numbers [vx, vz, grip]")
        if not np.isfinite(a).all():
            _log.warning("supervisor %s returned %s at t = %.2f s: taken as not supervising", name, a, obs.time)
            self.record_event("note", text=f"supervisor {name} returned a non-finite action; not supervising")
            return None
        cfg = self.learner.config
        if cfg.action_low is not None and cfg.action_high is not None:
            np.clip(a, cfg.action_low, cfg.action_high, out=a)
        return a

    def set_supervisor(self, supervisor: Supervisor | None) -> None:
        """Replace the supervisor; it is told the current trial's slot (and bound, if it wants)."""
        with self.lock:
            self.supervisor = supervisor
            if supervisor is not None:
                if hasattr(supervisor, "bind"):
                    supervisor.bind(self)
                _reset(supervisor, self.task.slot)

    def run_trial(self) -> TrialResult:
        """Step until the current trial ends (starting it if it waits); returns its result."""
        self.start_trial()
        n = len(self.results)
        while len(self.results) == n:
            self.step()
        return self.results[-1]

    def warm_up(self) -> None:
        """Run the learner's compiled code once, on a copy, before real-time stepping.

        numba compiles a kernel at its first call (about 2 s after a fresh install,
        when its cache is empty); inside the first control step that made a quarter
        of a new server's first seconds late. The copy keeps this session untouched.
        """
        import copy

        with self.lock:
            s = self.task.observe().s
            learner = copy.deepcopy(self.learner)
        a = learner.act(s)
        learner.update(s, a, np.zeros_like(a), a, 0.5, 0.0, s, False)

    # -- views -------------------------------------------------------------------
    def predict(self, horizon: int | None = None) -> np.ndarray:
        """Bars: where the actor alone would take the gripper, (H, 2) [m].

        The kinematic predictor rolls πA forward through the controller's ideal
        kinematics from the current state (no physics, no exploration).
        """
        with self.lock:
            s = self.task.observe().s
            return self.predict_from(s, horizon)

    def predict_from(self, s: np.ndarray, horizon: int | None = None) -> np.ndarray:
        """Kinematic prediction of the actor alone from learner state ``s``, (H, 2) [m]."""
        h = horizon if horizon is not None else self.predict_steps
        return predict(self.learner.act, s, self.sim.config, h)

    @property
    def predict_steps(self) -> int:
        """Steps in the bars' forecast: 1 s ahead (section 3.2)."""
        return max(1, round(1.0 / self.sim.config.control_dt))

    def sim_state(self) -> np.ndarray:
        """The full integration state (``mj_getState``, ``mjSTATE_INTEGRATION``), float64."""
        m, d = self.sim.model, self.sim.data
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        out = np.empty(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, out, spec)
        return out

    def status(self) -> SessionStatus:
        """A consistent snapshot for a status display."""
        with self.lock:
            steps = max(self._trial_steps, 1)
            return SessionStatus(
                trial=self.trial,
                t=self._trial_steps * self.sim.config.control_dt,
                k=self._last_k,
                k_mode=self._k_mode,
                slot=self.task.slot,
                supervisor_active=self._last_supervisor_active,
                supervisor_share=self._trial_super / steps,
                last_outcomes=tuple(self._last_outcomes),
                learning=self._learning,
                exploration=self._exploration,
                when_released=self._when_released,
                steps=self.steps,
                max_time=self.task.config.max_time,
                awaiting_release=self._obs is not None and self.task.awaiting_release(self._obs),
                k_learned=self.gain.k((self._obs or self.task.observe()).s),
                waiting=self._waiting,
                min_weight=self._min_weight,
                stochastic_k=self._stochastic_k,
            )

    # -- runtime settings (any thread; take effect at the next step) ---------------
    def set_k_mode(self, mode: str) -> None:
        """Where k comes from: ``"slider"`` (:meth:`set_k`) or ``"auto"`` (the visitation histogram).

        The histogram counts visits in either mode while learning is on, so
        switching to ``"auto"`` after supervised trials on the slider starts from
        the autonomy those trials earned, not from k = 0.
        """
        if mode not in K_MODES:
            raise ConfigError(f"k mode must be one of {', '.join(K_MODES)}, got {mode!r}")
        with self.lock:
            self._k_mode = mode

    def set_k(self, k: float) -> None:
        """The slider's k; NaN/inf are rejected, values outside [0, 1] clamped."""
        try:
            k = float(k)
        except (TypeError, ValueError):
            raise ConfigError(f"k must be a finite number in [0, 1], got {k!r}") from None
        if not np.isfinite(k):
            raise ConfigError(f"k must be a finite number in [0, 1], got {k!r}")
        with self.lock:
            self._k_slider = min(max(k, 0.0), 1.0)
            self._slider_gain = ConstantGain(self._k_slider)

    @property
    def k_slider(self) -> float:
        return self._k_slider

    @property
    def k_mode(self) -> str:
        return self._k_mode

    def set_slot(self, slot: str) -> None:
        """Target slot for the next trial (the current one keeps its slot), or for the
        trial that waits at home, which has not begun."""
        if slot not in SLOTS:
            raise ConfigError(f"unknown slot {slot!r}; valid slots: {', '.join(SLOTS)}")
        with self.lock:
            if self._waiting and self._trial_steps == 0:
                self.task.slot = slot
                if self.supervisor is not None:
                    _reset(self.supervisor, slot)
                if self.recorder is not None:
                    self._record_trial_start()  # the same state, the new slot (the last start counts)
                return
            self._pending_slot = slot

    def set_learning(self, on: bool) -> None:
        """Learning on (True) or off (False)."""
        with self.lock:
            self._learning = _flag("learning", on)

    def set_exploration(self, on: bool) -> None:
        """Exploration on (True) or off (False)."""
        with self.lock:
            self._exploration = _flag("exploration", on)

    def set_when_released(self, mode: str) -> None:
        if mode not in WHEN_RELEASED:
            raise ConfigError(f"when released must be one of {', '.join(WHEN_RELEASED)}, got {mode!r}")
        with self.lock:
            self._when_released = mode

    def reset_trial(self) -> None:
        """End the current trial as "reset" and start a new one at the next step."""
        with self.lock:
            self._pending_reset = True

    def start_trial(self) -> None:
        """Start the trial that waits (``SessionConfig.wait_for_start``) at the next step,
        with nobody supervising yet: the actor drives (or the arm holds), by setting."""
        with self.lock:
            self._start_requested = True

    def set_min_weight(self, weight: float) -> None:
        """The supervisor's least weight while it acts (``SessionConfig.supervisor_min_weight``)."""
        check_number("supervisor_min_weight", weight, lo=0, hi=1)
        with self.lock:
            self._min_weight = float(weight)

    def set_stochastic_k(self, on: bool) -> None:
        """Footnote 2's draw (``SessionConfig.stochastic_k``) on or off."""
        with self.lock:
            self._stochastic_k = _flag("stochastic_k", on)

    def set_max_time(self, seconds: float) -> None:
        """The time limit of trials from the next one on [s] (``PegConfig.max_time``)."""
        check_number("max_time", seconds, positive=True)
        if seconds > 3600:
            raise ConfigError(f"max_time must be at most 3600 s, got {seconds!r}")
        with self.lock:
            self._pending_max_time = float(seconds)

    def new_learner(self) -> None:
        """Start over with a fresh actor and critic and an empty visitation histogram.

        The new learner's generator derives from the session's seed and the count of
        learners made so far, so a session repeats itself given the same inputs.
        """
        with self.lock:
            self._learners += 1
            rng = np.random.default_rng(np.random.SeedSequence(self.config.seed, spawn_key=(3, self._learners)))
            self.learner = make_learner(self.config, self.sim.config, rng)
            self.learner.begin_trial()
            self.gain.load_state_dict({k: np.zeros_like(v) for k, v in self.gain.state_dict().items()})
            self.learning_curve.clear()

    def save_learner(self, path: str | Path) -> None:
        """Save the learner, with the visitation histogram that sets k (DESIGN: the
        scheduler state too), so that a session continued from it hands over
        control where this one had got to."""
        with self.lock:
            self.learner.save(path, extra={f"gain_{k}": v for k, v in self.gain.state_dict().items()})

    def load_learner(self, path: str | Path) -> None:
        """Continue with a saved learner (drawing from this session's generator) and the
        histogram saved with it, if any (:meth:`load_gain`)."""
        with self.lock:
            self.learner = SupervisedActorCritic.load(path, self.learner.rng)
            self.learner.begin_trial()
            self.load_gain(path)

    def load_gain(self, path: str | Path) -> bool:
        """Restore the visitation histogram saved with a learner (:meth:`save_learner`).

        Returns:
            Whether the file held one (a learner saved without a session has none:
            the histogram then stays as it is).

        Raises:
            ConfigError: The saved histogram does not fit this session's tiles.
        """
        saved = {k[len("gain_"):]: v for k, v in load_extra(path).items() if k.startswith("gain_")}
        if not saved:
            return False
        if "visited" in saved:  # the saved trial's visits are not this trial's
            saved["visited"] = np.zeros_like(saved["visited"])
        with self.lock:
            self.gain.load_state_dict(saved)
        return True

    def parameters(self) -> dict[str, Any]:
        """Every parameter of the session, for results and recordings.

        The learner's own values are the ones in force: a learner passed in (or
        loaded) keeps its parameters, whatever ``config`` says of them.
        """
        session = asdict(self.config)
        lc = self.learner.config
        for name in _LEARNER_FIELDS:
            value = getattr(lc, name)
            session[name] = tuple(value) if isinstance(value, (list, tuple)) else value
        return {
            "session": session,
            "sim": asdict(self.sim.config),
            "task": asdict(self.task.config),
        }
