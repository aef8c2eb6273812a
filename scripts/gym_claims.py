#!/usr/bin/env python3
"""The README's Gymnasium table: `teleop gym` on both environments, supervised and RL alone, per seed.

    python scripts/gym_claims.py --seeds 5 --out out/gym-claims          # runs 20 times, then prints
    python scripts/gym_claims.py --seeds 5 --out out/gym-claims --read   # prints from results.json only

Each run is `teleop gym ENV --seed S [--supervisor none] --out DIR/ENV-CASE-S` with the
built-in parameters; the tables are built from the runs' results.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ENVS = ("MountainCarContinuous-v0", "Pendulum-v1")
CASES = {"supervised": [], "rl_alone": ["--supervisor", "none"]}


def _dir(out: Path, env: str, case: str, seed: int) -> Path:
    return out / f"{env}-{case}-{seed}"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--out", type=Path, default=Path("out/gym-claims"))
    p.add_argument("--read", action="store_true", help="only read the results already there")
    args = p.parse_args()
    seeds = range(args.seeds)
    if not args.read:
        for seed in seeds:
            for env in ENVS:
                for case, flags in CASES.items():
                    cmd = [sys.executable, "-m", "teleop.cli", "gym", env, "--seed", str(seed), *flags,
                           "--out", str(_dir(args.out, env, case, seed))]
                    print(" ".join(cmd[2:]), file=sys.stderr)
                    subprocess.run(cmd, check=True, stderr=subprocess.DEVNULL)
    data = {(env, case, s): json.loads((_dir(args.out, env, case, s) / "results.json").read_text())
            for env in ENVS for case in CASES for s in seeds}

    def col(env: str, case: str, key: str) -> list:
        return [data[env, case, s]["summary"][key] for s in seeds]

    def rng(values: list, fmt: str = "{:.2f}") -> str:
        def num(x: float) -> str:
            return fmt.format(x).replace("-", "−")

        lo, hi = num(min(values)), num(max(values))
        return lo if lo == hi else f"{lo} to {hi}"

    print("| claim (seeds 0–%d) | %s |" % (args.seeds - 1, " | ".join(ENVS)))
    print("|---" * (len(ENVS) + 1) + "|")
    rows = []
    for env in ENVS:
        sup, alone = (lambda k, e=env: col(e, "supervised", k)), (lambda k, e=env: col(e, "rl_alone", k))
        n = data[env, "supervised", 0]["summary"]["trials"]
        rows.append({
            "trials": n,
            "t1": f"**{sum(bool(x) for x in sup('trial1_success'))} / {args.seeds}**",
            "rl": f"{sum(alone('successes'))} of {n * args.seeds} trials",
            "sac": f"{sum(sup('successes'))} of {n * args.seeds} trials",
            "k": f"{rng(sup('mean_k_first10'))} → **{rng(sup('mean_k_last10'))}**",
            "actor": f"**{rng(sup('actor_alone_mean_return'), '{:.1f}')}** "
                     f"(success {rng([100 * x for x in sup('actor_alone_success_rate')], '{:.0f}')} %)",
            "super": f"{rng(sup('supervisor_alone_mean_return'), '{:.1f}')} "
                     f"(success {rng([100 * x for x in sup('supervisor_alone_success_rate')], '{:.0f}')} %)",
            "diff": rng([a - b for a, b in zip(sup("actor_alone_mean_return"), sup("supervisor_alone_mean_return"))],
                        "{:+.1f}"),
            "rlactor": f"{rng(alone('actor_alone_mean_return'), '{:.1f}')} "
                       f"(success {rng([100 * x for x in alone('actor_alone_success_rate')], '{:.0f}')} %)",
        })
    labels = [("t1", "with the supervisor, trial 1 succeeds"),
              ("rl", "RL alone (same initial actor, same trials) succeeds in"),
              ("sac", "supervised actor-critic succeeds in"),
              ("k", "control shifts: mean k, first 10 → last 10 trials"),
              ("actor", "actor alone after the last trial (k = 1, no exploration), return"),
              ("super", "supervisor alone, the same 10 episodes, return"),
              ("diff", "actor alone − supervisor alone, per seed"),
              ("rlactor", "RL alone's actor after as many trials, return")]
    for key, label in labels:
        print(f"| {label} | " + " | ".join(r[key] for r in rows) + " |")
    print()
    for env in ENVS:
        print(f"{env}, per seed: seed | trial 1 | successes | mean k first 10 → last 10 | actor alone | "
              "supervisor alone | RL alone successes | RL alone's actor")
        for s in seeds:
            a, b = data[env, "supervised", s]["summary"], data[env, "rl_alone", s]["summary"]
            print(f"| {s} | {a['trial1_success']} ({a['trial1_return']:.1f}) | {a['successes']} / {a['trials']} | "
                  f"{a['mean_k_first10']:.2f} → {a['mean_k_last10']:.2f} | {a['actor_alone_mean_return']:.1f} "
                  f"({100 * a['actor_alone_success_rate']:.0f} %) | {a['supervisor_alone_mean_return']:.1f} | "
                  f"{b['successes']} / {b['trials']} | {b['actor_alone_mean_return']:.1f} "
                  f"({100 * b['actor_alone_success_rate']:.0f} %) |")
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
