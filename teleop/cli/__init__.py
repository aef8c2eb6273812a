"""The ``teleop`` command: serve, run, ship, replay, train, inspect, bench, figure4, gym, export, sweep.

Argument parsing happens in this package and only here: ``args`` checks every
flag's value, ``commands`` (and one module per later command) declare each
subcommand's flags and turn them into the frozen config of the module that does
the work; ``COMMANDS`` lists them all. Errors a user can
cause are one line on stderr and exit status 2; Ctrl-C is 130; a closed stdout
pipe ends the command quietly with 141 (see docs/robustness.md).
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Sequence

from teleop.cli import commands, gym, sweep
from teleop.cli.export import _add_export
from teleop.cli.args import UsageError, _Parser, plural  # noqa: F401  (plural: used by tests)
from teleop.errors import TeleopError

__all__ = ["main"]


COMMANDS = (commands._add_ship, commands._add_run, commands._add_serve, commands._add_bench,
            commands._add_replay, commands._add_inspect, commands._add_train, commands._add_figure4,
            gym._add_gym, _add_export, sweep._add_sweep)
"""Each adds one subcommand to the parser, in the order ``teleop --help`` lists them."""


def build_parser() -> argparse.ArgumentParser:
    """The full ``teleop`` parser."""
    parser = _Parser(prog="teleop", description="A MuJoCo teleoperation simulator with a supervised actor-critic learner.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in COMMANDS:
        add(sub)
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

