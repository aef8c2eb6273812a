"""The ship experiment's report: results.json, Figure 3 and every interpretation of section 3.1."""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from teleop import progress
from teleop.errors import ConfigError
from teleop.paths import write_together
from teleop.tasks.ship import (CASES, SHIP_LEARNER, ExperimentResult, RunResult, ShipConfig, _tile_coder_args,
                               check_total_trials, run_experiment)

__all__ = ["interpretations", "main", "plot_figure3", "results_dict"]


def interpretations(config: ShipConfig) -> list[str]:
    """Every reading of an ambiguous sentence of section 3.1 (with this config's numbers)."""
    c = config
    x0, x1, y0, y1 = c.region
    cap = c.max_steps * c.dt
    return [
        "Heading phi is the action, in radians from +x counter-clockwise; 'steer left' is phi = pi "
        f"(actor weights all pi/{c.n_tilings}).",
        "The supervisor's heading atan2(-y, -x) is taken on the branch nearest the actor's heading "
        "(a_S = a_A + wrap(atan2(-y, -x) - a_A) to [-pi, pi)), so a_S - a_A and the blend "
        "k(a_A + a_E) + (1 - k)a_S are angles on the circle, not across the +-pi cut. The supervisor "
        "alone (1111 s from the default start) uses atan2 directly.",
        f"One decision = one step of Figure 2: choose the heading, integrate Eq. 3 for {c.decision_steps} "
        f"Euler steps of {c.dt:g} s (stopping at the step that enters the goal disc), reward = "
        "-(seconds elapsed), then update.",
        f"The goal is reached when x^2 + y^2 <= {c.goal_radius:g}^2 after an Euler step.",
        f"The tiled region is x in [{x0:g}, {x1:g}] km, y in [{y0:g}, {y1:g}] km (the supervisor from any "
        "seed start of the default seed region stays within x in [-1.27, 8.28], y in [-2, 2]; the optimal "
        "path from the default start peaks at y = 1.0). "
        "A ship that leaves it fails the trial at once and receives the reward it would have collected "
        "by drifting until the cap, -(cap - t), so every failed trial has return -cap and leaving early "
        "is never cheaper than trying.",
        f"Trials are capped at {cap:g} s ({c.max_steps // c.decision_steps} decisions; with the defaults "
        "the slowest supervised seed trial takes 1936 s). A trial that reaches the cap fails; its last transition "
        "is terminal (V(s') = 0).",
        f"A failed trial's time to goal is recorded as the cap ({cap:g} s) with success False.",
        "k is computed at each decision state; 'visited' tiles are the tiles active at the decision "
        f"states of the trial (each gets +{c.histogram.increment:g} once at the trial's end, after every "
        f"histogram weight has decayed by {c.histogram.decay:g}); k = min({c.histogram.k_max:g}, sum of the "
        f"{c.n_tilings} active weights).",
        "rl_alone: no supervisor at all (a_S is None), so k = 1 always and the supervisory term is 0.",
        "eq2: identical to sac (same k schedule, same noise) except the actor update is Eq. 2.",
        "sac_stochastic (footnote 2): at each decision, after the exploration draw, one uniform draw u "
        "from the same generator; k_used = 1 if u < k else 0, and both the heading and the update use "
        "k_used (so a decision is either the actor's heading with exploration or the supervisor's).",
        f"two_phase: the {c.n_seed_trials} seed trials start uniformly in the seed region {c.seed_region} "
        f"(x_min, x_max, y_min, y_max; a start inside the goal disc is redrawn) with k = 0; the RL "
        f"trials then start at {c.start} with k = 1. Seed trials learn exactly like other trials "
        "(critic TD(lambda), actor Eq. 1 with k = 0, i.e. pure supervised error).",
        f"td_scale (footnote 3) = {c.learner.td_scale:g} (default 0.04 = 1/25): delta is a sum of rewards in "
        f"seconds and a decision lasts {c.decision_steps * c.dt:g} s (25 s by default), so delta / 25 is "
        "the TD error in decision-time units; with "
        "td_scale = 1 (Figure 2 taken literally) the actor's heading jumps by radians per update and "
        "diverges.",
        "td_scale multiplies delta wherever it enters the actor update (both terms of Eq. 2); the "
        "critic uses the unscaled delta.",
        "Every trial of every run starts with cleared traces; weights persist across trials of a "
        f"run; runs are independent. Traces below {c.learner.trace_cutoff:g} are zeroed (the learner's cutoff).",
        "Random streams: run r of any case uses SeedSequence(seed, spawn_key=(r,)).spawn(2): child 0 "
        "for exploration, child 1 for the seed-trial starts; so all cases of run r see the same noise "
        "(common random numbers), and results do not depend on the number of threads.",
        "The optimal time is the continuous-time minimum (Pontryagin, d tan(phi)/dt = C, closed-form "
        "extremals, shooting on the initial heading) to the edge of the goal disc.",
        "Cumulative reward of a run = sum of all its trial returns, seed trials included.",
        "Figure 3 right: mean over runs per RL trial with a 10th-90th percentile band; two-phase is "
        "plotted from its first RL trial (after its seed trials).",
    ]




def _summary(runs: list[RunResult], window: int = 100) -> dict[str, Any]:
    rl = np.array([r.time_s[r.n_seed:] for r in runs])  # (runs, trials)
    ok = np.array([r.success[r.n_seed:] for r in runs])
    w = min(window, rl.shape[1])
    out: dict[str, Any] = {
        "mean_time_first_trial_s": float(rl[:, 0].mean()),
        f"mean_time_first_{w}_s": float(rl[:, :w].mean()),
        f"mean_time_last_{w}_s": float(rl[:, -w:].mean()),
        "per_run_mean_time_last_s": [float(v) for v in rl[:, -w:].mean(axis=1)],
        "success_rate": float(ok.mean()),
        f"success_rate_first_{w}": float(ok[:, :w].mean()),
        f"success_rate_last_{w}": float(ok[:, -w:].mean()),
        "mean_cumulative_reward": float(np.mean([r.returns.sum() for r in runs])),
    }
    return out


def results_dict(res: ExperimentResult) -> dict[str, Any]:
    """The content of results.json (plain JSON types; deterministic for a seed)."""
    cfg = res.config
    cases: dict[str, Any] = {}
    for name, runs in res.cases.items():
        spec = CASES[name]
        entry: dict[str, Any] = {
            "description": spec.description.replace("1000 supervised", f"{cfg.n_seed_trials} supervised"),
            "gain": spec.gain,
            "rule": spec.rule,
            "supervised": spec.supervised,
            "time_to_goal_s": [[float(v) for v in r.time_s[r.n_seed:]] for r in runs],
            "success": [[bool(v) for v in r.success[r.n_seed:]] for r in runs],
            "cumulative_reward": [float(r.returns.sum()) for r in runs],
            "decisions": [int(r.decisions.sum()) for r in runs],
            "summary": _summary(runs),
        }
        if spec.learner_changes:  # the recipe and its ablations change the learner
            entry["learner"] = dataclasses.asdict(spec.learner_config(cfg))
        if spec.gain == "trust":
            entry["trust"] = dataclasses.asdict(spec.trust_config(cfg))  # the ablations change it
        if spec.seeded:
            entry["seed_time_to_goal_s"] = [[float(v) for v in r.time_s[: r.n_seed]] for r in runs]
            entry["seed_success"] = [[bool(v) for v in r.success[: r.n_seed]] for r in runs]
        cases[name] = entry
    checks: dict[str, Any] = {
        "supervisor_time_is_1111_s": res.supervisor_time_s == 1111.0,
        "optimal_within_0.5_percent_of_536.6_s": abs(res.optimal.time_s - 536.6) / 536.6 < 0.005,
    }
    w = min(100, res.trials)
    if "sac" in res.cases:
        checks[f"sac_mean_last_{w}_le_850_s"] = _summary(res.cases["sac"])[f"mean_time_last_{w}_s"] <= 850.0
    if "two_phase" in res.cases:
        checks[f"two_phase_mean_last_{w}_le_620_s"] = (
            _summary(res.cases["two_phase"])[f"mean_time_last_{w}_s"] <= 620.0
        )
    if "sac" in res.cases and "two_phase" in res.cases:
        checks["cumulative_reward_sac_better_than_two_phase"] = bool(
            np.mean(cases["sac"]["cumulative_reward"]) > np.mean(cases["two_phase"]["cumulative_reward"])
        )
    return {
        "experiment": "ship steering, Rosenstein & Barto (2002) section 3.1, Figure 3",
        "checks": checks,
        "optimal_time_s": res.optimal.time_s,
        "optimal_initial_heading_rad": res.optimal.phi0,
        "optimal_transversality_residual_rad": res.optimal.transversality_rad,
        "paper_optimal_time_s": 536.6,
        "supervisor_time_s": res.supervisor_time_s,
        "paper_supervisor_time_s": 1111.0,
        "runs": res.runs,
        "trials": res.trials,
        "seed": res.seed,
        "parameters": dataclasses.asdict(cfg) | {"sigma_rad": cfg.sigma_rad, "max_steps": cfg.max_steps,
                                                 "tile_offsets": "uniform"},
        "failure": {
            "region_km": list(cfg.region),
            "cap_s": cfg.max_steps * cfg.dt,
            "time_to_goal_of_a_failure_s": cfg.max_steps * cfg.dt,
            "return_of_a_failure": -cfg.max_steps * cfg.dt,
        },
        "interpretations": interpretations(cfg),
        "cases": cases,
    }


def plot_figure3(res: ExperimentResult, path: Path) -> None:
    """Figure 3: left, the learned path over the k map; right, time to goal per trial.

    Args:
        res: Experiment results; the left panel uses run 0 of ``sac`` (or the
            first case present).
        path: Output PNG.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    from teleop.tiles import TileCoder

    cfg = res.config
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12.5, 4.8), gridspec_kw={"width_ratios": [1.25, 1]})
    left_case = "sac" if "sac" in res.cases else next(iter(res.cases))
    run0 = res.cases[left_case][0]
    x0, x1, y0, y1 = cfg.region
    # k map: the visitation CMAC's output (capped at 1) on a fine grid.
    tiles = TileCoder(*_tile_coder_args(cfg), n_tilings=cfg.n_tilings)
    gx = np.linspace(x0, x1, 241)
    gy = np.linspace(y0, y1, 121)
    xx, yy = np.meshgrid(gx, gy)
    idx = tiles.active_batch(np.column_stack([xx.ravel(), yy.ravel()]))
    kmap = np.minimum(cfg.histogram.k_max, run0.hist[idx].sum(axis=1)).reshape(xx.shape)
    ax0.imshow(kmap, origin="lower", extent=(x0, x1, y0, y1), cmap="gray_r", vmin=0.0, vmax=1.0,
               aspect="equal", interpolation="nearest")
    ax0.plot(res.optimal.xy[:, 0], res.optimal.xy[:, 1], color="tab:blue", lw=2.2,
             label=f"optimal ({res.optimal.time_s:.1f} s)")
    ax0.plot(res.supervisor_path[:, 0], res.supervisor_path[:, 1], color="tab:orange", lw=1.6, ls="--",
             label=f"supervisor ({res.supervisor_time_s:.0f} s)")
    t_last = run0.time_s[-1]
    ok = bool(run0.success[-1])
    ax0.plot(run0.path[:, 0], run0.path[:, 1], color="tab:red", lw=1.6,
             label=f"{left_case} after {res.trials} trials ({t_last:.0f} s{'' if ok else ', failed'})")
    if left_case != "sac_recipe" and "sac_recipe" in res.cases:
        rec = res.cases["sac_recipe"][0]
        ax0.plot(rec.path[:, 0], rec.path[:, 1], color="darkgreen", lw=1.6,
                 label=f"sac_recipe after {res.trials} trials ({rec.time_s[-1]:.0f} s"
                       f"{'' if rec.success[-1] else ', failed'})")
    ax0.add_patch(Circle((0.0, 0.0), cfg.goal_radius, color="tab:green", zorder=5))
    ax0.plot(*cfg.start, "o", color="k", ms=5, zorder=6)
    # The current u = -C y [km/s], drawn as arrows of length 0.5 km per C.
    for yv in np.linspace(y0 + 0.5, y1 - 0.5, 6):
        ax0.annotate("", xy=(8.0 - 0.5 * yv, yv), xytext=(8.0, yv),
                     arrowprops={"arrowstyle": "->", "color": "tab:cyan", "lw": 1.2})
    ax0.text(8.0, y1 - 0.25, "current", color="tab:cyan", ha="center", fontsize=8)
    ax0.set_xlim(x0, x1)
    ax0.set_ylim(y0, y1)
    ax0.set_xlabel("x [km]")
    ax0.set_ylabel("y [km]")
    ax0.set_title(f"k map (white 0, black 1) and paths, run 0 of {left_case}")
    ax0.legend(loc="lower left", fontsize=8, framealpha=0.9)

    colors = {"sac": "tab:red", "two_phase": "tab:purple", "rl_alone": "tab:gray", "eq2": "tab:brown",
              "sac_stochastic": "tab:green", "sac_trust": "tab:olive", "trust_only": "tab:pink",
              "trust_no_fall": "tab:cyan", "sac_recipe": "darkgreen"}
    labels = {"sac": "supervised actor-critic", "two_phase": f"two-phase (after {cfg.n_seed_trials} seed trials)",
              "rl_alone": "RL alone", "eq2": "Eq. 2", "sac_stochastic": "footnote 2: k as a probability",
              "sac_trust": "histogram + trust (beyond the paper)",
              "sac_recipe": "held exploration, faster critic (beyond the paper)"}
    for name in ("sac", "two_phase", "sac_stochastic", "sac_trust", "sac_recipe"):
        if name not in res.cases:
            continue
        t = np.array([r.time_s[r.n_seed:] for r in res.cases[name]])
        trial = np.arange(1, t.shape[1] + 1)
        mean = t.mean(axis=0)
        lo, hi = np.percentile(t, 10, axis=0), np.percentile(t, 90, axis=0)
        ax1.fill_between(trial, lo, hi, color=colors[name], alpha=0.2, lw=0)
        ax1.plot(trial, mean, color=colors[name], lw=1.4, label=f"{labels[name]}, mean of {t.shape[0]} runs")
    ax1.axhline(res.supervisor_time_s, color="tab:orange", ls="--", lw=1.2,
                label=f"supervisor {res.supervisor_time_s:.0f} s")
    ax1.axhline(res.optimal.time_s, color="tab:blue", ls="-", lw=1.2, label=f"optimal {res.optimal.time_s:.1f} s")
    ax1.set_xlabel("trial (reinforcement-learning trials)")
    ax1.set_ylabel(f"time to goal [s] (a failure counts {cfg.max_steps * cfg.dt:.0f} s)")
    ax1.set_ylim(400, 1500)
    ax1.set_xlim(1, max(res.trials, 2))  # one trial: an axis of width 0 warns
    ax1.set_title("time to goal (line: mean; band: 10th-90th percentile over runs)")
    ax1.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(*, cases: Sequence[str], runs: int, trials: int, seed: int, out: Path, td_scale: float | None = None) -> int:
    """``teleop ship``: runs the cases, writes results.json and fig3.png to ``out``, prints a summary."""
    from tqdm import tqdm

    if td_scale is not None and not (math.isfinite(td_scale) and td_scale >= 0.0):
        raise ConfigError(f"ship: --td-scale must be a finite number >= 0, got {td_scale}")
    config = ShipConfig() if td_scale is None else ShipConfig(learner=dataclasses.replace(SHIP_LEARNER, td_scale=td_scale))
    total = check_total_trials(config, cases, runs, trials)
    with tqdm(total=total, desc="ship", unit="trial", file=sys.stderr, leave=False) as bar:
        def step(n: int) -> None:
            bar.update(n)
            progress.report(bar.n, total)

        res = run_experiment(config, cases, runs, trials, seed, progress=step)
    out = Path(out)
    payload = json.dumps(results_dict(res), indent=1) + "\n"
    write_together(out, {"results.json": lambda p: p.write_text(payload), "fig3.png": lambda p: plot_figure3(res, p)})
    print(f"optimal {res.optimal.time_s:.1f} s, supervisor {res.supervisor_time_s:.0f} s")
    width = max(10, *(len(n) for n in res.cases))
    for name, case_runs in res.cases.items():
        s = _summary(case_runs)
        w = min(100, trials)
        print(
            f"{name:{width}s} mean time last {w}: {s[f'mean_time_last_{w}_s']:7.1f} s, "
            f"first {w}: {s[f'mean_time_first_{w}_s']:7.1f} s, success {s['success_rate']:.3f}, "
            f"cumulative reward {s['mean_cumulative_reward']:.4g}"
        )
    print(f"wrote {out / 'results.json'} and {out / 'fig3.png'}")
    return 0
