"""Figure 4 reproduced: a scripted hand supervises through the browser's mouse inbox.

The paper's Figure 4 (section 3.2): "(a) the actor heads for the wrong slot ...
(b) a momentary correction by the human supervisor places the robot on track
for the upper target, after which (c) the actor completes the sub-task
autonomously." Here a :class:`ScriptedHand` plays the person. It drives the
session the browser builds (a drag takes over, k = 0; released, the actor drives
alone, k = 1) only through the :class:`teleop.supervisors.MouseSupervisor`'s
public methods, at the browser's rate, on a simulated clock. It knows the
hidden target slot, as the person does; the actor does not.

Training: trials on a seeded shuffle of the three slots. The hand demonstrates
the first ones and afterwards lets go, stepping in only when the bars (the
actor's predicted path) leave the route it would take, or the actor stalls.
Scenario: the actor alone heads for a wrong slot; the hand gives one brief
correction onto the target's route, lets go, and the actor is left to finish.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from teleop.errors import ConfigError, check_count, check_number
from teleop.figure4.draw import draw_figure, placeholder
from teleop.figure4.hand import HandConfig, ScriptedHand
from teleop.supervisors import MouseSupervisor
from teleop.tasks.peg import SLOTS, Observation

if TYPE_CHECKING:
    from teleop.session import StepRecord, TrialResult

__all__ = [
    "AIMS", "INTERPRETATIONS", "Exemplar", "Figure4Config", "Figure4Result", "Frame", "Reproduction",
    "ScenarioTrial", "TrainingTrial", "aims", "main", "payload", "summarise", "summary_line",
]


@dataclass(frozen=True)
class Figure4Config:
    """One reproduction of Figure 4: how many trials of each kind, and the hand."""

    seed: int = 0
    """Master seed: the session's, the slot order's and the hand's generators derive from it."""
    training_trials: int = 21
    """Training trials, on a seeded shuffle of the three slots (seven rounds of three)."""
    demo_trials: int = 12
    """Of those, the first ones the hand demonstrates whole (four rounds: four per slot)."""
    scenario_trials: int = 10
    """Scenario trials after training: the actor alone, one brief correction."""
    hand: HandConfig = field(default_factory=HandConfig)
    """How the hand moves."""
    heading_s: float = 3.0
    """Horizon of the prediction the hand reads a heading from [s] (the bars show its first second)."""
    max_time: float = 60.0
    """A trial's time limit [s]: the browser's (``teleop serve --max-time``'s default)."""

    def __post_init__(self) -> None:
        check_count("seed", self.seed, 0)
        check_number("max_time", self.max_time, positive=True)
        check_count("training_trials", self.training_trials, 0)
        check_count("demo_trials", self.demo_trials, 0)
        check_count("scenario_trials", self.scenario_trials, 0)
        if self.demo_trials > self.training_trials:
            raise ConfigError(f"demo_trials ({self.demo_trials}) cannot exceed training_trials "
                              f"({self.training_trials})")
        if self.training_trials + self.scenario_trials == 0:
            raise ConfigError("figure4 needs at least one trial")
        check_number("heading_s", self.heading_s, positive=True)


@dataclass(frozen=True)
class TrainingTrial:
    """One training trial (a row of results.json's ``training``)."""

    trial: int
    """Trial number in the session, from 1."""
    slot: str
    """The hidden target slot."""
    mode: str
    """demonstrate or supervise."""
    outcome: str
    """The session's outcome."""
    time_s: float
    """Trial length [s]."""
    person_share: float
    """Share of the trial's steps the person drove (the mouse supervisor active)."""
    corrections: int
    """Drags the hand started in a trial the actor was driving."""


@dataclass(frozen=True)
class ScenarioTrial:
    """One scenario trial (a row of results.json's ``scenario.trials``)."""

    trial: int
    """Trial number in the session, from 1."""
    slot: str
    """The hidden target slot."""
    predicted_slot_from_grasp: str | None
    """When this target was picked: where the actor's prediction from the grasp on the stand
    headed (the target is neither that slot nor the last trial's)."""
    predicted_slot_before: str | None
    """Where the actor's prediction headed when the hand stepped in (held peg)."""
    predicted_slot_after: str | None
    """Where it headed right after the hand let go."""
    correction_s: float | None
    """Length of the one correction, from press to release (or to the trial's end) [s];
    None: no correction."""
    released: bool
    """The hand let go before the trial ended (else the trial cannot count as the actor's)."""
    correction_reason: str | None
    """What the hand saw when it stepped in."""
    help_before_s: float
    """Time the hand drove before the peg was held (approach and grasp) [s]."""
    outcome: str
    """The session's outcome; after the correction nobody touched the mouse."""
    time_s: float
    """Trial length [s]."""
    person_share: float
    """Share of the trial's steps the person drove."""


@dataclass(frozen=True)
class Frame:
    """A moment of a scenario trial, for the figure."""

    step: int
    """Control steps of the trial before this moment."""
    qpos: np.ndarray
    """The simulation's positions then (nq,)."""
    bars: np.ndarray
    """The bars: the actor's predicted gripper positions over 1 s, (H, 2) [m]."""
    ahead: np.ndarray
    """The longer prediction the heading is read from, (H', 2) [m]."""
    heading: str | None
    """The slot it heads for."""


@dataclass(frozen=True)
class Exemplar:
    """The scenario trial drawn in fig4.png: (a) heading wrong, (b) the correction, (c) the end."""

    trial: int
    """Trial number in the session."""
    slot: str
    """The target slot."""
    before: Frame
    """When the hand stepped in."""
    release: Frame
    """When the hand let go."""
    end: Frame
    """The last step before the trial ended."""
    path: np.ndarray
    """Gripper positions of the whole trial, (n, 2) [m]."""
    person: np.ndarray
    """Whether the person drove each of those steps, (n,)."""
    control_dt: float
    """The control period [s]: a frame's time is its step times this."""
    outcome: str
    """How the trial ended."""


@dataclass(frozen=True)
class Figure4Result:
    """Everything one reproduction produced."""

    config: Figure4Config
    training: list[TrainingTrial]
    scenario: list[ScenarioTrial]
    exemplar: Exemplar | None
    parameters: dict[str, Any]
    """The session's, the mouse's and the reproduction's parameters."""

    def summary(self) -> dict[str, Any]:
        """The aggregates of issue 12's aims, plus counts, for results.json."""
        return summarise(self.training, self.scenario)


def summarise(training: list[TrainingTrial], scenario: list[ScenarioTrial]) -> dict[str, Any]:
    """Training success and late person share; the scenario's aggregates."""
    out: dict[str, Any] = {}
    if training:
        last = training[-5:]
        out["training_success"] = sum(t.outcome == "success" for t in training) / len(training)
        out["person_share_last5"] = float(np.mean([t.person_share for t in last]))
    corrected = [s for s in scenario if s.correction_s is not None]
    wrong = [s for s in scenario if s.predicted_slot_before not in (None, s.slot)]
    switched = [s for s in wrong if s.predicted_slot_after == s.slot]
    out["scenario_trials"] = len(scenario)
    out["corrected"] = len(corrected)
    out["success_after_correction"] = (sum(s.outcome == "success" and s.released for s in corrected)
                                       / len(corrected) if corrected else None)
    out["success"] = sum(s.outcome == "success" for s in scenario) / len(scenario) if scenario else None
    out["median_correction_s"] = float(np.median([s.correction_s for s in corrected])) if corrected else None
    out["wrong_slot_predicted_before"] = len(wrong) / len(scenario) if scenario else None
    out["switched_to_target"] = len(switched) / len(wrong) if wrong else None
    return out


AIMS = (
    ("success_after_correction", ">=", 0.9),
    ("median_correction_s", "<=", 1.5),
    ("switched_to_target", ">=", 0.9),
    ("person_share_last5", "<=", 0.3),
    ("training_success", ">=", 0.9),
)
"""Issue 12's aims for figure4: (aggregate, comparison, threshold)."""


def aims(summary: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Each aim's value, threshold and whether it is met."""
    out = {}
    for name, op, bound in AIMS:
        v = summary.get(name)
        met = v is not None and (v >= bound if op == ">=" else v <= bound)
        out[name] = {"value": v, "aim": f"{op} {bound:g}", "met": bool(met)}
    return out


class Reproduction:
    """The browser's session, its mouse inbox on a simulated clock, and the scripted hand.

    The session is configured exactly as ``teleop serve`` configures it for a
    person (a drag takes over, k = 0; released, the actor drives, k = 1; a
    trial waits for its start); the hand writes only the mouse inbox. The
    runner plays the page: it sets each next trial's target slot, and presses
    Start for trials the actor begins.

    Args:
        config: Trials and the hand.
        progress: Show a progress bar over trials (stderr).
    """

    def __init__(self, config: Figure4Config = Figure4Config(), *, progress: bool = False) -> None:
        from teleop.supervisors.mouse import person_session

        self.config = config
        self.progress = progress
        order_seq, hand_seq = np.random.SeedSequence(config.seed, spawn_key=(7,)).spawn(2)
        self._order_rng = np.random.default_rng(order_seq)
        self.training_slots = self._shuffle(config.training_trials)
        # Scenario targets are picked when the previous trial is past the fork; one uniform
        # number per trial makes the pick a function of what the actor heads for then.
        self._scenario_u = self._order_rng.random(config.scenario_trials)
        first = self.training_slots[0] if self.training_slots else "upper"
        # The browser's session (``teleop serve`` builds it here too), the inbox on a simulated clock.
        self.clock = [0.0]
        self.session, self.mouse = person_session(first, seed=config.seed, max_time=config.max_time,
                                                  mouse_kwargs={"clock": lambda: self.clock[0]})
        sim = self.session.task.sim.config
        self.dt = sim.control_dt
        self.hand = ScriptedHand(self.mouse, self.session.task.geometry, self.session.predict_from,
                                 config.hand, np.random.default_rng(hand_seq), control_dt=self.dt,
                                 heading_s=config.heading_s)
        self._next_scenario: tuple[str, str | None] | None = None
        self.on_step: Callable[[Observation, StepRecord], None] | None = None
        """Called after every control step with the observation before it and its StepRecord."""

    def _shuffle(self, n: int) -> list[str]:
        """``n`` target slots: rounds of the three slots, each round in a seeded order."""
        slots: list[str] = []
        while len(slots) < n:
            slots.extend(str(s) for s in self._order_rng.permutation(SLOTS))
        return slots[:n]

    def _scenario_pick(self, u: float) -> tuple[str, str | None]:
        """A scenario target the actor is unlikely to head for, and where it does head.

        The actor heads where the last correction took it more often than not, or
        where its prediction from the grasp on the stand leads (the bars a person
        sees there, carried on): the target is one of the slots that is neither,
        chosen with ``u``.
        """
        geo = self.session.task.geometry
        grasp = np.array([geo.rest[0], geo.rest[2], 1.0])
        heads = self.hand.predicted_slot(grasp, np.array([geo.peg_half_length, 0.0]),
                                         horizon_s=self.config.heading_s + 2.0)
        last = self.session.task.slot
        choices = [s for s in SLOTS if s not in (last, heads)]
        return choices[min(int(u * len(choices)), len(choices) - 1)], heads

    def run(self) -> Figure4Result:
        """Training, then the scenario trials; returns everything measured."""
        from tqdm import tqdm

        cfg = self.config
        plan = [(slot, "demonstrate" if i < cfg.demo_trials else "supervise")
                for i, slot in enumerate(self.training_slots)]
        plan += [(None, "scenario")] * cfg.scenario_trials
        training: list[TrainingTrial] = []
        scenario: list[ScenarioTrial] = []
        exemplars: list[tuple[ScenarioTrial, Exemplar]] = []
        with tqdm(total=len(plan), unit="trial", desc="figure4", disable=not self.progress, leave=False,
                  dynamic_ncols=True) as bar:
            for i, (slot, mode) in enumerate(plan):
                from_grasp = None
                if slot is None:  # a scenario trial: the target was picked during the last trial
                    slot, from_grasp = self._next_scenario
                nxt = plan[i + 1][0] if i + 1 < len(plan) else None
                u = self._scenario_u[i + 1 - cfg.training_trials] if nxt is None and i + 1 < len(plan) else None
                result, exemplar = self._trial(slot, mode, nxt, u)
                if mode == "scenario":
                    row = self._scenario_row(result, slot, from_grasp)
                    scenario.append(row)
                    if exemplar is not None:
                        exemplars.append((row, exemplar))
                else:
                    training.append(TrainingTrial(result.trial, slot, mode, result.outcome, result.time_s,
                                                  result.supervisor_active_share, len(self.hand.corrections)))
                bar.set_postfix_str(f"{mode} {slot} {result.outcome}", refresh=False)
                bar.update(1)
        return Figure4Result(cfg, training, scenario, _choose_exemplar(exemplars), self.parameters())

    def _scenario_row(self, result: TrialResult, slot: str, from_grasp: str | None) -> ScenarioTrial:
        hand = self.hand
        held = [c for c in hand.corrections if c.held]
        c = held[0] if held else None
        before = sum((x.end_t if x.end_t is not None else hand.t) - x.start_t for x in hand.corrections if not x.held)
        return ScenarioTrial(
            trial=result.trial, slot=slot, predicted_slot_from_grasp=from_grasp,
            predicted_slot_before=None if c is None else c.heading_before,
            predicted_slot_after=None if c is None else c.heading_after,
            correction_s=None if c is None else round((hand.t if c.end_t is None else c.end_t) - c.start_t, 9),
            released=c is not None and c.end_t is not None,
            correction_reason=None if c is None else c.reason,
            help_before_s=round(before, 9), outcome=result.outcome, time_s=result.time_s,
            person_share=result.supervisor_active_share,
        )

    def _trial(self, slot: str, mode: str, next_slot: str | None,
               u: float | None) -> tuple[TrialResult, Exemplar | None]:
        """Run one trial with the hand in ``mode``.

        Args:
            slot: This trial's target (the session already has it).
            mode: What the hand does.
            next_slot: The next trial's target, or None: a scenario target, picked with
                ``u`` whenever the hand is not dragging (the session starts the next
                trial the moment this one ends, with the slot set last).
            u: A uniform number for that pick.

        Returns:
            The session's trial result and, for a scenario trial with a correction of
            the held peg, the frames the figure needs (else None).
        """
        session, hand = self.session, self.hand
        obs = session.task.observe()
        if obs.slot != slot:
            raise RuntimeError(f"trial aimed at {slot!r} but the session has {obs.slot!r}")
        # The next trial's target is set once this one has begun: a trial still waiting at
        # home takes a new slot as its own (the browser's slot menu).
        pending, begun = next_slot, False
        hand.begin_trial(slot, mode, obs)
        if mode != "demonstrate":
            self.clock[0] += hand.reaction_delay()  # the person looks at the bars, then presses Start
            session.start_trial()
        capture = mode == "scenario"
        frames: dict[str, Frame] = {}
        path: list[np.ndarray] = []
        person: list[bool] = []
        last_obs, last_qpos = obs, session.task.sim.data.qpos.copy()
        n = len(session.results)
        while len(session.results) == n:
            obs = session.task.observe()
            first = next((c for c in hand.corrections if c.held), None)
            open_before = first is not None and first.end_t is None
            hand.tick(obs)
            if next_slot is None and u is not None and not hand.dragging and pending is None and begun:
                self._next_scenario = self._scenario_pick(u)
                session.set_slot(self._next_scenario[0])
            if capture:
                first = next((c for c in hand.corrections if c.held), None)
                if first is not None and "before" not in frames:
                    frames["before"] = self._frame(obs, len(path))
                if first is not None and open_before and first.end_t is not None:
                    frames["release"] = self._frame(obs, len(path))
                last_obs, last_qpos = obs, session.task.sim.data.qpos.copy()
            rec = session.step()
            self.clock[0] += self.dt
            begun = begun or rec is not None
            if begun and pending is not None:
                session.set_slot(pending)
                pending = None
            if rec is not None and self.on_step is not None:
                self.on_step(obs, rec)
            if rec is not None and capture:
                path.append(np.asarray(obs.gripper_xz, float).copy())
                person.append(bool(rec.supervisor_active))
        hand.end_trial()
        result = session.results[-1]
        exemplar = None
        if capture and "before" in frames and "release" in frames:
            end = self._frame(last_obs, len(path) - 1, qpos=last_qpos)
            exemplar = Exemplar(result.trial, slot, frames["before"], frames["release"], end,
                                np.array(path), np.array(person), self.dt, result.outcome)
        return result, exemplar

    def _frame(self, obs: Observation, step: int, qpos: np.ndarray | None = None) -> Frame:
        s = obs.s
        ahead = self.session.predict_from(s, max(1, round(self.config.heading_s / self.dt)))
        return Frame(step=step, qpos=self.session.task.sim.data.qpos.copy() if qpos is None else qpos,
                     bars=self.session.predict_from(s), ahead=ahead, heading=self.hand.heading(obs))

    def parameters(self) -> dict[str, Any]:
        """Every parameter: the session's (as the browser's), the mouse's, the hand's, the trials'."""
        from dataclasses import asdict

        import inspect

        cfg = self.config
        sim = self.session.task.sim.config
        # The browser's inbox: its defaults, with the controller's speed limit and workspace.
        mouse = {name: p.default for name, p in inspect.signature(MouseSupervisor).parameters.items()
                 if p.default is not inspect.Parameter.empty and name != "clock"}
        mouse.update(max_speed=sim.max_speed, workspace=list(sim.workspace), clock="simulated: control steps")
        return {
            "figure4": {k: v for k, v in asdict(cfg).items() if k != "hand"},
            "hand": asdict(cfg.hand),
            "mouse": mouse,
            **self.session.parameters(),
        }


def _choose_exemplar(exemplars: list[tuple[ScenarioTrial, Exemplar]]) -> Exemplar | None:
    """The trial to draw: the paper's case (middle, then upper) if there is one, else any
    successful trial whose predicted slot switched from a wrong one to the target."""
    good = [(row, e) for row, e in exemplars if row.outcome == "success"
            and row.predicted_slot_before not in (None, row.slot) and row.predicted_slot_after == row.slot]
    for want in (("upper", "middle"), ("upper", None), (None, None)):
        for row, e in good:
            if want[0] in (None, row.slot) and want[1] in (None, row.predicted_slot_before):
                return e
    return exemplars[0][1] if exemplars else None



INTERPRETATIONS = (
    "'Momentary correction' (Figure 4(b)) is one drag of the mouse: from the press after the person's "
    "reaction delay (0.25-0.45 s after the bars went wrong) to the release; correction_s is its length.",
    "'Heads for the wrong slot' (Figure 4(a)) is read off the actor's kinematic prediction over 3 s from the "
    "state when the hand steps in: the slot where it reaches the board, else the slot whose route it runs "
    "nearest to; the bars drawn are its first second, as the browser draws them.",
    "'Completes the sub-task autonomously' (Figure 4(c)): after the release nobody touches the mouse again in "
    "that trial; only the session's outcome 'success' (peg inserted and let go) counts.",
    "'After 20 learning trials' (Figure 4's caption): 21 training trials, seven rounds of the three slots in a "
    "seeded order; the hand demonstrates the first twelve and supervises the rest.",
    "The target slot is hidden from the actor (section 3.2): the actor's state is (x, z, held); the hand and "
    "the results know the slot.",
    "Scenario targets are chosen where the actor is likely to go wrong: neither the last trial's slot nor the "
    "slot its prediction from the grasp leads to; wrong_slot_predicted_before reports how often it did.",
)
"""Every reading of an ambiguous sentence of the paper this reproduction needed."""


def payload(result: Figure4Result) -> dict[str, Any]:
    """results.json: parameters, interpretations, every trial, the aggregates and the aims."""
    from dataclasses import asdict

    import mujoco

    import teleop

    summary = result.summary()
    scenario = {k: summary[k] for k in ("success_after_correction", "median_correction_s",
                                        "wrong_slot_predicted_before", "switched_to_target", "success",
                                        "corrected", "scenario_trials")}
    e = result.exemplar
    return {
        "command": "figure4",
        "seed": result.config.seed,
        "learner_changes": "none: the session's defaults, as teleop serve uses them",
        "parameters": result.parameters,
        "interpretations": list(INTERPRETATIONS),
        "training": [asdict(t) for t in result.training],
        "scenario": {"trials": [asdict(s) for s in result.scenario], **scenario},
        "summary": summary,
        "aims": aims(summary),
        "figure": None if e is None else {
            "file": "fig4.png", "trial": e.trial, "slot": e.slot,
            "panels_s": [round(e.before.step * e.control_dt, 3), round(e.release.step * e.control_dt, 3),
                         round((e.end.step + 1) * e.control_dt, 3)],
            "heading": [e.before.heading, e.release.heading],
        },
        "versions": {"teleop": teleop.__version__, "mujoco": mujoco.__version__, "numpy": np.__version__},
    }


def summary_line(result: Figure4Result, out: Path) -> str:
    """The one line ``teleop figure4`` ends with: the aims' numbers and where the files are."""
    s = result.summary()
    met = aims(s)
    corrected = [x for x in result.scenario if x.correction_s is not None]
    ok = sum(x.outcome == "success" and x.released for x in corrected)
    none = len(result.scenario) - len(corrected)

    def num(v: float | None, unit: str = "") -> str:
        return "n/a" if v is None else f"{v:.2f}{unit}"

    train_ok = sum(t.outcome == "success" for t in result.training)
    return (
        f"teleop figure4: seed {result.config.seed}: training {train_ok}/{len(result.training)} succeeded, "
        f"person's share over the last 5 {num(s.get('person_share_last5'))}; scenario: {ok}/{len(corrected)} "
        f"succeeded after one correction (median {num(s['median_correction_s'], ' s')}"
        f"{f', {none} needed none' if none else ''}), wrong slot predicted before in "
        f"{num(s['wrong_slot_predicted_before'])}, then switched to the target in {num(s['switched_to_target'])}; "
        f"aims met {sum(a['met'] for a in met.values())}/{len(met)} -> {out / 'results.json'}, {out / 'fig4.png'}"
    )


def main(config: Figure4Config, out: str | Path) -> int:
    """``teleop figure4``: play the reproduction, write ``out``/results.json and fig4.png together."""
    from teleop.headless import write_json
    from teleop.offscreen import SideView
    from teleop.paths import write_together

    view = SideView()  # before any work: no offscreen rendering is one line now, not after the run
    try:
        rep = Reproduction(config, progress=True)
        result = rep.run()
        data = payload(result)
        geometry, qpos = rep.session.task.geometry, rep.session.task.sim.data.qpos.copy()

        def figure(path: Path) -> None:
            if result.exemplar is None:
                placeholder(view, qpos, path)
            else:
                draw_figure(result.exemplar, path, geometry=geometry,
                            caption=f"teleop figure4 --seed {config.seed}: scenario trial {result.exemplar.trial}, "
                                    f"target {result.exemplar.slot}", view=view)

        write_together(out, {"results.json": lambda p: write_json(p, data), "fig4.png": figure})
    finally:
        view.close()
    print(summary_line(result, out))
    return 0

