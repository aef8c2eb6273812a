"""The subcommands that came first: ship, run, serve, figure4, bench, replay, inspect, train.

Each ``_add_NAME`` declares its flags; each ``_cmd_NAME`` turns them into the frozen
config of the module that does the work."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from teleop.cli.args import (
    _LEARNER_FLAGS,
    MAX_RUN_TRIALS,
    _help,
    anneal_triple,
    corr_float,
    existing_file,
    finite_float,
    k_value,
    learner_file,
    nonneg_float,
    nonneg_int,
    out_dir,
    plural,
    port_int,
    positive_float,
    positive_int,
    record_target,
    run_trials_int,
    seed_int,
    sigma_triple,
    time_limit,
    unit_float,
)
from teleop.errors import ConfigError


def _add_ship(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ship", help="reproduce the ship-steering experiment (section 3.1, Figure 3)")
    p.add_argument("--runs", type=positive_int, default=10, help="independent runs per case (default 10)")
    p.add_argument("--trials", type=positive_int, default=1000, help="RL trials per run (default 1000)")
    p.add_argument("--seed", type=seed_int, default=0, help="master seed (default 0)")
    from teleop.learner import LearnerConfig
    from teleop.tasks.ship import CASES, SHIP_LEARNER

    p.add_argument("--cases", default="sac,two_phase,rl_alone,eq2",
                   help=f"comma-separated cases of {', '.join(CASES)} (default sac,two_phase,rl_alone,eq2)")
    p.add_argument("--out", type=out_dir, default="out/ship", help="output directory (default out/ship)")
    p.add_argument("--td-scale", type=nonneg_float, default=None,
                   help=_help(LearnerConfig, "td_scale", SHIP_LEARNER.td_scale) + "; 1 diverges")
    p.set_defaults(func=_cmd_ship)


def _cmd_ship(args: argparse.Namespace) -> int:
    from teleop.tasks import ship, ship_report

    return ship_report.main(cases=ship.parse_cases(args.cases), runs=args.runs, trials=args.trials, seed=args.seed,
                            out=args.out, td_scale=args.td_scale)


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a headless peg-insertion session")
    p.add_argument("--supervisor", default=None, help="scripted (default), intermittent, none, or replay:FILE")
    p.add_argument("--slot", default=None, choices=["upper", "middle", "lower", "random"],
                   help="target slot, hidden from the actor (default upper; with replay:FILE the recorded one)")
    p.add_argument("--trials", type=run_trials_int, default=None,
                   help=f"trials to run, at most {MAX_RUN_TRIALS} (default 10; with replay:FILE the recorded ones)")
    p.add_argument("--k", type=k_value, default=None,
                   help="gain while the supervisor acts: auto (visitation histogram), trust (the histogram with a "
                        "floor of trust earned by successes, docs/scheduler.md) or a value in [0, 1]; "
                        "default trust with the scripted supervisor (auto with --paper or --supervisor none), "
                        "0 with --supervisor intermittent (it takes over when it steps in)")
    p.add_argument("--seed", type=seed_int, default=None, help="master seed (default 0; with replay:FILE the recorded one)")
    p.add_argument("--stochastic-k", action="store_true", default=None,
                   help="footnote 2: k is the probability of the actor's action (with exploration) instead "
                        "of a blend; the update uses the k drawn, 0 or 1")
    p.add_argument("--eval", action="store_true", help="actor alone: no supervisor, exploration or learning")
    p.add_argument("--eval-every", type=positive_int, default=None, metavar="N",
                   help="every N trials and after the last, run one trial of the actor alone "
                        "(as --eval would, on a copy) and report it: the autonomous actor's curve")
    p.add_argument("--load-learner", type=existing_file, default=None, metavar="F", help="start from a saved learner")
    p.add_argument("--save-learner", type=learner_file, default=None, metavar="F", help="save the learner at the end")
    p.add_argument("--record", type=record_target, default=None, metavar="FILE",
                   help="record the session to a new .mcap file (an existing folder: a session-YYYYmmdd-HHMMSS.mcap in it)")
    p.add_argument("--model", type=existing_file, default=None, metavar="XML", help="an MJCF scene other than the built-in one")
    from teleop.gain import HistogramConfig, StallConfig
    from teleop.headless import RUN_SETUP

    p.add_argument("--paper", action="store_true",
                   help="start from section 3's parameters as the browser uses them (lam 0.7, td-scale 0.05, "
                        "sigma 0.005,0.005,0.02, critic-init -150, no delta clip, no td-anneal, no stall cut, "
                        "--k auto with the scripted supervisor) and the scripted supervisor as it was before "
                        "docs/scheduler.md part 3 (easing the peg in, backing off along x only, putting a slipped peg back "
                        "blended), instead of the defaults below, the recipe with which the actor alone beats "
                        "its supervisor (with --k trust); the defaults shown below are the scripted "
                        "supervisor's, and the flags still apply")
    setup = RUN_SETUP
    _add_learner_flags(p, setup.learner)
    p.add_argument("--failure-cut", type=unit_float, default=None, metavar="F",
                   help=_help(HistogramConfig, "failure_cut", setup.histogram.failure_cut))
    p.add_argument("--stall-cut", type=unit_float, default=None, metavar="C",
                   help=_help(StallConfig, "cut", setup.stall.cut))
    p.add_argument("--out", type=out_dir, default="out/run", help="output directory (default out/run)")
    p.set_defaults(func=_cmd_run)


def _cmd_run(args: argparse.Namespace) -> int:
    from teleop import headless

    return headless.main(_run_flags(args))


def _run_flags(args: argparse.Namespace):
    """``teleop run``'s parsed flags as :class:`teleop.headless.RunFlags`."""
    from teleop import headless

    learner = {name: getattr(args, name) for name in _LEARNER_FLAGS if getattr(args, name, None) is not None}
    return headless.RunFlags(
        out=args.out, supervisor=args.supervisor, slot=args.slot, trials=args.trials, k=args.k, seed=args.seed,
        stochastic_k=args.stochastic_k, eval=args.eval, eval_every=args.eval_every, load_learner=args.load_learner,
        save_learner=args.save_learner, record=args.record, model=args.model, learner=learner,
        failure_cut=args.failure_cut, stall_cut=args.stall_cut, paper=args.paper)


def _add_learner_flags(p: argparse.ArgumentParser, defaults: object) -> None:
    """Flags for Figure 2's parameters, their help and defaults from ``LearnerConfig`` and ``defaults``."""
    from teleop.learner import LearnerConfig

    types = {"alpha": nonneg_float, "beta": nonneg_float, "gamma": unit_float, "lam": unit_float,
             "sigma": sigma_triple, "td_scale": nonneg_float, "critic_init": finite_float,
             "actor_delta_clip": nonneg_float, "explore_corr": corr_float, "td_anneal": anneal_triple}
    for name in _LEARNER_FLAGS:
        flag = "--" + name.replace("_", "-")
        default = getattr(defaults, name)
        if name == "rule":
            p.add_argument(flag, choices=["eq1", "eq2"], default=None, help=_help(LearnerConfig, name, default))
        else:
            metavar = {"sigma": "VX,VZ,GRIP", "td_anneal": "START,END,FACTOR"}.get(name)
            p.add_argument(flag, type=types[name], default=None, metavar=metavar,
                           help=_help(LearnerConfig, name, default))


def _add_serve(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="teleoperate the arm from a browser (viser)")
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default: loopback only)")
    p.add_argument("--port", type=port_int, default=8080, help="TCP port, 0..65535 (0 = any free port; default 8080)")
    p.add_argument("--slot", choices=["upper", "middle", "lower"], default="upper", help="initial target slot (default upper)")
    p.add_argument("--load-learner", type=existing_file, metavar="F", default=None, help="start from a saved learner (.npz)")
    p.add_argument("--seed", type=seed_int, default=0, help="master seed (default 0)")
    p.add_argument("--max-time", type=time_limit, default=60.0, metavar="S",
                   help="a trial's time limit in seconds, 5..600 (default 60; the panel changes it later)")
    p.add_argument("--record", type=record_target, metavar="DIR", default=None,
                   help="record the session from the start into DIR (created if missing; one "
                        "session-YYYYmmdd-HHMMSS.mcap, closed on Ctrl-C); also the UI record toggle's directory "
                        "(default: recordings)")
    p.add_argument("--learners", type=Path, metavar="DIR", default=None,
                   help="the folder the page saves learners into and loads them from, by name (default: learners)")
    p.add_argument("--token", default=None, metavar="TOKEN",
                   help="the operator link's secret, 16-128 of A-Z a-z 0-9 _ - (default: $TELEOP_TOKEN, else random); "
                        "the watch-only link's is derived from it")
    p.add_argument("--no-token", action="store_true",
                   help="no secret in the link: any page may steer (loopback only)")
    p.add_argument("--allow-host", action="append", metavar="NAME", default=None,
                   help="a host name besides localhost to answer to, e.g. a TLS proxy's public name (repeatable)")
    p.add_argument("--max-clients", type=positive_int, metavar="N", default=None,
                   help="browsers connected at once at most (default 16)")
    p.set_defaults(func=_cmd_serve)


def _cmd_serve(args: argparse.Namespace) -> int:
    from web import serving

    token = args.token
    if token is None and not args.no_token:
        token = os.environ.get("TELEOP_TOKEN") or None  # kept out of the process list
    return serving.serve(host=args.host, port=args.port, slot=args.slot, load_learner=args.load_learner, seed=args.seed,
                     record=args.record, max_time=args.max_time, learners=args.learners, token=token,
                     no_token=args.no_token, allow_hosts=tuple(args.allow_host or ()), max_clients=args.max_clients)


def _add_figure4(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("figure4", help="reproduce Figure 4 headless: a scripted hand drives the browser's mouse inbox")
    p.add_argument("--seed", type=seed_int, default=0, help="master seed (default 0)")
    p.add_argument("--training-trials", type=nonneg_int, default=21, metavar="N",
                   help="training trials on a seeded shuffle of the three slots (default 21)")
    p.add_argument("--demo-trials", type=nonneg_int, default=None, metavar="N",
                   help="of those, the first ones the hand demonstrates whole (default 12, or all if fewer)")
    p.add_argument("--scenario-trials", type=nonneg_int, default=10, metavar="N",
                   help="scenario trials: the actor alone, one brief correction (default 10)")
    p.add_argument("--max-time", type=time_limit, default=60.0, metavar="S",
                   help="a trial's time limit in seconds, 5..600 (default 60, as teleop serve)")
    p.add_argument("--out", type=out_dir, default="out/figure4", help="output directory (default out/figure4)")
    p.set_defaults(func=_cmd_figure4)


def _cmd_figure4(args: argparse.Namespace) -> int:
    from teleop import figure4  # MUJOCO_GL was set before the parser was built (_main)

    demo = min(12, args.training_trials) if args.demo_trials is None else args.demo_trials
    if demo > args.training_trials:
        args._parser.error(f"--demo-trials {demo} is more than --training-trials {args.training_trials}")
    config = figure4.Figure4Config(seed=args.seed, training_trials=args.training_trials, demo_trials=demo,
                                   scenario_trials=args.scenario_trials, max_time=args.max_time)
    return figure4.main(config, args.out)


def _add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks, each printing a ratio to a baseline from the same run")
    p.add_argument("which", choices=["ship", "peg", "web", "replay", "soak", "env", "sweep"], help="what to measure")
    p.add_argument("--minutes", type=positive_float, default=None, metavar="M",
                   help="soak: how long the served session runs (default 30)")
    p.set_defaults(func=_cmd_bench)


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.minutes is not None and args.which != "soak":
        raise ConfigError("--minutes applies to teleop bench soak only")
    if args.which in ("web", "soak"):  # the browser's benchmarks live with the browser app
        import importlib.util

        if importlib.util.find_spec("playwright") is None:
            raise ConfigError(f"bench {args.which} drives a real chromium through playwright, which is not installed: "
                              "pip install -e '.[test]' (and Debian's chromium: apt-get install chromium)")
        if args.which == "soak":
            from web.bench_soak import cli_main as soak

            return soak(args.minutes)
        from web.bench_web import bench_web

        return bench_web()
    from teleop import bench

    return bench.main(args.which)


def _add_replay(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="re-simulate a recording bit for bit (--verify) or play it in a browser (--serve)")
    p.add_argument("file", type=Path, help="a recorded session (.mcap)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--verify", action="store_true",
                      help="re-simulate and report the largest qpos deviation (default); exit 1 unless exactly 0")
    mode.add_argument("--serve", action="store_true", help="play the session back in the browser with a timeline")
    p.add_argument("--model", type=existing_file, default=None, metavar="XML",
                   help="the MJCF scene it was recorded with, if not the built-in one")
    p.add_argument("--jobs", type=positive_int, default=None, metavar="N",
                   help="processes for --verify (default: every core)")
    p.add_argument("--host", default=None, help="--serve: interface to bind (default: loopback only)")
    p.add_argument("--port", type=port_int, default=None, help="--serve: TCP port (default 8080; 0 = any free port)")
    p.set_defaults(func=_cmd_replay)


def _cmd_replay(args: argparse.Namespace) -> int:
    if not args.serve:
        given = [flag for flag, value in (("--host", args.host), ("--port", args.port)) if value is not None]
        if given:
            args._parser.error(f"{' and '.join(given)} only appl{'y' if len(given) > 1 else 'ies'} with --serve")
    elif args.jobs is not None:
        args._parser.error("--jobs only applies with --verify")
    args.host = "127.0.0.1" if args.host is None else args.host
    args.port = 8080 if args.port is None else args.port
    if args.serve:
        from web import playback

        return playback.serve(args.file, model_path=args.model, host=args.host, port=args.port)

    # Exit 0: complete file, re-simulated exactly. 1: a deviation, or a file cut off
    # (its recovered prefix is verified, but the recording is incomplete). 2: unusable.
    from teleop.verify import verify

    r = verify(args.file, args.model, jobs=args.jobs)
    where = "" if r.worst_step is None else f" at step {r.worst_step}"
    line = (
        f"{r.path}: {plural(r.steps, 'step')} in {plural(r.trials, 'trial')} re-simulated; max |qpos deviation| = "
        f"{r.max_deviation:.3g}{where} over {plural(r.compared, 'step')}; {r.speed:.0f}x real time "
        f"({r.sim_seconds:.1f} sim-s in {r.wall_seconds:.2f} s, {plural(r.jobs, 'process', 'processes')})"
    )
    if r.truncated and r.steps == 0:
        print(f"teleop: error: {r.path} was cut off (crash or partial copy) before its first flushed "
              "control step; nothing to re-simulate", file=sys.stderr)
        return 1
    if r.truncated:
        print(f"teleop: error: {line}, but the file was cut off (crash or partial copy): "
              "only its recovered prefix was verified", file=sys.stderr)
        return 1
    print(line)
    return 0 if r.exact else 1


def _add_inspect(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("inspect", help="summarise a recording: duration, trials, outcomes, supervisor share, metadata",
                       description="Summarise a recording. Exit 0; 1 if the file was cut off (the summary covers "
                                   "what it recovered); 2 if it is unusable.")
    p.add_argument("file", type=Path, help="a recorded session (.mcap)")
    p.add_argument("--model", type=existing_file, default=None, metavar="XML",
                   help="the MJCF scene it was recorded with, if not the built-in one")
    p.add_argument("--extract-model", type=Path, default=None, metavar="DIR",
                   help="write the MJCF files the recording holds to DIR (then replay with --model DIR/scene.xml)")
    p.set_defaults(func=_cmd_inspect)


def _cmd_inspect(args: argparse.Namespace) -> int:
    from teleop import replay

    if args.extract_model is not None:
        scene = replay.extract_model(args.file, args.extract_model)
        print(f"{args.file}: model written to {args.extract_model}; replay with --model {scene}")
        return 0
    text, truncated, model_error = replay.format_summary(args.file, args.model)
    print(text)
    if model_error is not None:  # summarised all the same: the user sees what it was recorded with
        print(f"teleop: error: {model_error}", file=sys.stderr)
        return 2
    if truncated:
        print(f"teleop: error: {args.file} was cut off (crash or partial copy); the summary covers "
              "everything up to its last flush", file=sys.stderr)
        return 1
    return 0


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="pass recorded sessions through a fresh learner and save it")
    p.add_argument("files", type=Path, nargs="+", metavar="FILE", help="recorded sessions (.mcap)")
    p.add_argument("--save-learner", type=learner_file, required=True, metavar="F", help="where to save the learner (.npz)")
    p.add_argument("--epochs", type=positive_int, default=1, help="passes over the recordings")
    p.add_argument("--seed", type=seed_int, default=None, help="seed of the fresh learner (default: the recording's)")
    p.add_argument("--model", type=existing_file, default=None, metavar="XML",
                   help="the MJCF scene they were recorded with, if not the built-in one")
    p.set_defaults(func=_cmd_train)


def _cmd_train(args: argparse.Namespace) -> int:

    from teleop.train import train

    r = train(args.files, args.save_learner, model_path=args.model, epochs=args.epochs, seed=args.seed)
    for name in r.cut_off:
        print(f"teleop train: warning: {name} was cut off (crash or partial copy); trained on it up to its last flush",
              file=sys.stderr)
    print(
        f"trained a fresh learner on {plural(r.recordings, 'recording')}: {plural(r.trials, 'trial')}, "
        f"{plural(r.transitions, 'update')} over {plural(r.epochs, 'epoch')}, "
        f"{100 * r.supervised_share:.0f}% supervised -> {args.save_learner}"
    )
    return 0
