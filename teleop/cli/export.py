"""``teleop export FILE... --minari DATASET_ID [--out DIR]``: recordings as a Minari dataset."""

from __future__ import annotations

import argparse
import sys
from teleop.cli.args import existing_file, out_dir, plural


def _add_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="turn recorded sessions into a Minari dataset (one episode per trial)")
    p.add_argument("files", type=existing_file, nargs="+", metavar="FILE", help="recorded sessions (.mcap)")
    p.add_argument("--minari", required=True, metavar="DATASET_ID",
                   help="the dataset's Minari id, e.g. teleop/peg/scripted-v0")
    p.add_argument("--out", type=out_dir, default=None, metavar="DIR",
                   help="Minari's datasets root to write into (default: $MINARI_DATASETS_PATH, else ~/.minari/datasets)")
    p.add_argument("--model", type=existing_file, default=None, metavar="XML",
                   help="the MJCF scene they were recorded with, if not the built-in one")
    p.set_defaults(func=_cmd_export)


def _cmd_export(args: argparse.Namespace) -> int:
    from teleop.export import ExportConfig, export

    r = export(ExportConfig(files=tuple(args.files), dataset_id=args.minari, out=args.out, model_path=args.model))
    for line in r.left_out:
        print(f"teleop export: warning: {line}", file=sys.stderr)
    for path in r.cut_off:
        print(f"teleop export: warning: {path} was cut off (crash or partial copy); its whole trials are exported",
              file=sys.stderr)
    outcomes = "outcomes " + ", ".join(f"{n} {name}" for name, n in sorted(r.outcomes.items()))
    print(f"exported {plural(r.episodes, 'episode')} ({plural(r.steps, 'step')}; {outcomes}) from "
          f"{plural(len(args.files), 'recording')} -> {r.path}"
          + (f"; left out {plural(len(r.left_out), 'trial')}" if r.left_out else ""))
    print(f"  load it with minari.load_dataset({args.minari!r}) where MINARI_DATASETS_PATH={r.root}")
    return 1 if r.cut_off else 0
