"""The control step (teleop/session.py) on the peg task: the paper's shift of control.

These are the issue's claims, run on the real world with small budgets.
"""

from __future__ import annotations

import numpy as np
import pytest

from dataclasses import replace

from teleop.errors import ConfigError
from teleop.gain import HistogramConfig, StallConfig, StallCut
from teleop.learner import LearnerConfig
from teleop.session import Session, SessionConfig
from teleop.supervisors import PAPER_SCRIPTED, IntermittentSupervisor, MouseSupervisor, ScriptedSupervisor
from teleop.tasks.base import Transition
from teleop.tasks.peg import PEG_LEARNER, SLOTS, PegSetup, make_learner, peg_session


def scripted_session(**kw) -> Session:
    """A peg session with the scripted supervisor as `--paper` runs it (section 3's parameters and the
    supervisor as it was); Figure 2's parameters and the stall cut in ``kw`` too."""
    setup = PegSetup()
    learner = {k: kw.pop(k) for k in ("lam", "td_scale", "sigma", "actor_delta_clip") if k in kw}
    setup = replace(setup, learner=replace(setup.learner, **learner))
    if "stall_cut" in kw:
        setup = replace(setup, stall=replace(setup.stall, cut=kw.pop("stall_cut")))
    session = peg_session(SessionConfig(**kw), setup)
    session.set_supervisor(ScriptedSupervisor(session.task.geometry, session.task.sim.config, PAPER_SCRIPTED))
    return session


def evaluate_alone(session: Session) -> str:
    """One trial of the actor alone: no supervisor, no exploration, no learning."""
    session.set_supervisor(None)
    session.set_learning(False)
    session.set_exploration(False)
    return session.run_trial().outcome


@pytest.mark.parametrize("slot", SLOTS)
def test_full_supervision_succeeds_on_trial_one_for_ten_seeds(slot):
    outcomes = [scripted_session(slot=slot, k=0.0, seed=seed).run_trial().outcome for seed in range(10)]
    assert outcomes == ["success"] * 10


def test_actor_alone_inserts_after_ten_supervised_trials():
    """Section 3.2: after a handful of supervised trials the actor can propose the task."""
    wins = 0
    for seed in range(10):
        session = scripted_session(slot="upper", k=0.0, seed=seed)
        for _ in range(10):
            assert session.run_trial().outcome == "success"
        wins += evaluate_alone(session) == "success"
    assert wins >= 8


def test_visitation_histogram_hands_over_control_and_keeps_success():
    """k from the state-visitation histogram: 90% of steps at k = 1 by trial 50, success >= 95%."""
    results = []
    for seed in (0, 1):
        session = scripted_session(slot="upper", k="auto", seed=seed)
        trials = [session.run_trial() for _ in range(50)]
        assert trials[0].k1_share == 0.0 and trials[0].mean_k == 0.0  # starts fully supervised
        assert trials[-1].k1_share >= 0.9
        results += trials
    success = np.mean([r.outcome == "success" for r in results])
    assert success >= 0.95


def test_intermittent_supervisor_with_hidden_random_target():
    """The target slot is hidden from the actor; the supervisor steps in only when needed.

    With `teleop run --supervisor intermittent`'s defaults (section 3's parameters, the scripted
    supervisor's defaults inside) its share over the last 20 of 100 trials is below the issue's
    28 %: 23.7 % on this seed, where the supervisor as it was (`--paper`) leaves it 27.1 % (over
    seeds 0-19: 27.2 % against 29.7 %, docs/scheduler.md). One seed, chosen because it separates
    the two, not evidence of the 20-seed figure.
    """
    from teleop.headless import HIDDEN_SETUP

    session = peg_session(SessionConfig(slot="random", k=0.0, seed=15), HIDDEN_SETUP)
    session.set_supervisor(IntermittentSupervisor(ScriptedSupervisor(session.task.geometry, session.task.sim.config)))
    trials = [session.run_trial() for _ in range(100)]
    assert {r.slot for r in trials} == set(SLOTS)
    assert np.mean([r.outcome == "success" for r in trials]) >= 0.95
    first = trials[0].supervisor_active_share
    last = np.mean([r.supervisor_active_share for r in trials[-20:]])
    assert last < 0.5 * first and last < 0.25


def test_same_seed_same_trajectory_bit_for_bit():
    def trajectory(seed: int) -> np.ndarray:
        session = scripted_session(slot="random", k="auto", seed=seed)
        rows = []
        for _ in range(300):
            record = session.step()
            rows.append(np.concatenate([session.task.sim.data.qpos, record.a, [record.delta]]))
        return np.array(rows)

    a, b = trajectory(3), trajectory(3)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, trajectory(4))


def test_composite_action_is_the_papers_blend():
    session = scripted_session(slot="middle", k=0.25, seed=0, exploration=True)
    for _ in range(40):
        r = session.step()
        expected = 0.25 * (r.a_actor + r.a_explore) + 0.75 * r.a_super
        assert np.allclose(r.a, expected, atol=1e-12)
        assert r.k == 0.25


def test_supervisor_inactive_actor_drives_or_holds():
    session = peg_session(SessionConfig(slot="upper", k=0.0, seed=0))
    clock = [0.0]
    mouse = MouseSupervisor(max_speed=0.25, workspace=session.task.sim.config.workspace, clock=lambda: clock[0])
    session.set_supervisor(mouse)
    r = session.step()
    assert not r.supervisor_active and r.k == 1.0  # released: the actor drives alone
    session.set_when_released("hold")
    start = session.task.sim.gripper_xz().copy()
    for _ in range(10):
        r = session.step()
    assert r.k == 0.0 and np.allclose(r.a[:2], 0.0)
    assert np.linalg.norm(session.task.sim.gripper_xz() - start) < 0.005
    mouse.begin_drag()
    mouse.set_target(start + [0.05, 0.0])
    for _ in range(10):
        r = session.step()
    assert r.supervisor_active
    assert session.task.sim.gripper_xz()[0] > start[0] + 0.02


def test_runtime_settings_validate():
    session = peg_session(SessionConfig(slot="upper", k=0.5))
    session.set_k(7.0)
    assert session.k_slider == 1.0
    with pytest.raises(ConfigError):
        session.set_k(float("nan"))
    with pytest.raises(ConfigError, match="valid slots"):
        session.set_slot("attic")
    with pytest.raises(ConfigError):
        session.set_k_mode("magic")
    with pytest.raises(ConfigError, match="valid slots"):
        peg_session(SessionConfig(slot="attic"))  # the task knows its slots
    with pytest.raises(ConfigError):
        SessionConfig(k=1.5)


def test_save_and_load_learner_drives_the_same(tmp_path):
    session = scripted_session(slot="lower", k=0.0, seed=2)
    for _ in range(3):
        session.run_trial()
    path = tmp_path / "learner.npz"
    session.save_learner(path)
    other = peg_session(SessionConfig(slot="lower", seed=9))
    other.load_learner(path)
    s = np.array([0.3, 0.3, 1.0])
    assert np.array_equal(other.learner.act(s), session.learner.act(s))


def test_a_failure_is_charged_the_rest_of_the_cap_and_a_timeout_bootstraps(monkeypatch):
    session = scripted_session(slot="upper", k=0.0, seed=0)
    calls = []
    real_update = session.learner.update

    def spy(s, aA, aE, aS, k, r, s_next, terminal):
        calls.append((r, terminal))
        return real_update(s, aA, aE, aS, k, r, s_next, terminal)

    monkeypatch.setattr(session.learner, "update", spy)
    real_step = session.task.step
    outcome = {"value": None}

    def step(a):
        # The task's rules for the outcome we make up (its own step charges and marks it).
        tr = real_step(a)
        value = outcome["value"]
        charge = max(cap - session._trial_steps - 1, 0) if value == "dropped" else 0
        return Transition(tr.observation, -1.0 - charge, value, value not in (None, "timeout"))

    cap = round(session.task.config.max_time / session.task.sim.config.control_dt)

    monkeypatch.setattr(session.task, "step", step)
    for _ in range(9):
        session.step()
    outcome["value"] = "dropped"
    record = session.step()  # the 10th step of the trial drops the peg
    cap = round(session.task.config.max_time / session.task.sim.config.control_dt)
    assert record.outcome == "dropped"
    assert calls[-1] == (-1.0 - (cap - 10), True)
    assert session.results[-1].return_ == -cap
    outcome["value"] = "timeout"
    session.step()
    assert calls[-1] == (-1.0, False)
    assert [c[1] for c in calls[:9]] == [False] * 9


def _stuck_session(stall_cut: float) -> Session:
    """A histogram that hands every state to an actor that does not move (πA = 0, no exploration)."""
    session = scripted_session(slot="upper", k="auto", seed=0, exploration=False, stall_cut=stall_cut)
    session.gain.weights[:] = 1.0  # k = 1 everywhere
    return session


def test_stall_cut_hands_a_stuck_state_back_to_the_supervisor():
    paper = _stuck_session(0.0)
    records = [paper.step() for _ in range(60)]
    assert all(r.k == 1.0 for r in records) and _cuts(paper) == 0
    assert np.hypot(*(records[-1].s[:2] - records[0].s[:2])) < 0.01  # stuck: nobody moves the arm

    cut = _stuck_session(1.0)
    records = [cut.step() for _ in range(41)]
    window = round(StallConfig().window / cut.task.sim.config.control_dt)
    assert all(r.k == 1.0 for r in records[:window]) and _cuts(cut) == 1  # after 2 s without motion
    assert cut.gain.k(records[window - 1].s) == 0.0
    assert records[window].k == 0.0 and records[window].supervisor_active  # the supervisor drives there
    with pytest.raises(ConfigError):
        StallConfig(cut=1.5)


def _cuts(session: Session) -> int:
    return sum(o.cuts for o in session.observers if isinstance(o, StallCut))


def test_teleop_runs_defaults_beat_the_supervisor():
    """Issue goal: within 300 trials the actor alone takes at most 0.8 of the scripted supervisor's time.

    `teleop run`'s defaults (the recipe, td_scale 0.75 annealed to 0.3 over trials 200-300, the trust
    gain, the scripted supervisor's defaults), upper slot, seed 0: 0.711 (docs/scheduler.md part 3,
    30 seeds per slot).
    """
    from teleop.gain import TrustConfig
    from teleop.headless import RUN_SETUP, RunConfig, run, supervisor_times

    evaluations: list = []
    cfg = RunConfig(session=SessionConfig(slot="upper", k="auto", seed=0), setup=replace(RUN_SETUP, trust=TrustConfig()),
                    trials=300, eval_every=300)
    _, trials = run(cfg, progress=False, evaluations=evaluations)
    assert np.mean([t.outcome == "success" for t in trials]) >= 0.95
    alone = evaluations[-1].result
    assert alone.outcome == "success"
    assert alone.time_s <= 0.8 * supervisor_times()["upper"]


def test_warm_up_leaves_the_session_as_it_was():
    """teleop serve compiles the learner's kernels before real time starts; the session must not notice."""
    runs = []
    for warm in (False, True):
        s = peg_session(SessionConfig(slot="upper", seed=3, k="auto"))
        s.set_supervisor(ScriptedSupervisor(s.task.geometry, s.task.sim.config))
        if warm:
            s.warm_up()
        r = s.run_trial()
        runs.append((r, s.learner.critic_weights.tobytes(), s.learner.actor_weights.tobytes()))
    assert runs[0] == runs[1]


class _Fixed:
    """A custom supervisor (the documented protocol) returning whatever it is given."""

    def __init__(self, value) -> None:
        self.value = value

    def reset(self, slot: str) -> None:
        pass

    def act(self, obs):
        return self.value


def test_a_supervisors_bad_action_never_reaches_the_learner():
    # One NaN in aS would make the actor's weights NaN for good (Eq. 1): it counts as not supervising.
    s = peg_session(SessionConfig(k=0.0), supervisor=_Fixed(np.array([np.nan, 0.0, 0.0])))
    records = [s.step() for _ in range(5)]
    assert all(r.a_super is None and not r.supervisor_active for r in records)
    assert np.isfinite(s.learner.actor_weights).all()
    # Out of the action bounds: clipped (a grip of 5 is a closed grip, 1).
    s = peg_session(SessionConfig(k=0.0), supervisor=_Fixed([1e300, 0.0, 5.0]))
    r = s.step()
    assert isinstance(r.a_super, np.ndarray) and r.a_super.tolist() == [0.25, 0.0, 1.0]
    assert np.abs(s.learner.actor_weights).max() < 1.0
    for bad in ("abc", 0.3, [0.0, 0.0], [0.0, 0.0, 0.0, 1.0]):
        with pytest.raises(ConfigError, match="supervisor _Fixed returned"):
            peg_session(SessionConfig(k=0.0), supervisor=_Fixed(bad)).step()


def test_a_supervisor_reusing_its_output_buffer_does_not_rewrite_past_steps():
    class Buffer(_Fixed):
        def act(self, obs):
            self.value[0] += 0.01
            return self.value

    s = peg_session(SessionConfig(k=0.0), supervisor=Buffer(np.zeros(3)))
    assert [round(s.step().a_super[0], 6) for _ in range(3)] == [0.01, 0.02, 0.03]


def test_a_supervisor_given_to_the_constructor_is_bound_like_a_set_one():
    # The intermittent supervisor needs the session (its predictor); unbound it supervised every step.
    def trial(via_constructor: bool):
        cfg = SessionConfig(slot="middle", seed=3, k=0.0)
        probe = peg_session(cfg)
        sup = IntermittentSupervisor(ScriptedSupervisor(probe.task.geometry, probe.task.sim.config))
        if via_constructor:
            s = peg_session(cfg, supervisor=sup)
        else:
            s = peg_session(cfg)
            s.set_supervisor(sup)
        r = s.run_trial()
        return r.outcome, r.steps, r.supervisor_active_share, sup.interventions

    assert trial(True) == trial(False)


def test_parameters_report_a_given_learners_own_values():
    from teleop.sim import SimConfig

    learner = make_learner(PegSetup(), SimConfig(), np.random.default_rng(0))
    setup = PegSetup(learner=replace(PEG_LEARNER, td_scale=0.5, lam=1.0))
    s = peg_session(SessionConfig(), setup, learner=learner)
    p = s.parameters()["learner"]
    assert (p["td_scale"], p["lam"]) == (0.05, 0.7) == (s.learner.config.td_scale, s.learner.config.lam)


def test_a_saved_learner_carries_the_visitation_histogram(tmp_path):
    # DESIGN: weights, traces and scheduler state save and load. Without the histogram a
    # continued session gave control back to the supervisor everywhere (k = 0).
    from teleop.headless import RunConfig, _build_session

    cfg = SessionConfig(slot="upper", seed=3, k="auto")
    a = peg_session(cfg)
    a.set_supervisor(ScriptedSupervisor(a.task.geometry, a.task.sim.config))
    for _ in range(3):
        a.run_trial()
    a.save_learner(tmp_path / "l.npz")
    home_k = a.gain.k(a.task.observe().s)
    assert home_k > 0
    b = peg_session(cfg)
    b.load_learner(tmp_path / "l.npz")
    assert np.array_equal(b.gain.weights, a.gain.weights) and b.gain.n_trials == 3
    assert b.gain.k(b.task.observe().s) == pytest.approx(home_k)
    c = _build_session(RunConfig(session=cfg, load_learner=tmp_path / "l.npz"))  # teleop run --load-learner
    assert np.array_equal(c.gain.weights, a.gain.weights)
    # A learner saved on its own (no session) has no histogram: loading keeps the session's.
    a.learner.save(tmp_path / "bare.npz")
    assert not b.load_gain(tmp_path / "bare.npz")


@pytest.mark.parametrize("cls, kwargs", [
    (SessionConfig, {"learning": "no"}), (SessionConfig, {"exploration": "off"}), (SessionConfig, {"k": True}),
    (SessionConfig, {"k": None}), (SessionConfig, {"seed": -1}), (SessionConfig, {"seed": 1.5}),
    (SessionConfig, {"seed": "abc"}), (LearnerConfig, {"td_scale": float("nan")}), (LearnerConfig, {"lam": 2.0}),
    (PegSetup, {"n_tilings": 0}), (StallConfig, {"window": 0}), (HistogramConfig, {"decay": 1.5}),
    (PegSetup, {"learner": LearnerConfig(sigma=(0.1,))}),
])
def test_configs_refuse_bad_values_when_built(cls, kwargs):
    # "no" was truthy (learning on); a bad seed failed later inside numpy.
    with pytest.raises(ConfigError):
        cls(**kwargs)


def test_runtime_switches_refuse_what_is_not_a_bool():
    s = peg_session(SessionConfig())
    for call in (lambda: s.set_learning("off"), lambda: s.set_exploration("no"), lambda: s.set_k(None),
                 lambda: s.set_k("abc")):
        with pytest.raises(ConfigError):
            call()


def test_a_supervisor_needs_only_act():
    # DESIGN's protocol is act(observation) -> action | None; reset is optional.
    class OnlyAct:
        def act(self, obs):
            return np.array([0.0, 0.01, 0.0])

    s = peg_session(SessionConfig(k=0.0), supervisor=OnlyAct())
    assert s.step().supervisor_active
    s.reset_trial()
    assert s.step().supervisor_active


def test_hold_still_starts_each_trial_with_the_fingers_open():
    """README: "Each trial starts with the grip command open, as the fingers are." With
    "hold still", the held grip once carried over from the last trial and closed them."""

    class ClosesThenLets:
        def __init__(self):
            self.calls = 0

        def act(self, obs):
            self.calls += 1
            return np.array([0.0, 0.0, 1.0]) if self.calls <= 5 else None  # close, then let go

    s = peg_session(SessionConfig(slot="upper", seed=0, when_released="hold", learning=False, exploration=False))
    s.set_supervisor(ClosesThenLets())
    for _ in range(10):
        rec = s.step()
    assert rec.a[2] == 1.0  # held closed after the supervisor let go
    s.reset_trial()
    grips = [s.step().a[2] for _ in range(10)]
    assert s.trial == 2 and grips == [0.0] * 10
    assert s.task.sim.finger_gap() > 0.045  # still open (0.05)


def test_the_status_says_when_letting_go_would_finish_the_trial():
    """A person who pushed the peg home may not know success needs the fingers open."""
    s = scripted_session(slot="middle", k=0.0, seed=0, learning=False, exploration=False)
    waiting = []
    while True:
        rec = s.step()
        waiting.append(s.status().awaiting_release)
        if rec.outcome is not None:
            break
    assert rec.outcome == "success" and s.status().max_time == 30.0
    assert any(waiting) and not waiting[0] and not waiting[-1]  # the last: the next trial's start
    first = waiting.index(True)
    assert all(waiting[first:-1])  # from deep enough in the slot until the fingers opened


def _trusting_session(**kw) -> Session:
    """A peg session whose gain is the trust gain (``teleop run --k trust``) with full trust earned."""
    from teleop.gain import TrustConfig, TrustGain

    session = peg_session(SessionConfig(**{"slot": "upper", "k": "auto", "seed": 0, **kw}),
                          PegSetup(trust=TrustConfig()))
    assert isinstance(session.gain, TrustGain)
    session.gain.trust = 1.0  # k(s) = 1 everywhere, visited or not
    return session


def test_an_intermittent_intervention_moves_the_arm_whatever_the_trust():
    """The human keeps control: `teleop run --supervisor intermittent --k trust` sets the supervisor's
    least weight to 1, so an intervention takes over although the scheduler says k = 1."""
    session = _trusting_session(supervisor_min_weight=1.0, exploration=False)
    session.set_supervisor(IntermittentSupervisor(ScriptedSupervisor(session.task.geometry, session.task.sim.config)))
    records = [session.step() for _ in range(120)]
    active = [r for r in records if r.supervisor_active]
    assert active, "a fresh actor does not move: the supervisor must step in"
    for r in active:
        assert r.k_schedule == 1.0 and r.k == 0.0
        np.testing.assert_array_equal(r.a, r.a_super)
    assert np.hypot(*(records[-1].s[:2] - records[0].s[:2])) > 0.02  # it moved where the supervisor said


def test_trust_gain_is_saved_with_the_learner_and_restored(tmp_path):
    session = _trusting_session()
    session.set_supervisor(ScriptedSupervisor(session.task.geometry, session.task.sim.config))
    session.gain.trust = 0.0
    for _ in range(2):
        session.run_trial()
    assert session.gain.trust == 0.04 and session.gain.n_trials == 2
    path = tmp_path / "learner.npz"
    session.save_learner(path)
    other = _trusting_session()
    other.load_learner(path)
    assert other.gain.trust == 0.04 and other.gain.n_trials == 2
    np.testing.assert_array_equal(other.gain.weights, session.gain.weights)
    plain = peg_session(SessionConfig(slot="upper", k="auto", seed=0))
    plain.load_learner(path)  # --k auto reads the histogram part of a trust learner
    np.testing.assert_array_equal(plain.gain.weights, session.gain.weights)


def test_a_trust_setup_survives_its_recorded_parameters():
    """A recording of `teleop run --k trust` replays (replay:FILE, train) with the trust gain it had."""
    import json

    from teleop.gain import TrustConfig
    from teleop.tasks.peg import recorded_configs

    setup = PegSetup(trust=TrustConfig(rise=0.1, fall=0.25))
    session = peg_session(SessionConfig(slot="upper", k="auto", seed=0), setup)
    params = json.loads(json.dumps(session.parameters()))  # as a recording stores them
    got = recorded_configs(params)[1]  # (the learner's action bounds come filled in)
    assert got.trust == setup.trust and got.histogram == setup.histogram and got.stall == setup.stall
    plain = json.loads(json.dumps(peg_session(SessionConfig(slot="upper", k="auto", seed=0)).parameters()))
    assert recorded_configs(plain)[1].trust is None
    del plain["setup"]["trust"]  # a recording made before the trust gain existed
    assert recorded_configs(plain)[1].trust is None
