"""The ``teleop`` command: serve, run, ship, replay, train, inspect, bench, figure4.

Argument parsing happens here and only here; each subcommand turns its flags
into the frozen config of the module that does the work. Errors a user can
cause are one line on stderr and exit status 2.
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


def _int_in(text: str, lo: int, hi: int | None, what: str) -> int:
    """An integer in [lo, hi] (hi None: no upper bound), or ArgumentTypeError naming ``what``."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if value < lo or (hi is not None and value > hi):
        raise argparse.ArgumentTypeError(f"expected {what}, got {value}")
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
    from teleop.learner import check_replaceable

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
    p.add_argument("--cases", default="sac,two_phase,rl_alone,eq2", help="comma-separated cases (default: all four, sac,two_phase,rl_alone,eq2)")
    p.add_argument("--out", type=out_dir, default="out/ship", help="output directory (default out/ship)")
    p.add_argument(
        "--td-scale",
        type=float,
        default=None,
        help="footnote 3's scale on the TD error in the actor update (default 0.04 = 1/25; 1 diverges)",
    )
    p.set_defaults(func=_cmd_ship)


def _cmd_ship(args: argparse.Namespace) -> int:
    from teleop.tasks import ship

    return ship.cli_main(args)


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
    """argparse type: a path to an existing file."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a directory, not a file")
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"no such file: {text}")
    return path


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a headless peg-insertion session")
    p.add_argument("--supervisor", default=None, help="scripted (default), intermittent, none, or replay:FILE")
    p.add_argument("--slot", default=None, choices=["upper", "middle", "lower", "random"],
                   help="target slot, hidden from the actor (default upper; with replay:FILE the recorded one)")
    p.add_argument("--trials", type=positive_int, default=None,
                   help="trials to run (default 10; with replay:FILE the recorded ones)")
    p.add_argument("--k", type=k_value, default=None,
                   help="gain while the supervisor acts: auto (visitation histogram) or a value in [0, 1]; "
                        "default auto, but 0 with --supervisor intermittent (it takes over when it steps in)")
    p.add_argument("--seed", type=seed_int, default=None, help="master seed (default 0; with replay:FILE the recorded one)")
    p.add_argument("--eval", action="store_true", help="actor alone: no supervisor, exploration or learning")
    p.add_argument("--eval-every", type=positive_int, default=None, metavar="N",
                   help="every N trials and after the last, run one trial of the actor alone "
                        "(as --eval would, on a copy) and report it: the autonomous actor's curve")
    p.add_argument("--load-learner", type=existing_file, default=None, metavar="F", help="start from a saved learner")
    p.add_argument("--save-learner", type=learner_file, default=None, metavar="F", help="save the learner at the end")
    p.add_argument("--record", type=record_target, default=None, metavar="FILE",
                   help="record the session to a new .mcap file (an existing folder: a session-YYYYmmdd-HHMMSS.mcap in it)")
    p.add_argument("--model", type=existing_file, default=None, metavar="XML", help="an MJCF scene other than the built-in one")
    p.add_argument("--lam", type=unit_float, default=None, help="eligibility-trace decay λ (default 0.7, section 3)")
    p.add_argument("--td-scale", type=nonneg_float, default=None, help="footnote 3: scale on δ in the actor update (default 0.05)")
    p.add_argument("--critic-init", type=finite_float, default=None, help="initial V(s) (default -150)")
    p.add_argument("--failure-cut", type=unit_float, default=None,
                   help="beyond the paper: a failed trial cuts its states' autonomy by this fraction (default 0)")
    p.add_argument("--sigma", type=sigma_triple, default=None, metavar="VX,VZ,GRIP",
                   help="exploration std of vx, vz [m/s] and grip (default 0.005,0.005,0.02)")
    p.add_argument("--actor-delta-clip", type=nonneg_float, default=None, metavar="C",
                   help="beyond the paper: the actor learns from clip(δ, -C, C), the critic from δ (default 0: off)")
    p.add_argument("--stall-cut", type=unit_float, default=None, metavar="C",
                   help="beyond the paper: where the actor stalls 2 s at k >= 0.5, cut its autonomy by C (default 0)")
    p.add_argument("--out", type=out_dir, default="out/run", help="output directory (default out/run)")
    p.set_defaults(func=_cmd_run)


def _cmd_run(args: argparse.Namespace) -> int:
    from teleop import headless

    return headless.cli_run(args)


def _add_serve(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="teleoperate the arm from a browser (viser)")
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default: loopback only)")
    p.add_argument("--port", type=port_int, default=8080, help="TCP port, 0..65535 (0 = any free port; default 8080)")
    p.add_argument("--slot", choices=["upper", "middle", "lower"], default="upper", help="initial target slot (default upper)")
    p.add_argument("--load-learner", type=existing_file, metavar="F", default=None, help="start from a saved learner (.npz)")
    p.add_argument("--seed", type=seed_int, default=0, help="master seed (default 0)")
    p.add_argument("--record", type=record_target, metavar="DIR", default=None,
                   help="record the session from the start into DIR (created if missing; one "
                        "session-YYYYmmdd-HHMMSS.mcap, closed on Ctrl-C); also the UI record toggle's directory")
    p.set_defaults(func=_cmd_serve)


def _cmd_serve(args: argparse.Namespace) -> int:
    from web import app

    return app.cli_main(args)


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
    p.add_argument("--out", type=out_dir, default="out/figure4", help="output directory (default out/figure4)")
    p.set_defaults(func=_cmd_figure4)


def _cmd_figure4(args: argparse.Namespace) -> int:
    # MuJoCo picks its OpenGL backend when first imported: offscreen, without a display.
    os.environ.setdefault("MUJOCO_GL", "egl")
    from teleop import figure4

    if args.demo_trials is None:
        args.demo_trials = min(12, args.training_trials)
    elif args.demo_trials > args.training_trials:
        args._parser.error(f"--demo-trials {args.demo_trials} is more than --training-trials {args.training_trials}")
    return figure4.cli_main(args)


def _add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks, each printing a ratio to a baseline from the same run")
    p.add_argument("which", choices=["ship", "peg", "web", "replay"], help="what to measure")
    p.set_defaults(func=_cmd_bench)


def _cmd_bench(args: argparse.Namespace) -> int:
    from teleop import bench

    return bench.cli_main(args)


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

        return playback.cli_main(args)
    from teleop import replay

    # Exit 0: complete file, re-simulated exactly. 1: a deviation, or a file cut off
    # (its recovered prefix is verified, but the recording is incomplete). 2: unusable.
    r = replay.verify(args.file, args.model, jobs=args.jobs)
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
    from teleop import replay

    r = replay.train(args.files, args.save_learner, model_path=args.model, epochs=args.epochs, seed=args.seed)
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


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``teleop`` console script."""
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
