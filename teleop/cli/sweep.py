"""``teleop sweep SPEC``: a grid of ``teleop run`` or ``teleop ship`` commands on Ray.

Each cell is a command line, parsed here by the real ``teleop`` parser before any
work, so that a value the command refuses is refused for the sweep by the same
check, in one line naming the SPEC key; each worker then runs it through
``teleop.cli.main``, the command's own entry point.
"""

from __future__ import annotations

import argparse
import importlib.util
import re
import sys
from pathlib import Path

from teleop.cli.args import UsageError, out_dir, plural, positive_int
from teleop.errors import ConfigError

INSTALL = "teleop sweep runs on Ray, which is not installed: pip install -e '.[sweep]'"


def _add_sweep(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="a grid of teleop run or ship commands over parameters and seeds, on Ray",
                       description="Run every cell of SPEC (a TOML file: experiment, [flags], [grid]; see "
                                   "docs/scaling.md) as one teleop command, in parallel on Ray. Exit 0 when every "
                                   "cell succeeded; 1 if some failed (the rest are kept); 130 on Ctrl-C (finished "
                                   "cells are kept: --resume continues).")
    p.add_argument("spec", type=Path, metavar="SPEC", help="the sweep's TOML file (e.g. sweeps/ship_seeds.toml)")
    p.add_argument("--address", default="local", metavar="local|auto|HOST:PORT",
                   help="local (default): start Ray on this machine and stop it at the end; auto or HOST:PORT: "
                        "join a running Ray cluster (ray start --head)")
    p.add_argument("--workers", type=positive_int, default=None, metavar="N",
                   help="cells at once (default: every CPU of this machine, or of the cluster)")
    p.add_argument("--out", type=out_dir, default=None, metavar="DIR",
                   help="output folder (default out/sweep/SPEC's name)")
    p.add_argument("--resume", action="store_true",
                   help="continue the sweep in DIR: the cells already written are not run again")
    p.set_defaults(func=_cmd_sweep)


def _check_address(text: str) -> str:
    if text in ("local", "auto") or re.fullmatch(r"(ray://)?[A-Za-z0-9_.\-\[\]:]+:\d{1,5}", text):
        return text
    raise ConfigError(f"--address: expected local, auto or HOST:PORT, got {text!r}")


def check_cells(spec, out: Path) -> None:
    """Parses every cell's command line with the real parser and runs the command's own
    checks on it; the first refusal is a ConfigError naming the SPEC key."""
    from teleop.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    command = sub.choices[spec.experiment]
    flags = set(command._option_string_actions)
    for cell in spec.cells:
        for flag, key in cell.keys.items():
            if flag not in flags:
                raise ConfigError(f"{spec.source}: {key}: teleop {spec.experiment} has no flag {flag} "
                                  f"(see 'teleop {spec.experiment} --help')")
    for cell in spec.cells:
        argv = [*cell.argv, "--out", str(out / "cells" / cell.id)]
        try:
            args, extra = parser.parse_known_args(argv)
            if extra:
                raise UsageError(command.prog, f"unrecognized arguments: {' '.join(extra)}")
            _CHECKS[spec.experiment](args)
        except ConfigError as exc:
            raise ConfigError(f"{spec.source}: {_key_of(cell, str(exc))}{_where(cell)}: teleop {spec.experiment} "
                              f"refuses it: {exc}") from None


def _key_of(cell, message: str) -> str:
    """The SPEC key of the flag a command's error names first (the one it refuses: "--lam
    does not apply with --eval"), else every key of the cell."""
    found = []
    for flag in cell.keys:
        m = re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", message)
        if m:
            found.append((m.start(), cell.keys[flag]))
    if found:
        return min(found)[1]
    return ", ".join(dict.fromkeys(cell.keys.values())) or "flags"


def _where(cell) -> str:
    return f" (cell {cell.id})" if cell.params else ""


def _check_run(args: argparse.Namespace) -> None:
    from teleop import headless
    from teleop.cli.commands import _run_flags

    headless.check_flags(_run_flags(args))


def _check_ship(args: argparse.Namespace) -> None:
    from teleop.tasks import ship

    ship.check_total_trials(ship.ShipConfig(), ship.parse_cases(args.cases), args.runs, args.trials)


_CHECKS = {"run": _check_run, "ship": _check_ship}
"""Each experiment's checks that the parser does not make (the same functions its command calls)."""


def _cmd_sweep(args: argparse.Namespace) -> int:
    from teleop.sweep import engine, results
    from teleop.sweep.spec import load_spec

    address = _check_address(args.address)
    spec = load_spec(args.spec)
    out = args.out
    if out is None:
        try:
            out = out_dir(str(Path("out/sweep") / args.spec.stem))
        except argparse.ArgumentTypeError as exc:
            raise ConfigError(f"--out: {exc}") from None
    check_cells(spec, out)
    for module in ("ray", "pyarrow"):
        if importlib.util.find_spec(module) is None:
            raise ConfigError(INSTALL if module == "ray" else INSTALL.replace("Ray", "pyarrow (for sweep.parquet)"))
    from teleop.cli import main as teleop_main

    cfg = engine.SweepConfig(spec=spec, out=out, address=address, workers=args.workers, resume=args.resume)
    metric_name = results.final_metric_name(spec)
    try:
        report = engine.run_sweep(cfg, teleop_main, metric=lambda cell, folder: results.final_metric(spec, folder),
                                  metric_name=metric_name)
    except KeyboardInterrupt:
        done = len(engine.done_cells(out, spec))
        if done:
            results.write_outputs(spec, out, complete=False)
        print(f"teleop sweep: interrupted: {done} of {plural(len(spec.cells), 'cell')} done and kept in {out}; "
              f"teleop sweep {args.spec} --out {out} --resume continues", file=sys.stderr)
        raise
    summ = results.write_outputs(spec, out, complete=not report.failed)
    where = "" if not report.workers else (f" on {plural(report.workers, 'worker')}"
                                           + (f" (Ray's start-up {report.ray_start_s:.1f} s)" if report.ray_start_s else ""))
    print(f"{plural(len(spec.cells), 'cell')}: {len(report.computed)} run in {report.wall_s:.1f} s{where}, "
          f"{report.skipped} already done, {len(report.failed)} failed"
          + (f", {sum(1 for a in report.attempts.values() if a > 1)} retried after a worker died"
             if any(a > 1 for a in report.attempts.values()) else "")
          + f"  -> {out / 'summary.json'}, {out / 'sweep.parquet'}, {out / 'sweep.png'}")
    _print_summary(summ)
    for cell, why in report.failed.items():
        print(f"teleop sweep: error: cell {cell}: {why} (log: {out / 'logs' / (cell + '.txt')})", file=sys.stderr)
    return 1 if report.failed else 0


def _print_summary(summ: dict) -> None:
    metric = summ["final_metric"]
    for c in summ["configurations"]:
        for group, metrics in c["groups"].items():
            m = metrics.get(metric)
            if m is None or m["mean"] is None:
                continue
            lo, hi = m["ci95"]
            tag = " ".join(p for p in (c["configuration"], group) if p and p != "all") or "all"
            print(f"  {tag}: {metric} {m['mean']:.4g} [{lo:.4g}, {hi:.4g}] over {plural(m['n'], 'seed')}")
