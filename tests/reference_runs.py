"""The reference runs: five ``teleop run`` configurations and ``teleop ship``, summarised
exactly enough to tell any change of behaviour (``tests/test_reference_runs.py``).

``python tests/reference_runs.py`` writes ``tests/data/reference_runs.json`` from
the code as it is; do that only for a change that is meant to alter behaviour.
"""

from __future__ import annotations

import hashlib
import json
import platform
import sys
from pathlib import Path
from typing import Any

import numpy as np

GOLDEN = Path(__file__).parent / "data" / "reference_runs.json"

RUNS: dict[str, dict[str, Any]] = {
    "scripted": {"trials": 6, "seed": 1, "session": {}},
    "intermittent": {"trials": 6, "seed": 2, "supervisor": "intermittent", "session": {"slot": "random", "k": 0.0}},
    "slider": {"trials": 4, "seed": 3, "session": {"k": 0.5, "slot": "lower"}},
    "flags": {"trials": 5, "seed": 4, "session": {"slot": "middle", "lam": 1.0, "td_scale": 0.5,
                                                   "stall_cut": 0.5, "histogram_failure_cut": 0.2,
                                                   "actor_delta_clip": 5.0}},
    "stochastic": {"trials": 3, "seed": 5, "session": {"stochastic_k": True, "k": 0.5}},
}
"""Each a ``teleop run`` (headless.run with the CLI's defaults) of a few trials."""


def fingerprint() -> dict[str, str]:
    """What bit-for-bit results depend on besides the code: CPU and numeric libraries."""
    import mujoco
    import numba

    flags = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = hashlib.sha256(line.encode()).hexdigest()[:16]
                break
    except OSError:
        pass
    return {"machine": platform.machine(), "cpu_flags": flags, "numpy": np.__version__,
            "mujoco": mujoco.__version__, "numba": numba.__version__}


def _digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a, dtype=np.float64).tobytes()).hexdigest()[:20]


_LEARNER = ("lam", "td_scale", "actor_delta_clip")


def run_summary(name: str) -> dict[str, Any]:
    from dataclasses import replace

    from teleop.headless import RunConfig, run
    from teleop.session import SessionConfig
    from teleop.tasks.peg import PegSetup

    spec = RUNS[name]
    given = dict(spec["session"])
    setup = PegSetup()
    setup = replace(setup, learner=replace(setup.learner, **{k: given.pop(k) for k in _LEARNER if k in given}))
    if "histogram_failure_cut" in given:
        setup = replace(setup, histogram=replace(setup.histogram, failure_cut=given.pop("histogram_failure_cut")))
    if "stall_cut" in given:
        setup = replace(setup, stall=replace(setup.stall, cut=given.pop("stall_cut")))
    cfg = RunConfig(session=SessionConfig(seed=spec["seed"], **given), setup=setup,
                    supervisor=spec.get("supervisor", "scripted"), trials=spec["trials"])
    session, results = run(cfg, progress=False)
    return {
        "trials": [[r.slot, r.outcome, r.steps, r.return_, r.mean_k, r.supervisor_active_share] for r in results],
        "critic": _digest(session.learner.critic_weights),
        "actor": _digest(session.learner.actor_weights),
        "qpos": _digest(session.task.sim.data.qpos),
    }


def ship_summary() -> dict[str, Any]:
    from teleop.tasks import ship

    # The cases the reference was recorded with; later cases have tests of their own.
    res = ship.run_experiment(ship.ShipConfig(), ["sac", "two_phase", "rl_alone", "eq2", "sac_stochastic"], 2, 200, 0)
    return {name: [[_digest(r.time_s), _digest(r.returns), _digest(r.w), int(r.success.sum())] for r in runs]
            for name, runs in res.cases.items()}


def compute() -> dict[str, Any]:
    return {"runs": {name: run_summary(name) for name in RUNS}, "ship": ship_summary()}


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).parent.parent))
    GOLDEN.parent.mkdir(exist_ok=True)
    GOLDEN.write_text(json.dumps({"fingerprint": fingerprint(), **compute()}, indent=1) + "\n")
    print(f"wrote {GOLDEN}")
