"""The ``teleop`` command: serve, run, ship, replay, train, inspect, bench.

Argument parsing happens here and only here; each subcommand turns its flags
into the frozen config of the module that does the work. Errors a user can
cause are one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from teleop.errors import ConfigError, TeleopError

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line, not a usage block."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        raise ConfigError(f"{self.prog}: {message}")


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def out_dir(text: str) -> Path:
    """argparse type: a directory that exists or can be created, and is writable."""
    path = Path(text)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".teleop-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot write to {text!r}: {exc.strerror or exc}") from None
    return path


def _add_ship(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ship", help="reproduce the ship-steering experiment (section 3.1, Figure 3)")
    p.add_argument("--runs", type=positive_int, default=10, help="independent runs per case")
    p.add_argument("--trials", type=positive_int, default=1000, help="RL trials per run")
    p.add_argument("--seed", type=int, default=0, help="master seed")
    p.add_argument("--cases", default="sac,two_phase,rl_alone,eq2", help="comma-separated cases")
    p.add_argument("--out", type=out_dir, default=Path("out/ship"), help="output directory")
    p.set_defaults(func=_cmd_ship)


def _cmd_ship(args: argparse.Namespace) -> int:
    from teleop.tasks import ship

    return ship.cli_main(args)


def _add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks, each printing a ratio to a baseline from the same run")
    p.add_argument("which", choices=["ship", "peg", "web", "replay"], help="what to measure")
    p.set_defaults(func=_cmd_bench)


def _cmd_bench(args: argparse.Namespace) -> int:
    from teleop import bench

    return bench.cli_main(args)


def build_parser() -> argparse.ArgumentParser:
    """The full ``teleop`` parser."""
    parser = _Parser(prog="teleop", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_ship(sub)
    _add_bench(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``teleop`` console script."""
    try:
        args = build_parser().parse_args(argv)
        return int(args.func(args) or 0)
    except TeleopError as exc:
        print(f"teleop: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("teleop: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
