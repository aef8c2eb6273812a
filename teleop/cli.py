"""The ``teleop`` command: serve, run, ship, replay, train, inspect, bench, figure4.

Argument parsing happens here and only here; each subcommand turns its flags
into the frozen config of the module that does the work. Errors a user can
cause are one line on stderr and exit status 2; Ctrl-C is 130; a closed stdout
pipe ends the command quietly with 141 (see docs/robustness.md).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
from pathlib import Path
from typing import Sequence

from teleop.errors import ConfigError, TeleopError

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line, not a usage block.

    A value such as ``-1e3`` or ``-1,0,0`` is a value, not an option: argparse's own
    test for negative numbers knows only ``-1`` and ``-1.5``.
    """

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("allow_abbrev", False)  # --trial is not --trials: a typo is an error, not a guess
        super().__init__(*args, **kwargs)
        # (private in argparse, but read at parse time in every version we support)
        self._negative_number_matcher = _NEGATIVE_VALUE

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        raise UsageError(self.prog, f"{message} (see '{self.prog} --help')")


class UsageError(ConfigError):
    """A command line that does not parse; printed as ``PROG: error: MESSAGE``."""

    def __init__(self, prog: str, message: str) -> None:
        super().__init__(message)
        self.prog = prog


_NEGATIVE_VALUE = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?(,.*)?$")
"""A token that starts with a minus and a number: ``-1``, ``-.5``, ``-1e3``, ``-1,0,0``."""


def plural(n: int, one: str, many: str | None = None) -> str:
    """``"1 trial"``, ``"3 trials"``."""
    return f"{n} {one if n == 1 else (many or one + 's')}"


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _int_in(text, 1, None, "a positive integer")


MAX_RUN_TRIALS = 1_000_000
"""Most trials one ``teleop run`` runs: results.json keeps every one (and at a few
tenths of a second each, a million trials is days of work)."""


def run_trials_int(text: str) -> int:
    """argparse type: a number of ``teleop run`` trials, 1..:data:`MAX_RUN_TRIALS`."""
    return _int_in(text, 1, MAX_RUN_TRIALS, f"a positive integer up to {MAX_RUN_TRIALS}")


def _int_in(text: str, lo: int, hi: int | None, what: str) -> int:
    """An integer in [lo, hi] (hi None: no upper bound), or ArgumentTypeError naming ``what``."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if value < lo or (hi is not None and value > hi):
        raise argparse.ArgumentTypeError(f"expected {what}, got {value}")
    return value


def time_limit(text: str) -> float:
    """argparse type: a trial's time limit, 5..600 s."""
    value = finite_float(text)
    if not 5.0 <= value <= 600.0:
        raise argparse.ArgumentTypeError(f"expected a time limit of 5..600 s, got {text}")
    return value


def seed_int(text: str) -> int:
    """argparse type: an integer >= 0 (a seed)."""
    return _int_in(text, 0, None, "an integer >= 0")


def port_int(text: str) -> int:
    """argparse type: a TCP port, 0..65535 (0: any free port)."""
    return _int_in(text, 0, 65535, "a port number 0..65535")


def _creatable(path: Path, text: str) -> None:
    """Raises ArgumentTypeError unless ``path`` could be created: its nearest existing
    ancestor is a writable directory. Creates nothing."""
    parent = path.absolute().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"cannot write to {text!r}: {str(parent)!r} is not a directory")
    _probe(parent, text)


def _probe(folder: Path, text: str) -> None:
    """Raises ArgumentTypeError unless a file can be created in ``folder`` (tried, then removed).

    A real attempt: permission bits say nothing for root, or for /proc.
    """
    try:
        fd, name = tempfile.mkstemp(prefix=".teleop-write-test-", dir=folder)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot write to {text!r}: {exc.strerror or exc}") from None


def out_dir(text: str) -> Path:
    """argparse type: a directory that exists and is writable, or can be created.

    Creates nothing (a command that fails later leaves no empty folder); the
    command creates it when it writes its results.
    """
    path = Path(text)
    if path.exists():
        if not path.is_dir():
            raise argparse.ArgumentTypeError(f"cannot write to {text!r}: it is a file, not a directory")
        _probe(path, text)
    else:
        _creatable(path, text)
    return path


def new_file(text: str) -> Path:
    """argparse type: a file that can be written (replaced if it exists), checked before any work."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a directory; give a file name")
    if path.exists():
        _probe(path.absolute().parent, text)  # it is replaced through a new file next to it
    else:
        _creatable(path, text)
    return path


def record_target(text: str) -> Path:
    """argparse type: a new recording file, or an existing folder to put one in."""
    if not text.strip():
        raise argparse.ArgumentTypeError("give a file name (or a folder) for the recording")
    return Path(text)


def learner_file(text: str) -> Path:
    """argparse type: where to save a learner: a new file, or an older learner it replaces
    (never a recording or any other file), checked before any work."""
    from teleop.npzfile import check_replaceable

    path = new_file(text)
    try:
        check_replaceable(path)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return path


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


def k_value(text: str) -> float | str:
    """argparse type: "auto" or a number in [0, 1]."""
    if text == "auto":
        return "auto"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'auto' or a number in [0, 1], got {text!r}") from None
    if not 0.0 <= value <= 1.0:  # also rejects NaN
        raise argparse.ArgumentTypeError(f"expected 'auto' or a number in [0, 1], got {text}")
    return value


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text}")
    return value


def nonneg_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    value = finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    value = finite_float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text}")
    return value


def unit_float(text: str) -> float:
    """argparse type: a number in [0, 1]."""
    value = finite_float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text}")
    return value


def sigma_triple(text: str) -> tuple[float, float, float]:
    """argparse type: three numbers >= 0 separated by commas (σ of vx, vz, grip)."""
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected three numbers VX,VZ,GRIP, got {text!r}")
    return tuple(nonneg_float(p.strip()) for p in parts)  # type: ignore[return-value]


def existing_file(text: str) -> Path:
    """argparse type: a path to an existing regular file (never a FIFO or a device, whose
    reading can block or never end)."""
    import stat

    from teleop.paths import file_kind

    path = Path(text)
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise argparse.ArgumentTypeError(f"no such file: {text}") from None
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot read {text!r}: {exc.strerror or exc}") from None
    if stat.S_ISDIR(mode):
        raise argparse.ArgumentTypeError(f"{text!r} is a directory, not a file")
    if not stat.S_ISREG(mode):
        raise argparse.ArgumentTypeError(f"{text!r} is {file_kind(mode)}; only a regular file is read")
    return path


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a headless peg-insertion session")
    p.add_argument("--supervisor", default=None, help="scripted (default), intermittent, none, or replay:FILE")
    p.add_argument("--slot", default=None, choices=["upper", "middle", "lower", "random"],
                   help="target slot, hidden from the actor (default upper; with replay:FILE the recorded one)")
    p.add_argument("--trials", type=run_trials_int, default=None,
                   help=f"trials to run, at most {MAX_RUN_TRIALS} (default 10; with replay:FILE the recorded ones)")
    p.add_argument("--k", type=k_value, default=None,
                   help="gain while the supervisor acts: auto (visitation histogram) or a value in [0, 1]; "
                        "default auto, but 0 with --supervisor intermittent (it takes over when it steps in)")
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
    from teleop.tasks.peg import PEG_LEARNER, PegSetup

    _add_learner_flags(p, PEG_LEARNER)
    setup = PegSetup()
    p.add_argument("--failure-cut", type=unit_float, default=None, metavar="F",
                   help=_help(HistogramConfig, "failure_cut", setup.histogram.failure_cut))
    p.add_argument("--stall-cut", type=unit_float, default=None, metavar="C",
                   help=_help(StallConfig, "cut", setup.stall.cut))
    p.add_argument("--out", type=out_dir, default="out/run", help="output directory (default out/run)")
    p.set_defaults(func=_cmd_run)


def _cmd_run(args: argparse.Namespace) -> int:
    from teleop import headless

    learner = {name: getattr(args, name) for name in _LEARNER_FLAGS if getattr(args, name, None) is not None}
    return headless.main(headless.RunFlags(
        out=args.out, supervisor=args.supervisor, slot=args.slot, trials=args.trials, k=args.k, seed=args.seed,
        stochastic_k=args.stochastic_k, eval=args.eval, eval_every=args.eval_every, load_learner=args.load_learner,
        save_learner=args.save_learner, record=args.record, model=args.model, learner=learner,
        failure_cut=args.failure_cut, stall_cut=args.stall_cut))


_LEARNER_FLAGS = ("alpha", "beta", "gamma", "lam", "sigma", "td_scale", "rule", "critic_init", "actor_delta_clip")
"""The ``LearnerConfig`` fields ``teleop run`` takes as flags (``--td-scale`` for ``td_scale``)."""


def field_docs(cls: type) -> dict[str, str]:
    """The first line of each field's docstring in a dataclass's source (attribute docstrings)."""
    import ast
    import inspect

    try:
        tree = ast.parse(inspect.getsource(cls))
    except (OSError, TypeError, SyntaxError):
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    out: dict[str, str] = {}
    for a, b in zip(body, body[1:]):
        if (isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and isinstance(b, ast.Expr)
                and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)):
            out[a.target.id] = b.value.value.strip().split("\n")[0].rstrip(".")
    return out


def _help(cls: type, name: str, default: object) -> str:
    """A flag's help: the field's docstring and the default in force."""
    if isinstance(default, tuple):
        default = ",".join(f"{v:g}" for v in default)
    return f"{field_docs(cls).get(name, name)} (default {default})".replace("%", "%%")


def _add_learner_flags(p: argparse.ArgumentParser, defaults: object) -> None:
    """Flags for Figure 2's parameters, their help and defaults from ``LearnerConfig`` and ``defaults``."""
    from teleop.learner import LearnerConfig

    types = {"alpha": nonneg_float, "beta": nonneg_float, "gamma": unit_float, "lam": unit_float,
             "sigma": sigma_triple, "td_scale": nonneg_float, "critic_init": finite_float,
             "actor_delta_clip": nonneg_float}
    for name in _LEARNER_FLAGS:
        flag = "--" + name.replace("_", "-")
        default = getattr(defaults, name)
        if name == "rule":
            p.add_argument(flag, choices=["eq1", "eq2"], default=None, help=_help(LearnerConfig, name, default))
        else:
            p.add_argument(flag, type=types[name], default=None, metavar="VX,VZ,GRIP" if name == "sigma" else None,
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


def nonneg_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    return _int_in(text, 0, None, "an integer >= 0")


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
    p.add_argument("which", choices=["ship", "peg", "web", "replay", "soak"], help="what to measure")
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


def build_parser() -> argparse.ArgumentParser:
    """The full ``teleop`` parser."""
    parser = _Parser(prog="teleop", description="A MuJoCo teleoperation simulator with a supervised actor-critic learner.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_ship(sub)
    _add_run(sub)
    _add_serve(sub)
    _add_bench(sub)
    _add_replay(sub)
    _add_inspect(sub)
    _add_train(sub)
    _add_figure4(sub)
    for sub_parser in sub.choices.values():  # so that errors found after parsing name their command
        sub_parser.set_defaults(_parser=sub_parser)
    return parser


EXIT_PIPE_CLOSED = 141
"""Exit status when the reader of stdout went away (``teleop inspect F | head -1``):
128 + SIGPIPE, what a shell reports for any tool that a closed pipe ends."""


def _pipe_closed() -> bool:
    """Whether stdout or stderr is a pipe whose reader has gone (poll says POLLERR)."""
    import select

    for stream in (sys.stdout, sys.stderr):
        try:
            poller = select.poll()
            poller.register(stream.fileno(), select.POLLOUT)
            if any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poller.poll(0)):
                return True
        except (AttributeError, ValueError, OSError):
            continue
    return False


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``teleop`` console script."""
    try:
        code = _main(argv)
        sys.stdout.flush()  # a closed pipe shows here, not as an error at the interpreter's exit
        return code
    except BrokenPipeError:
        if not _pipe_closed():
            raise  # a socket's, say: a bug, with its traceback
        # The reader went away: nothing more can be said. Point both streams at
        # /dev/null so the interpreter's own flush at exit is quiet too.
        devnull = os.open(os.devnull, os.O_WRONLY)
        for stream in (sys.stdout, sys.stderr):
            try:
                os.dup2(devnull, stream.fileno())
            except (AttributeError, ValueError, OSError):
                pass
        return EXIT_PIPE_CLOSED


def _main(argv: Sequence[str] | None) -> int:
    words = list(sys.argv[1:] if argv is None else argv)
    if words[:1] == ["figure4"]:
        # MuJoCo picks its OpenGL backend when first imported, and building the
        # parser imports it: offscreen rendering, without a display, must be chosen now.
        os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        parser = build_parser()
        args, extra = parser.parse_known_args(argv)
        if extra:  # named by the subcommand's parser, which knows its own flags
            getattr(args, "_parser", parser).error(f"unrecognized arguments: {' '.join(extra)}")
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"{exc.prog}: error: {exc}", file=sys.stderr)
        return 2
    except TeleopError as exc:
        print(f"teleop: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("teleop: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
