"""``teleop bench sweep``: the same 16-cell peg sweep on 1 and on 2 Ray workers.

Each worker count gets its own embedded Ray, started and timed apart from the
sweep (``ray.init`` until a first task answers), so the ratio compares the
sweeps alone; each cell's first run on a worker (imports, numba's cache) is part
of the sweep, as it is for a user.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

from teleop.sweep.spec import spec_from_dict

__all__ = ["bench_sweep", "main"]

SLOTS = ("upper", "lower")
SEEDS = 8
TRIALS = 25


def bench_sweep(workers: tuple[int, ...] = (1, 2), trials: int = TRIALS, seeds: int = SEEDS) -> dict:
    """Runs the sweep once per worker count; returns timings and whether the cells agree."""
    import logging

    import ray

    from teleop.cli import main as teleop_main
    from teleop.sweep import engine

    spec = spec_from_dict({"experiment": "run", "flags": {"trials": trials},
                           "grid": {"slot": list(SLOTS), "seed": {"start": 0, "count": seeds}}}, "bench")
    if ray.is_initialized():
        raise RuntimeError("teleop bench sweep starts its own Ray; another one is running in this process")
    out: dict = {"cells": len(spec.cells), "trials": trials, "load_before": os.getloadavg(), "runs": {}}
    results: dict[int, dict[str, bytes]] = {}
    with tempfile.TemporaryDirectory(prefix="teleop-bench-sweep-") as tmp:
        for n in workers:
            t0 = time.perf_counter()
            ray.init(num_cpus=n, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
            engine._ray_objects()
            ray.get([engine._ping.remote() for _ in range(n)])
            start = time.perf_counter() - t0
            try:
                folder = Path(tmp) / f"w{n}"
                report = engine.run_sweep(engine.SweepConfig(spec=spec, out=folder, workers=n, progress=False),
                                          teleop_main)
            finally:
                t1 = time.perf_counter()
                ray.shutdown()
                stop = time.perf_counter() - t1
            if report.failed:
                raise RuntimeError(f"cells failed: {report.failed}")
            walls = [float(json.loads((folder / "logs" / f"{c.id}.json").read_text())["wall_s"])
                     for c in spec.cells]
            out["runs"][n] = {"wall_s": report.wall_s, "ray_start_s": start, "ray_stop_s": stop,
                              "mean_cell_s": sum(walls) / len(walls),
                              # what the sweep adds to its cells: scheduling, moving and writing their files
                              "overhead_per_cell_s": (report.wall_s * n - sum(walls)) / len(walls)}
            results[n] = {c.id: (folder / "cells" / c.id / "results.json").read_bytes() for c in spec.cells}
    first = results[workers[0]]
    out["identical"] = {n: sum(r[c] == first[c] for c in r) for n, r in results.items()}
    out["load_after"] = os.getloadavg()
    return out


def main() -> int:
    b = bench_sweep()
    one, two = b["runs"][1], b["runs"][2]
    print(f"teleop bench sweep: {b['cells']} cells of teleop run --trials {b['trials']} "
          f"(slots {', '.join(SLOTS)} x seeds 0-{SEEDS - 1}), embedded Ray")
    for n, r in b["runs"].items():
        print(f"  {n} worker{'s' if n > 1 else ' '}: sweep {r['wall_s']:6.1f} s ({r['mean_cell_s']:.1f} s per cell "
              f"in its worker, {r['overhead_per_cell_s']:+.2f} s around it); Ray start-up {r['ray_start_s']:.1f} s, "
              f"shutdown {r['ray_stop_s']:.1f} s")
    print(f"  ratio 1 worker / 2 workers: {one['wall_s'] / two['wall_s']:.2f}x (aim >= 1.7x on an idle 2-core machine); "
          f"with start-up and shutdown: "
          f"{(one['wall_s'] + one['ray_start_s'] + one['ray_stop_s']) / (two['wall_s'] + two['ray_start_s'] + two['ray_stop_s']):.2f}x")
    print(f"  results.json identical across worker counts: {b['identical'][2]}/{b['cells']}")
    print(f"  load average (1, 5, 15 min) before {', '.join(f'{v:.2f}' for v in b['load_before'])}; "
          f"after {', '.join(f'{v:.2f}' for v in b['load_after'])} on {os.cpu_count()} CPUs")
    return 0
