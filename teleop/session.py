"""The control step of Figure 2 over any task: supervisor + actor + k -> task -> learn -> observers.

This is the one place where a control step happens. The web app, the headless
runner, replay, the benchmarks and the ship experiment's plain path all call
:meth:`Session.step`. Each step, for the learner state s of the task's observation:

* ``aA = πA(s)`` from the actor, ``aE ~ N(0, σ)`` if exploration is on,
  ``aS`` from the supervisor (or None when it is not supervising);
* ``k`` from the gain scheduler (the visitation histogram, section 3.1) or the
  slider, capped so that a supervisor's action keeps its least weight and by
  the supervisor itself (a takeover); with nobody supervising the actor drives
  alone (k = 1) or the world holds still, by setting;
* ``a = k(aA + aE) + (1 − k)aS`` goes to the task; the critic learns by TD(λ)
  and the actor by Eq. 1 (or Eq. 2); observers (a recording among them) hear of it.

The task owns its rules (reward, outcomes, what is terminal); the session owns
Figure 2 and the runtime :class:`Settings`, one frozen value swapped whole.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from teleop.errors import ConfigError, check_count, check_number
from teleop.gain import ConstantGain
from teleop.learner import SupervisedActorCritic
from teleop.npzfile import load_extra
from teleop.tasks.base import Task

if TYPE_CHECKING:
    from teleop.supervisors.base import Supervisor

_log = logging.getLogger(__name__)

__all__ = ["Observer", "Session", "SessionConfig", "SessionStatus", "Settings", "StepRecord", "TrialResult"]

K_MODES = ("slider", "auto")
WHEN_RELEASED = ("actor", "hold")


def _flag(name: str, on: Any) -> bool:
    """A bool setting: a string such as "off" is refused, not taken as True."""
    if not isinstance(on, (bool, np.bool_)):
        raise ConfigError(f"{name} must be True or False, got {on!r}")
    return bool(on)


def _check_k(k: Any) -> None:
    if k != "auto" and (isinstance(k, (bool, np.bool_)) or not isinstance(k, (int, float, np.floating, np.integer))
                        or not np.isfinite(k) or not 0.0 <= k <= 1.0):
        raise ConfigError(f"k must be 'auto' or a number in [0, 1], got {k!r}")


@dataclass(frozen=True)
class Settings:
    """What the person (or a replayed one) may change while the session runs; swapped whole."""

    k_mode: Literal["slider", "auto"] = "auto"
    """Where k comes from: the slider or the visitation histogram."""
    k: float = 0.0
    """The slider's k."""
    slot: str | None = None
    """The target of the next trials: one of the task's targets, "random", or None (as configured)."""
    when_released: Literal["actor", "hold"] = "actor"
    """Nobody supervising: the actor drives alone (k = 1), or the world holds still."""
    learning: bool = True
    """Critic and actor learn every step."""
    exploration: bool = True
    """aE ~ N(0, σ) is added to the actor's action."""
    min_weight: float = 0.0
    """A supervisor's least weight while it acts (``SessionConfig.supervisor_min_weight``)."""
    stochastic_k: bool = False
    """Footnote 2: k is the probability of the actor's action."""
    max_time: float | None = None
    """The time limit of the next trials [s]; None keeps the task's."""

    def __post_init__(self) -> None:
        if self.k_mode not in K_MODES:
            raise ConfigError(f"k mode must be one of {', '.join(K_MODES)}, got {self.k_mode!r}")
        try:
            k = float(self.k)
        except (TypeError, ValueError):
            raise ConfigError(f"k must be a finite number in [0, 1], got {self.k!r}") from None
        if not math.isfinite(k):
            raise ConfigError(f"k must be a finite number in [0, 1], got {self.k!r}")
        object.__setattr__(self, "k", min(max(k, 0.0), 1.0))
        if self.when_released not in WHEN_RELEASED:
            raise ConfigError(f"when released must be one of {', '.join(WHEN_RELEASED)}, got {self.when_released!r}")
        for name in ("learning", "exploration", "stochastic_k"):
            object.__setattr__(self, name, _flag(name, getattr(self, name)))
        check_number("supervisor_min_weight", self.min_weight, lo=0, hi=1)
        object.__setattr__(self, "min_weight", float(self.min_weight))
        if self.max_time is not None:
            check_number("max_time", self.max_time, positive=True)
            if self.max_time > 3600:
                raise ConfigError(f"max_time must be at most 3600 s, got {self.max_time!r}")
            object.__setattr__(self, "max_time", float(self.max_time))


@dataclass(frozen=True)
class SessionConfig:
    """How a session starts; recorded with every recording."""

    slot: str = "upper"
    """The task's target (the peg's slot), or "random" (drawn per trial from the session's rng)."""
    k: float | Literal["auto"] = "auto"
    """Gain: a constant k in [0, 1] (the slider) or "auto" for the visitation histogram."""
    learning: bool = True
    """Update critic and actor every step."""
    exploration: bool = True
    """Add aE ~ N(0, σ) to the actor's action."""
    when_released: Literal["actor", "hold"] = "actor"
    """When the supervisor returns None: the actor drives alone (k = 1), or the world holds still."""
    seed: int = 0
    """Master seed: SeedSequence(seed).spawn(3) gives the target draw's, the task's and the learner's streams."""
    supervisor_min_weight: float = 0.0
    """While the supervisor acts, its action keeps at least this weight: k <= 1 - w. 0 = the
    paper (k as the schedule says); 1 = whoever supervises takes over (k = 0), the browser's
    rule for a person's drag (section 2: the supervisor "can set k = 0 whenever it loses
    confidence in the autonomous behaviour of the actor")."""
    stochastic_k: bool = False
    """Footnote 2: k is the probability of the actor's action, a = aA + aE with probability k
    and a = aS otherwise (and the update uses the k drawn, 0 or 1)."""
    wait_for_start: bool = False
    """Each trial waits, no step taken, until the supervisor acts (``wants_to_start``) or
    :meth:`Session.start_trial` is called: the browser's rule, so nobody's absence runs trials."""
    idle_speed: float = 0.01
    """A step in which the actor drives alone counts as a visit of the visitation histogram
    only if the actor commands at least this speed (``Task.command_speed``): an actor that
    sits still has not driven, so idle time grants no autonomy. Held-still steps never count."""

    def __post_init__(self) -> None:
        _check_k(self.k)
        if self.when_released not in WHEN_RELEASED:
            raise ConfigError(f"when_released must be one of {', '.join(WHEN_RELEASED)}, got {self.when_released!r}")
        check_number("supervisor_min_weight", self.supervisor_min_weight, lo=0, hi=1)
        check_number("idle_speed", self.idle_speed, lo=0)
        check_count("seed", self.seed, 0)
        for name in ("learning", "exploration", "stochastic_k", "wait_for_start"):
            _flag(name, getattr(self, name))

    def settings(self) -> Settings:
        """The runtime settings a session with this configuration starts with."""
        return Settings(k_mode="auto" if self.k == "auto" else "slider", k=0.0 if self.k == "auto" else float(self.k),
                        slot=self.slot, when_released=self.when_released, learning=self.learning,
                        exploration=self.exploration, min_weight=self.supervisor_min_weight,
                        stochastic_k=self.stochastic_k)


@dataclass(frozen=True)
class StepRecord:
    """What happened in one control step (the /step channel of a recording)."""

    trial: int
    """Trial number, from 1."""
    t: float
    """Time within the trial at the start of the step [s]."""
    s: np.ndarray
    """Learner state."""
    a_super: np.ndarray | None
    """Supervisor action aS, or None when it was not supervising."""
    a_actor: np.ndarray
    """Actor action aA = πA(s)."""
    a_explore: np.ndarray
    """Exploration aE; zeros when exploration is off."""
    k: float
    """Gain in force for this step (after the caps, "supervisor inactive" and the stochastic draw)."""
    a: np.ndarray
    """Composite action sent to the task."""
    r: float
    """Reward."""
    delta: float
    """TD error δ (0 when learning is off)."""
    supervisor_active: bool
    """The supervisor returned an action this step."""
    outcome: str | None
    """The trial's outcome if this step ended it."""
    k_schedule: float = 1.0
    """The scheduler's k(s) before a supervisor's least weight capped it (1 when nobody supervised)."""
    learned: bool = False
    """Learning was on in this step."""


@dataclass(frozen=True)
class TrialResult:
    """One finished trial (a row of results.json)."""

    trial: int
    slot: str | None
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
    slot: str | None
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
    """The trial is done but for the supervisor letting go (the peg held deep in its slot)."""
    k_learned: float = 0.0
    """The visitation histogram's k at the current state: the autonomy the actor has earned here."""
    waiting: bool = False
    """The trial waits for the supervisor (``SessionConfig.wait_for_start``)."""
    min_weight: float = 0.0
    """The supervisor's least weight while it acts."""
    stochastic_k: bool = False
    """Footnote 2's draw is on."""


class Observer:
    """Hears what a session does; every hook is optional. Called under the session's lock."""

    def on_trial_start(self, session: Session) -> None:
        """A trial begins (the task was reset)."""

    def on_step(self, session: Session, record: StepRecord) -> None:
        """A control step happened (before the trial it ended, if any, is closed)."""

    def on_trial_end(self, session: Session, result: TrialResult) -> None:
        """A trial ended."""

    def on_event(self, session: Session, kind: str, fields: dict[str, Any]) -> None:
        """Something worth a note happened (an operator change, a non-finite action)."""

    def on_settings(self, session: Session, settings: Settings) -> None:
        """The runtime settings changed (the new value, whole)."""


class Session:
    """A supervised actor-critic session on one task.

    Args:
        task: What is learnt (:class:`teleop.tasks.base.Task`).
        learner: The actor and critic.
        gain: The gain scheduler of ``k_mode == "auto"`` (the visitation histogram).
        config: How the session starts.
        supervisor: Who supervises, or None for the actor alone.
        observers: Hear of every trial and step (a recording, a stall cut).
        parameters: More parameters to report with :meth:`parameters` (how the learner was built).
    """

    def __init__(self, task: Task, learner: SupervisedActorCritic, gain: Any, config: SessionConfig = SessionConfig(),
                 *, supervisor: Supervisor | None = None, observers: tuple[Observer, ...] | list[Observer] = (),
                 parameters: dict[str, Any] | None = None) -> None:
        self.config = config
        self._extra_parameters = dict(parameters or {})
        if config.slot not in (*task.targets, "random") and task.targets:
            raise ConfigError(f"unknown slot {config.slot!r}; valid slots: {', '.join((*task.targets, 'random'))}")
        self._target_rng = np.random.default_rng(np.random.SeedSequence(config.seed).spawn(3)[0])
        self.task, self.learner, self.gain = task, learner, gain
        self.observers: list[Any] = list(observers)
        self.lock = threading.RLock()
        self._settings = replace(config.settings(), max_time=task.time_limit if math.isfinite(task.time_limit)
                                 else None)
        self._slider_gain = ConstantGain(self._settings.k)
        self.supervisor: Supervisor | None = None
        self.trial = 0
        self.steps = 0
        self.results: list[TrialResult] = []
        self.learning_curve: list[tuple[int, float]] = []
        self._last_outcomes: deque[str] = deque(maxlen=10)
        self._last_grip = 0.0
        self._zero = np.zeros(learner.n_actions)
        self._waiting = self._start_requested = False
        self._pending_reset = False
        self._next_target: str | None = None
        self._learners = 0  # fresh learners made by new_learner(), for their seeds
        self._begin_trial(self._draw_target() if config.slot == "random" else config.slot)
        if supervisor is not None:
            self.set_supervisor(supervisor)

    # -- settings (any thread; they take effect at the next step) -----------------------
    @property
    def settings(self) -> Settings:
        """The runtime settings in force (a frozen value)."""
        return self._settings

    def update(self, **changes: Any) -> Settings:
        """Change runtime settings (names of :class:`Settings`), checked, swapped whole, heard by observers.

        Raises:
            ConfigError: An unknown name or a value the setting refuses.
        """
        unknown = sorted(set(changes) - set(Settings.__dataclass_fields__))
        if unknown:
            raise ConfigError(f"unknown setting {unknown[0]!r}; settings: {', '.join(Settings.__dataclass_fields__)}")
        with self.lock:
            new = replace(self._settings, **changes)
            if new.slot is not None and new.slot != "random" and self.task.targets and new.slot not in self.task.targets:
                raise ConfigError(f"unknown slot {new.slot!r}; valid slots: {', '.join(self.task.targets)}")
            if new == self._settings:
                return new
            self._settings = new
            self._slider_gain = ConstantGain(new.k)
            if new.max_time is not None:
                self.task.set_time_limit(new.max_time)
            if "slot" in changes and self._waiting and self._trial_steps == 0 and new.slot not in (None, "random"):
                self._retarget(new.slot)  # the trial waiting at home has not begun: it is this one's
            for o in self.observers:
                o.on_settings(self, new)
            return new

    # -- trials ----------------------------------------------------------------------------
    def _draw_target(self) -> str:
        return self.task.targets[int(self._target_rng.integers(len(self.task.targets)))]

    def _retarget(self, target: str) -> None:
        self.task.set_target(target)  # the same state, another target
        self._obs = self.task.observe()
        if self.supervisor is not None:
            self.supervisor.reset(target)
        for o in self.observers:
            o.on_trial_start(self)

    def _begin_trial(self, target: str | None) -> None:
        self.trial += 1
        self._waiting = self.config.wait_for_start
        self._start_requested = False
        self._obs = self.task.reset(target=target)
        self._last_grip = 0.0  # the task starts with its grip open: "hold still" must not close it again
        self.learner.begin_trial()
        if self.supervisor is not None:
            self.supervisor.reset(self.task.target)
        self._last_k = 0.0
        self._last_supervisor_active = False
        self._trial_steps = 0
        self._trial_k_sum = 0.0
        self._trial_k1 = 0
        self._trial_super = 0
        self._trial_return = 0.0
        for o in self.observers:
            o.on_trial_start(self)

    def _end_trial(self, outcome: str) -> TrialResult:
        steps = max(self._trial_steps, 1)
        result = TrialResult(
            trial=self.trial, slot=self.task.target, outcome=outcome, time_s=self._trial_steps * self.control_dt,
            steps=self._trial_steps, mean_k=self._trial_k_sum / steps,
            supervisor_active_share=self._trial_super / steps, k1_share=self._trial_k1 / steps,
            return_=self._trial_return,
        )
        self.results.append(result)
        self._last_outcomes.append(outcome)
        if outcome == "success":
            self.learning_curve.append((self.trial, result.time_s))
        if self._settings.learning:
            # With the histogram's failure_cut = 0 (the paper) success makes no difference.
            self.gain.end_trial(success=outcome in ("success", "reset"))
        for o in self.observers:
            o.on_trial_end(self, result)
        return result

    def _next_slot(self) -> str | None:
        pending = self._next_target or (self.supervisor.next_slot() if self.supervisor is not None else None)
        self._next_target = None
        if pending is not None:
            return pending
        slot = self._settings.slot
        return self._draw_target() if slot == "random" else (slot if slot is not None else self.task.target)

    @property
    def control_dt(self) -> float:
        """The task's control period [s]."""
        return float(self.task.control_dt)

    # -- the control step ----------------------------------------------------------------------
    def step(self) -> StepRecord | None:
        """One control step of Figure 2; starts the next trial when one ends.

        Returns None, and takes no step, while the trial waits for its start.
        """
        with self.lock:
            if self._pending_reset:
                self._pending_reset = False
                self._end_trial("reset")
                self._begin_trial(self._next_slot())
            if self._waiting:
                if not (self._start_requested or (self.supervisor is not None and self.supervisor.wants_to_start())):
                    return None
                self._waiting = False
                self.record_event("note", text="trial started", trial_step=self._trial_steps)
            if self.supervisor is not None:
                changes = self.supervisor.settings_change()
                if changes:
                    self.update(**changes)
            return self._step_locked()

    def _step_locked(self) -> StepRecord:
        st = self._settings
        obs = self._obs if self._obs is not None else self.task.observe()
        s = obs.s
        a_actor = self.learner.act(s)
        a_super = self._supervisor_action(obs, a_actor) if self.supervisor is not None else None
        a_explore = self.learner.explore() if st.exploration else self._zero
        supervisor_active = a_super is not None
        k_sched = 1.0
        if supervisor_active:
            k_sched = self._slider_gain.k(s) if st.k_mode == "slider" else self.gain.k(s)
            limit = self.supervisor.k_limit  # a supervisor may take over for a step (a grip press: 0)
            if limit is not None:
                k_sched = min(k_sched, limit)
            # The supervisor's authority: its action keeps at least min_weight.
            k = min(k_sched, 1.0 - st.min_weight) if st.min_weight > 0.0 else k_sched
            a, k_used = self.learner.composite(a_actor, a_explore, a_super, k, stochastic=st.stochastic_k)
            driven = True
        elif st.when_released == "actor":
            a, k_used = self.learner.composite(a_actor, a_explore, None, 1.0)
            # An actor that sits still has not driven: idle time earns no autonomy.
            driven = self.task.command_speed(a_actor) >= self.config.idle_speed
        else:
            # Hold still: nobody drives. k = 0 with no aS makes the actor update zero (Eq. 1).
            a = self._zero.copy()
            a[-1] = self._last_grip
            k_used, driven = 0.0, False
        if st.learning and driven:
            self.gain.observe(s)
        t = obs.time
        tr = self.task.step(a)
        self._obs = tr.observation
        delta = 0.0
        if st.learning:
            delta = self.learner.update(s, a_actor, a_explore, a_super, k_used, tr.reward, tr.observation.s,
                                        tr.terminal)
        self.steps += 1
        self._trial_steps += 1
        self._trial_k_sum += k_used
        self._trial_k1 += k_used >= 1.0
        self._trial_super += supervisor_active
        self._trial_return += tr.reward
        self._last_k = k_used
        self._last_grip = float(a[-1])
        self._last_supervisor_active = supervisor_active
        record = StepRecord(trial=self.trial, t=t, s=s, a_super=a_super, a_actor=a_actor, a_explore=a_explore,
                            k=k_used, a=a, r=tr.reward, delta=delta, supervisor_active=supervisor_active,
                            outcome=tr.outcome, k_schedule=k_sched, learned=st.learning)
        for o in self.observers:
            o.on_step(self, record)
        if tr.outcome is None and self.supervisor is not None and self.supervisor.ends_trial():
            self._pending_reset = True  # ended by hand after this step (a replayed reset)
        if tr.outcome is not None:
            self._end_trial(tr.outcome)
            self._begin_trial(self._next_slot())
        return record

    def _supervisor_action(self, obs: Any, a_actor: np.ndarray) -> np.ndarray | None:
        """The supervisor's action as finite floats (a copy) inside the task's bounds, or None.

        What a supervisor returns goes into Eq. 1, so it is checked: the wrong number
        of entries or something not numeric is a ConfigError naming the supervisor;
        NaN or inf counts as not supervising this step (logged, and noted), since one
        such value would ruin the actor's weights; values outside the task's action
        bounds (a grip of 5) are clipped to them.
        """
        raw = self.supervisor.act(obs)
        if raw is None:
            return None
        name, n = self.supervisor.name, self.learner.n_actions
        try:
            a = np.array(raw, dtype=np.float64)  # a copy: a supervisor may reuse its buffer
        except (TypeError, ValueError):
            raise ConfigError(f"supervisor {name} returned {raw!r}; an action is {n} numbers") from None
        if a.shape != (n,):
            raise ConfigError(f"supervisor {name} returned an action of shape {a.shape}; an action is {n} numbers")
        if not np.isfinite(a).all():
            _log.warning("supervisor %s returned %s at t = %.2f s: taken as not supervising", name, a, obs.time)
            self.record_event("note", text=f"supervisor {name} returned a non-finite action; not supervising")
            return None
        np.clip(a, self.task.action_low, self.task.action_high, out=a)
        return self.task.express(a, a_actor)

    def run_trial(self) -> TrialResult:
        """Step until the current trial ends (starting it if it waits); returns its result."""
        self.start_trial()
        n = len(self.results)
        while len(self.results) == n:
            self.step()
        return self.results[-1]

    # -- control from outside (any thread) ------------------------------------------------------
    def set_supervisor(self, supervisor: Supervisor | None) -> None:
        """Replace the supervisor; it is bound to the session and told the current trial's target."""
        from teleop.supervisors.base import as_supervisor

        with self.lock:
            self.supervisor = None if supervisor is None else as_supervisor(supervisor)
            if self.supervisor is not None:
                self.supervisor.bind(self)
                self.supervisor.reset(self.task.target)

    def start_trial(self) -> None:
        """Start the waiting trial at the next step, with nobody supervising yet."""
        with self.lock:
            self._start_requested = True

    def reset_trial(self) -> None:
        """End the current trial as "reset" and start a new one at the next step."""
        with self.lock:
            self._pending_reset = True

    def record_event(self, kind: str, **fields: Any) -> None:
        """Tell the observers of an event (e.g. ``operator_change``; a recording writes it)."""
        with self.lock:
            for o in self.observers:
                o.on_event(self, kind, {"trial": self.trial, **fields})

    def add_observer(self, observer: Any) -> None:
        with self.lock:
            self.observers.append(observer)

    def remove_observer(self, observer: Any) -> None:
        with self.lock:
            self.observers.remove(observer)

    @property
    def session_time(self) -> float:
        """Session clock: control steps since the session started times ``control_dt`` [s]."""
        return self.steps * self.control_dt

    # -- the learner -----------------------------------------------------------------------------
    def new_learner(self) -> None:
        """Start over with a fresh learner (the same tiles and parameters) and an empty histogram.

        The generator derives from the session's seed and the count of learners made
        so far, so a session repeats itself given the same inputs.
        """
        with self.lock:
            self._learners += 1
            rng = np.random.default_rng(np.random.SeedSequence(self.config.seed, spawn_key=(3, self._learners)))
            self.learner = self.learner.fresh(rng)
            self.learner.begin_trial()
            self.gain.load_state_dict({k: np.zeros_like(v) for k, v in self.gain.state_dict().items()})
            self.learning_curve.clear()
            self.record_event("note", text="learner replaced", setting="learner")

    def save_learner(self, path: Any) -> None:
        """Save the learner with the gain scheduler's state (a continued session hands over
        control where this one had got to)."""
        with self.lock:
            self.learner.save(path, extra={f"gain_{k}": v for k, v in self.gain.state_dict().items()})

    def load_learner(self, path: Any) -> None:
        """Continue with a saved learner (drawing from this session's generator) and its gain state."""
        with self.lock:
            self.learner = SupervisedActorCritic.load(path, self.learner.rng)
            self.learner.begin_trial()
            self.load_gain(path)
            self.record_event("note", text="learner replaced", setting="learner")

    def load_gain(self, path: Any) -> bool:
        """Restore the gain state saved with a learner; whether the file held one.

        Raises:
            ConfigError: The saved state does not fit this session's tiles.
        """
        saved = {k[len("gain_"):]: v for k, v in load_extra(path).items() if k.startswith("gain_")}
        if not saved:
            return False
        if "visited" in saved:  # the saved trial's visits are not this trial's
            saved["visited"] = np.zeros_like(saved["visited"])
        with self.lock:
            self.gain.load_state_dict(saved)
        return True

    def warm_up(self) -> None:
        """Run the learner's compiled code once, on a copy, before real-time stepping (numba
        compiles at the first call; inside a real-time step that would be late)."""
        import copy

        with self.lock:
            s = self.task.observe().s
            learner = copy.deepcopy(self.learner)
        a = learner.act(s)
        learner.update(s, a, np.zeros_like(a), a, 0.5, 0.0, s, False)

    # -- views -------------------------------------------------------------------------------------
    def predict_from(self, s: np.ndarray, horizon: int | None = None) -> np.ndarray:
        """Where the actor alone would take the task from state ``s`` (the bars), by the task's predictor."""
        return self.task.predict(self.learner.act, s, horizon if horizon is not None else self.predict_steps)

    def predict(self, horizon: int | None = None) -> np.ndarray:
        """:meth:`predict_from` the current state."""
        with self.lock:
            return self.predict_from(self.task.observe().s, horizon)

    @property
    def predict_steps(self) -> int:
        """Steps in the default forecast: 1 s ahead (section 3.2)."""
        return max(1, round(1.0 / self.control_dt))

    def status(self) -> SessionStatus:
        """A consistent snapshot for a status display."""
        with self.lock:
            st, obs = self._settings, self._obs if self._obs is not None else self.task.observe()
            return SessionStatus(
                trial=self.trial, t=self._trial_steps * self.control_dt, k=self._last_k, k_mode=st.k_mode,
                slot=self.task.target, supervisor_active=self._last_supervisor_active,
                supervisor_share=self._trial_super / max(self._trial_steps, 1),
                last_outcomes=tuple(self._last_outcomes), learning=st.learning, exploration=st.exploration,
                when_released=st.when_released, steps=self.steps, max_time=self.task.time_limit,
                awaiting_release=self.task.waiting_for_release(obs), k_learned=float(self.gain.k(obs.s)),
                waiting=self._waiting, min_weight=st.min_weight, stochastic_k=st.stochastic_k,
            )

    def parameters(self) -> dict[str, Any]:
        """Every parameter of the session, for results and recordings; the learner's are the
        ones in force (a learner passed in or loaded keeps its own)."""
        return {"session": asdict(self.config), "learner": asdict(self.learner.config), **self.task.parameters(),
                **self._extra_parameters}

    # -- the older setters, kept for callers that change one setting ------------------------------
    def set_k_mode(self, mode: str) -> None:
        self.update(k_mode=mode)

    def set_k(self, k: float) -> None:
        self.update(k=k)

    def set_slot(self, slot: str) -> None:
        """Target slot for the next trial, or for the trial that waits and has not begun."""
        if slot not in self.task.targets:
            raise ConfigError(f"unknown slot {slot!r}; valid slots: {', '.join(self.task.targets)}")
        self.update(slot=slot)

    def set_learning(self, on: bool) -> None:
        self.update(learning=on)

    def set_exploration(self, on: bool) -> None:
        self.update(exploration=on)

    def set_when_released(self, mode: str) -> None:
        self.update(when_released=mode)

    def set_min_weight(self, weight: float) -> None:
        self.update(min_weight=weight)

    def set_stochastic_k(self, on: bool) -> None:
        self.update(stochastic_k=on)

    def set_max_time(self, seconds: float) -> None:
        self.update(max_time=seconds)

    @property
    def k_slider(self) -> float:
        return self._settings.k

    @property
    def k_mode(self) -> str:
        return self._settings.k_mode
