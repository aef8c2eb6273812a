"""Headless sessions: ``teleop run``.

Drives a session on the peg task trial by trial with a progress bar, then
writes ``results.json`` and ``learning.png`` (and the learner) as one set.
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from teleop import progress
from teleop.errors import ConfigError, RecordingError
from teleop.gain import StallConfig, StallCut, TrustConfig
from teleop.paths import signals_deferred, write_files
from teleop.recording.session import recording_of, start_recording, stop_recording
from teleop.session import Session, SessionConfig, TrialResult
from teleop.supervisors.scripted import PAPER_SCRIPTED, ScriptedConfig
from teleop.tasks.peg import PEG_LEARNER, SLOTS, PegSetup, peg_session, recorded_configs

__all__ = [
    "HIDDEN_SETUP",
    "RUN_SETUP",
    "RunConfig",
    "RunFlags",
    "check_flags",
    "main",
    "make_supervisor",
    "run",
    "supervisor_times",
    "write_json",
    "plot_learning",
]

SUPERVISORS = ("scripted", "intermittent", "replay:FILE", "none")
"""Valid values of ``--supervisor``."""

RUN_SETUP = PegSetup(
    learner=replace(PEG_LEARNER, lam=1.0, td_scale=0.75, td_anneal=(200.0, 300.0, 0.4), sigma=(0.0075, 0.0075, 0.02),
                    actor_delta_clip=5.0),
    stall=StallConfig(cut=1.0),
)
"""``teleop run``'s defaults with the scripted supervisor: the recipe with which the actor alone
beats it (docs/peg.md, docs/scheduler.md; ``td_scale`` 0.75 falling to 0.3 over trials 200-300,
not peg.md's constant 0.5: the scripted supervisor no longer breaks a faster actor,
:class:`teleop.supervisors.ScriptedConfig`, and the smaller late step keeps it from collapsing);
``--paper``, ``--supervisor none`` and the browser
start from :class:`PegSetup`, section 3's parameters, the intermittent supervisor from
:data:`HIDDEN_SETUP`."""

HIDDEN_SETUP = PegSetup()
"""``teleop run --supervisor intermittent``'s defaults: section 3's parameters. A critic start
near minus this supervisor's trial length (-250) lowered its share with the supervisor as it was
(29.7 to 27.7 % over 20 seeds) but not with the scripted supervisor's later changes, with which
section 3's give 27.2 % against -250's 28.1 % (docs/scheduler.md)."""


@dataclass(frozen=True)
class RunConfig:
    """A headless run: which supervisor, how many trials, what to load and save."""

    session: SessionConfig
    """The session's parameters."""
    setup: PegSetup = PegSetup()
    """How the learner and the gain are built."""
    supervisor: str = "scripted"
    """scripted, intermittent, replay:FILE, or none (actor alone)."""
    trials: int = 10
    """Trials to run."""
    eval: bool = False
    """Actor alone: no supervisor, no exploration, no learning."""
    load_learner: Path | None = None
    """Start from this saved learner (.npz)."""
    save_learner: Path | None = None
    """Save the learner here at the end."""
    record: Path | None = None
    """Record the session to this .mcap file."""
    model_path: Path | None = None
    """An MJCF scene other than the built-in one."""
    eval_every: int = 0
    """Every this many trials and after the last, one trial of the actor alone on a copy of
    the learner (as ``eval`` runs it); 0 = never."""
    scripted: ScriptedConfig = ScriptedConfig()
    """The scripted supervisor's parameters (also inside the intermittent one)."""


@dataclass(frozen=True)
class Evaluation:
    """One trial of the actor alone during a run (``RunConfig.eval_every``)."""

    after_trial: int
    """Training trials completed before it."""
    result: TrialResult
    """The evaluation trial (its own session, trial 1)."""


def _replay_file(name: str) -> str | None:
    """The FILE of a ``replay:FILE`` supervisor name ('' if empty), else None."""
    return name[len("replay:"):] if name.startswith("replay:") else None


def check_supervisor_name(name: str) -> str:
    """Returns ``name`` if it names a supervisor, else a ConfigError listing the valid ones."""
    if name in ("scripted", "intermittent", "none"):
        return name
    if _replay_file(name) is not None:
        if not _replay_file(name):
            raise ConfigError("--supervisor replay:FILE needs a file, e.g. replay:session.mcap")
        return name
    raise ConfigError(f"unknown supervisor {name!r}; valid: {', '.join(SUPERVISORS)}")


def make_supervisor(name: str, session: Session, scripted: ScriptedConfig = ScriptedConfig()):
    """Build the supervisor named on the command line for ``session``'s task."""
    from teleop import supervisors

    check_supervisor_name(name)
    if name == "none":
        return None
    path = _replay_file(name)
    if path is not None:
        from teleop.replay import replayed_supervisor

        return replayed_supervisor(path)
    script = supervisors.ScriptedSupervisor(session.task.geometry, session.task.sim.config, scripted)
    if name == "scripted":
        return script
    return supervisors.IntermittentSupervisor(script)


def _alone(config: SessionConfig) -> SessionConfig:
    """``config`` for the actor alone (``--eval``): no learning, no exploration, k = 1."""
    return replace(config, learning=False, exploration=False, k=1.0)


def _build_session(cfg: RunConfig) -> Session:
    from teleop.learner import SupervisedActorCritic

    session_config = cfg.session
    if cfg.eval:
        session_config = _alone(session_config)
    learner = None
    if cfg.load_learner is not None:
        if not Path(cfg.load_learner).is_file():
            raise ConfigError(f"--load-learner: no such file: {cfg.load_learner}")
        learner = SupervisedActorCritic.load(cfg.load_learner)
    # Headless: nobody draws, so the model leaves out what only draws (the same physics).
    session = peg_session(session_config, cfg.setup, learner=learner, model_path=cfg.model_path, visual=False)
    if cfg.load_learner is not None:
        session.load_gain(cfg.load_learner)  # where the saved session had handed over control
    if not cfg.eval:
        session.set_supervisor(make_supervisor(cfg.supervisor, session, cfg.scripted))
    return session


def evaluate(session: Session, cfg: RunConfig, after_trial: int) -> Evaluation:
    """One trial of the actor alone, as ``teleop run --eval`` runs it, on a copy of the learner.

    The evaluation session has the run's parameters and seed, with learning,
    exploration and the supervisor off and k = 1; the training session is untouched.
    """
    import copy

    alone = peg_session(_alone(cfg.session), cfg.setup, learner=copy.deepcopy(session.learner),
                        model_path=cfg.model_path, visual=False)
    return Evaluation(after_trial, alone.run_trial())


def run(cfg: RunConfig, *, progress: bool = True, on_trial: Callable[[TrialResult], None] | None = None,
        evaluations: list[Evaluation] | None = None, recording_faults: list[str] | None = None,
        save: bool = True, recorded: list[Path] | None = None) -> tuple[Session, list[TrialResult]]:
    """Run ``cfg.trials`` trials headless; returns the session and its trial results.

    With ``cfg.eval_every`` > 0 the actor alone is evaluated every that many trials
    and after the last; the evaluations are appended to ``evaluations``.

    A recording that fails (a full disk) does not stop the run: one line on stderr
    as soon as it is seen (after the trial in which it failed), and the run goes
    on unrecorded. Its message is appended to ``recording_faults`` if given; else
    the RecordingError is raised at the end, after the learner is saved.

    Args:
        save: Save the learner to ``cfg.save_learner`` at the end (False: the caller
            writes it, with its other results, as one set).
        recorded: The recording's file is appended to it once closed.
    """
    from tqdm import tqdm

    from teleop.npzfile import check_replaceable

    if cfg.save_learner is not None:  # before any work: a refusal after the run would lose the learner
        check_replaceable(cfg.save_learner)
        if cfg.record is not None and Path(cfg.record).absolute() == Path(cfg.save_learner).absolute():
            raise ConfigError(f"the recording and the saved learner name the same file {str(cfg.record)!r}")
    session = _build_session(cfg)
    # numba compiles the learner's kernels at their first call: a Ctrl-C raised inside
    # its compiler is swallowed (the run went on), so they are compiled here, on a
    # copy, with the signal held back until the compiler is done.
    with signals_deferred():
        session.warm_up()
    faults: list[str] = []

    def check_recording(bar: Any) -> None:
        rec = recording_of(session)
        if rec is not None and rec.recorder.error is not None and not faults:
            faults.append(f"recording {str(rec.path)!r} failed: {rec.recorder.error}")
            bar.write(f"teleop run: error: {faults[0]}; the run goes on unrecorded", file=sys.stderr)

    if cfg.record is not None:
        # Built after the session exists, between trials: the first trial is recorded
        # whole (metadata, MJCF, learner snapshot, initial state; see teleop.recording).
        start_recording(session, cfg.record)
    try:
        bar = tqdm(total=cfg.trials, unit="trial", disable=not progress, dynamic_ncols=True, leave=True)
        results: list[TrialResult] = []
        try:
            for _ in range(cfg.trials):
                result = session.run_trial()
                check_recording(bar)
                results.append(result)
                if on_trial is not None:
                    on_trial(result)
                ok = sum(r.outcome == "success" for r in results)
                text = f"{result.outcome} {result.time_s:.1f}s  ok {ok}/{len(results)}"
                n = len(results)
                if cfg.eval_every > 0 and not cfg.eval and (n % cfg.eval_every == 0 or n == cfg.trials):
                    e = evaluate(session, cfg, n)
                    if evaluations is not None:
                        evaluations.append(e)
                    text += f"  alone {e.result.outcome} {e.result.time_s:.1f}s"
                bar.set_postfix_str(text, refresh=False)  # drawn by update(): counter and text agree
                bar.update(1)
        finally:
            bar.close()
    finally:
        if cfg.record is not None:
            try:
                path = stop_recording(session)
                if recorded is not None and path is not None:
                    recorded.append(path)
            except RecordingError as exc:  # the learner and the results are still saved
                if not faults:
                    faults.append(str(exc))
    if cfg.save_learner is not None and save:
        session.save_learner(cfg.save_learner)
    if faults and recording_faults is None:
        raise RecordingError(faults[0])
    if recording_faults is not None:
        recording_faults.extend(faults)
    return session, results


def supervisor_times(model_path: Path | None = None, seed: int = 0,
                     scripted: ScriptedConfig = ScriptedConfig()) -> dict[str, float]:
    """The scripted supervisor's own time to insert for each slot (k = 0, no learning) [s]."""
    times: dict[str, float] = {}
    for slot in SLOTS:
        cfg = RunConfig(
            session=SessionConfig(slot=slot, k=0.0, learning=False, exploration=False, seed=seed),
            supervisor="scripted", trials=1, model_path=model_path, scripted=scripted,
        )
        _, results = run(cfg, progress=False)
        r = results[0]
        times[slot] = r.time_s if r.outcome == "success" else float("nan")
    return times


def write_json(path: Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` as JSON (NumPy numbers as numbers, no NaN); through
    :func:`teleop.paths.write_together` for a file that must never be half-written."""
    with open(path, "w") as f:
        json.dump(payload, f, indent=1, allow_nan=False, default=_json_default)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _finite_or_none(x: float) -> float | None:
    return x if np.isfinite(x) else None


def plot_learning(results: list[TrialResult], supervisor_time: dict[str, float], path: Path, title: str,
                  evaluations: list[Evaluation] = ()) -> None:
    """learning.png: time to insert (and the actor alone's, if evaluated) and supervisor share against trial."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trials = np.array([r.trial for r in results])
    times = np.array([r.time_s if r.outcome == "success" else np.nan for r in results])
    fails = np.array([r.outcome != "success" for r in results])
    share = np.array([r.supervisor_active_share for r in results])
    k1 = np.array([r.k1_share for r in results])
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True, constrained_layout=True)
    ax0.plot(trials, times, ".-", lw=1, ms=3, label="time to insert")
    top = np.nanmax(times) if np.isfinite(times).any() else 1.0  # where failures are marked
    if fails.any():
        ax0.plot(trials[fails], np.full(fails.sum(), top * 1.05), "x", color="C3", label="failed trial")
    if evaluations:
        ev_t = np.array([e.after_trial for e in evaluations])
        ev_ok = np.array([e.result.outcome == "success" for e in evaluations])
        ev_time = np.array([e.result.time_s for e in evaluations])
        ax0.plot(ev_t[ev_ok], ev_time[ev_ok], "o-", color="k", ms=4, lw=1.2, label="actor alone (evaluation)")
        if (~ev_ok).any():
            ax0.plot(ev_t[~ev_ok], np.full((~ev_ok).sum(), top * 1.08), "v", color="k",
                     label="actor alone failed")
    slots = sorted({r.slot for r in results})
    for i, slot in enumerate(slots):
        if np.isfinite(supervisor_time.get(slot, np.nan)):
            ax0.axhline(supervisor_time[slot], ls="--", lw=1, color=f"C{i + 1}",
                        label=f"scripted supervisor, {slot} slot")
            if evaluations:
                ax0.axhline(0.85 * supervisor_time[slot], ls=":", lw=1, color=f"C{i + 1}",
                            label=f"0.85 × supervisor, {slot} slot")
    ax0.set_ylabel("time to insert [s]")
    ax0.legend(fontsize=8, loc="upper right")
    ax0.set_title(title, fontsize=10)
    ax1.plot(trials, share, ".-", lw=1, ms=3, label="supervisor active")
    ax1.plot(trials, k1, ".-", lw=1, ms=3, label="steps at k = 1")
    ax1.set_ylim(-0.03, 1.03)
    ax1.set_ylabel("share of steps")
    ax1.set_xlabel("trial")
    ax1.legend(fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)


@dataclass(frozen=True)
class RunFlags:
    """``teleop run``'s flags as given (None: not given), parsed by :mod:`teleop.cli`."""

    out: Path
    supervisor: str | None = None
    slot: str | None = None
    trials: int | None = None
    k: float | str | None = None
    seed: int | None = None
    stochastic_k: bool | None = None
    eval: bool = False
    eval_every: int | None = None
    load_learner: Path | None = None
    save_learner: Path | None = None
    record: Path | None = None
    model: Path | None = None
    learner: dict[str, Any] | None = None
    """Figure 2's parameters given (``LearnerConfig`` fields)."""
    failure_cut: float | None = None
    stall_cut: float | None = None
    paper: bool = False
    """Start from section 3's parameters (:class:`PegSetup`) and, with the scripted supervisor,
    the paper's histogram instead of :data:`RUN_SETUP` and the trust gain (with the intermittent
    one, instead of :data:`HIDDEN_SETUP`)."""


def _recorded_config(flags: RunFlags) -> tuple[dict[str, Any], PegSetup | None, Any]:
    """With ``--supervisor replay:FILE``: the recorded session's parameters (its first
    trial's slot as ``slot``) and setup, for whatever the command line leaves out, and the
    :class:`teleop.replay.RecordedStart`; else ``({}, None, None)``."""
    path = _replay_file(flags.supervisor or "")
    if flags.eval or not path:
        return {}, None, None
    from teleop.replay import recorded_start

    start = recorded_start(path, flags.model)
    try:
        base, setup = recorded_configs(start.parameters)
    except (KeyError, TypeError, ValueError, ConfigError) as exc:
        raise RecordingError(f"{path!r} has unusable session parameters: {exc}") from None
    if start.slot is not None:
        base["slot"] = start.slot
    return base, setup, start


def check_flags(flags: RunFlags) -> None:
    """The refusals the flags alone show (a ConfigError naming the flag), before any work;
    ``teleop sweep`` checks each cell with it before it starts one."""
    if flags.eval:
        # The actor alone: no supervisor, no exploration, no learning. A flag for any of
        # them would be ignored without a word, so it is refused.
        moot = [f"--{name.replace('_', '-')}" for name in ("supervisor", "k", "eval_every", "failure_cut",
                                                            "stall_cut", "stochastic_k")
                if getattr(flags, name, None) is not None]
        moot += ["--paper"] if flags.paper else []
        moot += [f"--{name.replace('_', '-')}" for name in (flags.learner or {})]
        if moot:
            raise ConfigError(f"{moot[0]} does not apply with --eval (the actor alone: no supervisor, "
                              "exploration or learning)")
    elif flags.supervisor is not None:
        check_supervisor_name(flags.supervisor)
    if flags.load_learner is not None and flags.learner:
        own = next(iter(flags.learner))
        raise ConfigError(f"--{own.replace('_', '-')} does not apply with --load-learner: a saved learner "
                          "keeps the parameters it was trained with")


def main(flags: RunFlags) -> int:
    """``teleop run``: the flags in, results.json and learning.png out."""
    from teleop.cli import plural

    args = flags
    check_flags(args)
    if args.eval:
        if args.load_learner is None:
            print("teleop run: --eval without --load-learner evaluates a fresh actor, which has learnt nothing "
                  "(it will not insert the peg)", file=sys.stderr)
    if args.supervisor is None:
        args = replace(args, supervisor="scripted")
    recorded, recorded_setup, start = _recorded_config(args)
    trials = args.trials
    if start is not None:
        file = _replay_file(args.supervisor)
        n = len(start.slots)
        if trials is None:
            trials = max(n, 1)  # what the recording holds
        elif trials > n:
            extra = f"trial {trials} runs" if trials == n + 1 else f"trials {n + 1}-{trials} run"
            print(f"teleop run: {file} holds {plural(n, 'trial')}; {extra} without a supervisor",
                  file=sys.stderr)
        if not start.same_model:
            where = "the built-in scene" if args.model is None else repr(str(args.model))
            print(f"teleop run: {file} was recorded with another model than {where}; its supervisor's "
                  "actions are replayed on this one as they were, so the outcomes may differ", file=sys.stderr)
    elif trials is None:
        trials = 10
    k: float | str = args.k
    if k is None:
        # An intervention is a takeover (section 2: the supervisor "can set k = 0 whenever
        # it loses confidence"); a blend at the histogram's k would not correct anything.
        # With the scripted supervisor the trust gain, else (and with --paper) the paper's histogram.
        k = recorded.get("k", 0.0 if args.supervisor == "intermittent" else
                         ("trust" if not args.paper and args.supervisor == "scripted" else "auto"))
    learner_overrides = dict(args.learner or {})
    # The recipe is for learning from the scripted supervisor's whole demonstrations; with an
    # intermittent one it learnt worse (docs/scheduler.md), so that one gets section 3's with a
    # critic start fitted to its trials, and "none" keeps section 3's.
    if recorded_setup is not None:
        setup = recorded_setup
    elif args.paper or args.supervisor not in ("scripted", "intermittent"):
        setup = PegSetup()
    else:
        setup = RUN_SETUP if args.supervisor == "scripted" else HIDDEN_SETUP
    setup = replace(setup, learner=replace(setup.learner, **learner_overrides))
    if args.failure_cut is not None:
        setup = replace(setup, histogram=replace(setup.histogram, failure_cut=args.failure_cut))
    if args.stall_cut is not None:
        setup = replace(setup, stall=replace(setup.stall, cut=args.stall_cut))
    if k == "trust":
        # The session's "auto" k comes from the gain the setup builds: here the trust gain.
        k = "auto"
        setup = replace(setup, trust=setup.trust or TrustConfig())
    given = {name: getattr(args, name) for name in ("slot", "seed", "stochastic_k")
             if getattr(args, name, None) is not None}
    if recorded:
        taken = [f"{name} {recorded[name]}" for name in ("slot", "seed") if name in recorded and name not in given]
        if start is not None and len(set(start.slots)) > 1 and "slot" not in given:
            taken[0] = f"slots {', '.join(start.slots[:trials])}"  # the replayed supervisor sets each trial's slot
        print(f"teleop run: {', '.join(taken + ['the other session parameters'])}"
              f" as recorded in {_replay_file(args.supervisor)}", file=sys.stderr)
    config = {"slot": "upper", "seed": 0, **recorded, **given, "k": k}
    if setup.trust is not None and args.supervisor == "intermittent":
        # The human keeps control: an intervention takes over whatever trust the actor has earned.
        config["supervisor_min_weight"] = 1.0
    session_config = SessionConfig(**config)
    seed = session_config.seed
    cfg = RunConfig(
        session=session_config,
        setup=setup,
        supervisor=args.supervisor,
        trials=trials,
        eval=args.eval,
        eval_every=args.eval_every or 0,
        load_learner=args.load_learner,
        save_learner=args.save_learner,
        record=args.record,
        model_path=args.model,
        scripted=PAPER_SCRIPTED if args.paper else ScriptedConfig(),
    )
    if not cfg.eval:
        check_supervisor_name(cfg.supervisor)  # before any work
    evaluations: list[Evaluation] = []
    faults: list[str] = []
    recorded: list[Path] = []
    done: list[int] = []

    def trial_done(_result: TrialResult) -> None:
        done.append(1)
        progress.report(len(done), cfg.trials)

    session, results = run(cfg, on_trial=trial_done, evaluations=evaluations, recording_faults=faults, save=False,
                           recorded=recorded)
    times = supervisor_times(args.model, seed=seed, scripted=cfg.scripted)
    out: Path = args.out
    payload = {
        "command": "run",
        "supervisor": "none (eval: actor alone)" if cfg.eval else cfg.supervisor,
        "eval": cfg.eval,
        "trials": [
            {
                "trial": r.trial, "slot": r.slot, "outcome": r.outcome, "time_s": r.time_s,
                "steps": r.steps, "mean_k": r.mean_k,
                "supervisor_active_share": r.supervisor_active_share,
                "k1_share": r.k1_share, "return": r.return_,
            }
            for r in results
        ],
        "summary": {**_summary(results),
                    "stall_cuts": sum(o.cuts for o in session.observers if isinstance(o, StallCut))},
        "evaluations": [
            {
                "after_trial": e.after_trial, "slot": e.result.slot, "outcome": e.result.outcome,
                "time_s": e.result.time_s,
                "ratio_to_supervisor": (e.result.time_s / times[e.result.slot]
                                        if e.result.outcome == "success" and np.isfinite(times.get(e.result.slot, np.nan))
                                        else None),
            }
            for e in evaluations
        ],
        "supervisor_time_s": {s: _finite_or_none(t) for s, t in times.items()},
        "parameters": {**session.parameters(), "scripted_supervisor": asdict(cfg.scripted)},
        "run": {
            "load_learner": cfg.load_learner, "save_learner": cfg.save_learner,
            "record": cfg.record, "model": cfg.model_path,
            "recording_error": faults[0] if faults else None,
        },
    }
    title = f"teleop run: {payload['supervisor']} supervisor, slot {cfg.session.slot}, seed {cfg.session.seed}"
    # One set: the learner, the figure, then results.json, which names the others; an
    # interrupt anywhere leaves all three old or all three new (teleop.paths.write_files).
    writers: dict[Path, Callable[[Path], None]] = {}
    if cfg.save_learner is not None:
        writers[Path(cfg.save_learner)] = session.save_learner
    writers[out / "learning.png"] = lambda p: plot_learning(results, times, p, title, evaluations)
    writers[out / "results.json"] = lambda p: write_json(p, payload)
    try:
        write_files(writers)
    except OSError as exc:
        raise ConfigError(f"cannot write the results to {str(exc.filename or out)!r}: {exc.strerror or exc}") from None
    s = payload["summary"]
    mean_time = "n/a" if s["mean_success_time_s"] is None else f"{s['mean_success_time_s']:.2f} s"
    print(
        f"{plural(s['trials'], 'trial')}: {s['successes']} succeeded ({100 * s['success_rate']:.0f}%), "
        f"mean time to insert {mean_time}, "
        f"supervisor active {100 * s['mean_supervisor_share']:.0f}% of steps, "
        f"actor in full control (k = 1) {100 * s['mean_k1_share']:.0f}%  -> {out / 'results.json'}"
    )
    if faults:
        # Exit 1: the work is saved, the recording is not whole (it holds what was written before).
        print(f"teleop: error: {faults[0]}; results.json{' and the learner' if cfg.save_learner else ''} "
              "were written all the same", file=sys.stderr)
        return 1
    if recorded:
        print(f"recording -> {recorded[0]}")
    if evaluations:
        last = payload["evaluations"][-1]
        ratio = "" if last["ratio_to_supervisor"] is None else f" = {last['ratio_to_supervisor']:.2f} of the supervisor's"
        print(f"actor alone after trial {last['after_trial']}: {last['outcome']} in {last['time_s']:.2f} s{ratio}")
    return 0


def _summary(results: list[TrialResult]) -> dict[str, Any]:
    ok = [r for r in results if r.outcome == "success"]
    outcomes: dict[str, int] = {}
    for r in results:
        outcomes[r.outcome] = outcomes.get(r.outcome, 0) + 1
    return {
        "trials": len(results),
        "successes": len(ok),
        "success_rate": len(ok) / max(len(results), 1),
        "outcomes": outcomes,
        "mean_success_time_s": float(np.mean([r.time_s for r in ok])) if ok else None,
        "mean_supervisor_share": float(np.mean([r.supervisor_active_share for r in results])) if results else 0.0,
        "mean_k1_share": float(np.mean([r.k1_share for r in results])) if results else 0.0,
    }
