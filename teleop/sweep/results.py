"""A sweep's outputs, from its cells' results.json: sweep.parquet, summary.json, sweep.png.

One experiment = one :class:`Experiment`: how a cell's results.json becomes rows
(one per trial), scalar metrics per group (``teleop ship`` has a group per case;
``teleop run`` one, ``""``), learning curves, and the final metric the sweep ranks
cells by (lower is better).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from teleop.sweep.spec import Cell, SweepSpec

__all__ = ["EXPERIMENTS", "bootstrap_ci", "configurations", "final_metric", "summary", "table_rows", "write_outputs"]


def _nan(x: Any) -> float:
    return float("nan") if x is None else float(x)


# ---------------------------------------------------------------- teleop run


def _run_rows(r: dict[str, Any]) -> list[dict[str, Any]]:
    evals = {e["after_trial"]: e for e in r.get("evaluations", [])}
    rows = []
    for t in r["trials"]:
        e = evals.get(t["trial"])
        rows.append({
            "group": "", "trial": t["trial"], "slot": t["slot"], "outcome": t["outcome"], "time_s": t["time_s"],
            "steps": t["steps"], "return": t["return"], "k1_share": t["k1_share"], "mean_k": t["mean_k"],
            "supervisor_share": t["supervisor_active_share"],
            "eval_outcome": None if e is None else e["outcome"],
            "eval_time_s": None if e is None else e["time_s"],
            "eval_ratio_to_supervisor": None if e is None else e["ratio_to_supervisor"],
        })
    return rows


def _run_metrics(r: dict[str, Any]) -> dict[str, dict[str, float]]:
    s = r["summary"]
    trials = r["trials"]
    tail = trials[-max(1, len(trials) // 10):]
    ok_tail = [t["time_s"] for t in tail if t["outcome"] == "success"]
    m = {"success_rate": s["success_rate"], "mean_success_time_s": _nan(s["mean_success_time_s"]),
         "last_tenth_success_time_s": float(np.mean(ok_tail)) if ok_tail else float("nan"),
         "mean_supervisor_share": s["mean_supervisor_share"], "mean_k1_share": s["mean_k1_share"],
         # The README's hidden-target figure: the supervisor's share over the last 20 of 100 trials.
         "last_fifth_supervisor_share": float(np.mean([t["supervisor_active_share"]
                                                       for t in trials[-max(1, len(trials) // 5):]]))}
    ev = r.get("evaluations", [])
    if ev:
        last = ev[-1]
        ratio = last["ratio_to_supervisor"]
        m["final_eval_success"] = float(last["outcome"] == "success")
        m["final_eval_time_s"] = last["time_s"] if last["outcome"] == "success" else float("nan")
        m["final_eval_ratio"] = _nan(ratio)
        # docs/peg.md's claim: the actor alone within 0.85 of the supervisor's time after the last trial
        m["beats_supervisor"] = float(ratio is not None and ratio <= 0.85)
    return {"": m}


def _run_final(r: dict[str, Any], name: str) -> tuple[str, dict[str, float]]:
    return name, {"": _run_metrics(r)[""].get(name, float("nan"))}


def _run_curves(r: dict[str, Any]) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
    trials = np.array([t["trial"] for t in r["trials"]], float)
    times = np.array([t["time_s"] if t["outcome"] == "success" else np.nan for t in r["trials"]])
    curves = {"time to insert [s] (training trials)": (trials, times)}
    share = np.array([t["supervisor_active_share"] for t in r["trials"]], float)
    if share.size and share.min() < 1.0:
        # A supervisor that steps in (intermittent, a person): how much of each trial it drove.
        curves["supervisor's share of steps"] = (trials, share)
    ev = r.get("evaluations", [])
    if ev:
        curves["actor alone / supervisor's time"] = (np.array([e["after_trial"] for e in ev], float),
                                                    np.array([_nan(e["ratio_to_supervisor"]) for e in ev]))
    return {"": curves}


# ---------------------------------------------------------------- teleop ship


def _ship_rows(r: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for case, c in r["cases"].items():
        for phase, times_key, ok_key in (("seed", "seed_time_to_goal_s", "seed_success"),
                                         ("rl", "time_to_goal_s", "success")):
            for run, (times, oks) in enumerate(zip(c.get(times_key, []), c.get(ok_key, []))):
                for i, (t, ok) in enumerate(zip(times, oks)):
                    # Reward is -1 per second and a failure is charged the rest of the cap
                    # (results.json "failure"), so a trial's return is minus its time to goal.
                    rows.append({"group": case, "run": run, "phase": phase, "trial": i + 1,
                                 "outcome": "success" if ok else "failure", "time_s": t, "return": -t,
                                 "k1_share": None, "supervisor_share": None})
    return rows


def _ship_metrics(r: dict[str, Any]) -> dict[str, dict[str, float]]:
    out = {}
    for case, c in r["cases"].items():
        s = c["summary"]
        w = min(100, r["trials"])
        out[case] = {f"mean_time_last_{w}_s": s[f"mean_time_last_{w}_s"],
                     f"mean_time_first_{w}_s": s[f"mean_time_first_{w}_s"],
                     "success_rate": s["success_rate"], f"success_rate_last_{w}": s[f"success_rate_last_{w}"],
                     "mean_cumulative_reward": s["mean_cumulative_reward"]}
    return out


def _ship_final(r: dict[str, Any], _name: str) -> tuple[str, dict[str, float]]:
    w = min(100, r["trials"])
    name = f"mean_time_last_{w}_s"
    return name, {case: m[name] for case, m in _ship_metrics(r).items()}


def _ship_curves(r: dict[str, Any]) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
    out = {}
    for case, c in r["cases"].items():
        t = np.array(c["time_to_goal_s"], float)  # (runs, trials): the cell's mean over its runs
        out[case] = {"time to goal [s], mean of the cell's runs": (np.arange(1, t.shape[1] + 1, dtype=float),
                                                                  t.mean(axis=0))}
    return out


@dataclass(frozen=True)
class Experiment:
    rows: Callable[[dict[str, Any]], list[dict[str, Any]]]
    metrics: Callable[[dict[str, Any]], dict[str, dict[str, float]]]
    final: Callable[[dict[str, Any], str], tuple[str, dict[str, float]]]
    """A cell's final metric per group, given :func:`final_metric_name`'s choice."""
    curves: Callable[[dict[str, Any]], dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]]


EXPERIMENTS = {"run": Experiment(_run_rows, _run_metrics, _run_final, _run_curves),
               "ship": Experiment(_ship_rows, _ship_metrics, _ship_final, _ship_curves)}


# ---------------------------------------------------------------- the sweep


def load(folder: Path) -> dict[str, Any]:
    return json.loads((folder / "results.json").read_text())


def final_metric(spec: SweepSpec, folder: Path) -> float | None:
    """A finished cell's final metric (its first group's), lower is better; None if undefined."""
    _, values = EXPERIMENTS[spec.experiment].final(load(folder), final_metric_name(spec))
    value = next(iter(values.values()), None)
    return None if value is None or not math.isfinite(value) else value


def final_metric_name(spec: SweepSpec) -> str:
    if spec.experiment == "run":
        if "eval-every" in spec.flags or "eval-every" in spec.grid:
            return "final_eval_ratio"
        # A supervisor that steps in only when needed is judged by how little it had to.
        if spec.flags.get("supervisor") == "intermittent" and "supervisor" not in spec.grid:
            return "last_fifth_supervisor_share"
        return "last_tenth_success_time_s"
    return "mean_time_last_100_s"


def bootstrap_ci(values: np.ndarray, *, resamples: int = 10_000, seed: int = 0) -> tuple[float, float]:
    """The 95 % percentile bootstrap interval of the mean of ``values`` (NaN dropped); a fixed
    seed, so the same cells give the same summary.json."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan")
    if v.size == 1:
        return float(v[0]), float(v[0])
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, size=(resamples, v.size))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(lo), float(hi)


def seed_axis(spec: SweepSpec) -> str | None:
    return "seed" if "seed" in spec.grid else None


def configurations(spec: SweepSpec) -> dict[str, list[Cell]]:
    """Cells grouped by every parameter but the seed: a configuration's cells are its seeds."""
    out: dict[str, list[Cell]] = {}
    for c in spec.cells:
        key = ",".join(f"{k}={v}" for k, v in c.params.items() if k != seed_axis(spec)) or "all"
        out.setdefault(key, []).append(c)
    return out


def _column_value(values: list[Any], v: Any) -> Any:
    """``v`` as its column holds it: one type per column (numbers mixed with ints are floats,
    anything else mixed is text, lists are their command-line text)."""
    if isinstance(v, list):
        return ",".join(map(str, v))
    kinds = {type(x) for x in values}
    if kinds == {int, float}:
        return float(v)
    if len(kinds) > 1:
        return str(v)
    return v


def _param_columns(spec: SweepSpec, cell: Cell) -> dict[str, Any]:
    cols: dict[str, Any] = {"cell": cell.id}
    for k, v in spec.flags.items():
        cols[k.replace("-", "_")] = _column_value([v], v)
    for k, v in cell.params.items():
        cols[k.replace("-", "_")] = _column_value(spec.grid[k], v)
    return cols


def table_rows(spec: SweepSpec, out: Path, walls: dict[str, float]) -> list[dict[str, Any]]:
    """Every finished cell's trials, one row each, with every parameter as a column."""
    rows = []
    exp = EXPERIMENTS[spec.experiment]
    for cell in spec.cells:
        folder = out / "cells" / cell.id
        if not (folder / "results.json").is_file():
            continue
        params = _param_columns(spec, cell)
        params["cell_wall_s"] = walls.get(cell.id)
        for row in exp.rows(load(folder)):
            rows.append({**params, **row})
    return rows


def summary(spec: SweepSpec, out: Path, walls: dict[str, float], complete: bool) -> dict[str, Any]:
    """summary.json: each configuration's metrics over its seeds (mean, 95 % bootstrap interval)."""
    exp = EXPERIMENTS[spec.experiment]
    configs = []
    for name, cells in configurations(spec).items():
        done = [c for c in cells if (out / "cells" / c.id / "results.json").is_file()]
        per_cell = {c.id: exp.metrics(load(out / "cells" / c.id)) for c in done}
        groups: dict[str, dict[str, Any]] = {}
        for cid, by_group in per_cell.items():
            for group, metrics in by_group.items():
                for metric, value in metrics.items():
                    groups.setdefault(group, {}).setdefault(metric, []).append(value)
        entry: dict[str, Any] = {"configuration": name,
                                 "params": {k: v for k, v in cells[0].params.items() if k != seed_axis(spec)},
                                 "cells": [c.id for c in done], "cells_missing": [c.id for c in cells if c not in done],
                                 "groups": {}}
        for group, metrics in groups.items():
            g = {}
            for metric, values in metrics.items():
                v = np.array(values, float)
                finite = v[np.isfinite(v)]
                lo, hi = bootstrap_ci(v)
                g[metric] = {"mean": float(finite.mean()) if finite.size else None,
                             "ci95": [None if math.isnan(lo) else lo, None if math.isnan(hi) else hi],
                             "n": int(finite.size), "values": [None if not math.isfinite(x) else float(x) for x in v]}
            entry["groups"][group] = g
        configs.append(entry)
    return {"experiment": spec.experiment, "spec": spec.source, "complete": complete,
            "cells": len(spec.cells), "cells_done": sum(len(c["cells"]) for c in configs),
            "final_metric": final_metric_name(spec), "flags": spec.flags, "grid": spec.grid,
            "interval": "95 % percentile bootstrap of the mean over a configuration's seeds "
                        "(10,000 resamples, generator seed 0); NaN (undefined) values left out, n says how many count",
            "cell_wall_s": walls, "configurations": configs}


def _band(y: np.ndarray, resamples: int = 1000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds (rows) per column and its 95 % bootstrap band (NaN ignored)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: NaN, drawn as gaps
        mean = np.nanmean(y, axis=0)
        if y.shape[0] < 2:
            return mean, mean, mean
        rng = np.random.default_rng(0)
        idx = rng.integers(0, y.shape[0], size=(resamples, y.shape[0]))
        means = np.nanmean(y[idx], axis=1)
        lo, hi = np.nanpercentile(means, [2.5, 97.5], axis=0)
    return mean, lo, hi


def plot(spec: SweepSpec, out: Path, summary_: dict[str, Any], path: Path) -> None:
    """sweep.png: learning curves per configuration (band: 95 % over seeds) and the final metric per configuration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    exp = EXPERIMENTS[spec.experiment]
    configs = configurations(spec)
    # curves[label][(config, group)] -> list of (x, y) per seed
    curves: dict[str, dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray]]]] = {}
    for name, cells in configs.items():
        for c in cells:
            folder = out / "cells" / c.id
            if not (folder / "results.json").is_file():
                continue
            for group, by_label in exp.curves(load(folder)).items():
                for label, xy in by_label.items():
                    curves.setdefault(label, {}).setdefault((name, group), []).append(xy)
    labels = list(curves)
    fig, axes = plt.subplots(1, len(labels) + 1, figsize=(5.2 * (len(labels) + 1), 4.6), constrained_layout=True,
                             squeeze=False)
    axes = axes[0]
    series = list(dict.fromkeys(k for by in curves.values() for k in by))  # configurations, then groups, as run
    color = {k: f"C{i % 10}" for i, k in enumerate(series)}
    for ax, label in zip(axes, labels):
        for key, seeds in curves[label].items():
            n = min(len(x) for x, _ in seeds)
            x = seeds[0][0][:n]
            y = np.array([s[1][:n] for s in seeds])
            mean, lo, hi = _band(y)
            tag = " ".join(p for p in key if p and p != "all") or "all"
            ax.fill_between(x, lo, hi, color=color[key], alpha=0.2, lw=0)
            ax.plot(x, mean, color=color[key], lw=1.3, label=f"{tag} ({len(seeds)} seeds)")
        if label == "actor alone / supervisor's time" and spec.experiment == "run":
            ax.axhline(0.85, color="k", ls=":", lw=1, label="0.85 of the supervisor's time")
        ax.set_xlabel("trial")
        ax.set_ylabel(label)
        ax.set_title("mean over seeds, 95 % bootstrap band", fontsize=9)
        handles = ax.get_legend_handles_labels()
        if len(handles[0]) <= 14:
            ax.legend(fontsize=7)
    ax = axes[-1]
    metric = summary_["final_metric"]
    ticks = []
    for i, key in enumerate(series):
        cfg = next(c for c in summary_["configurations"] if c["configuration"] == key[0])
        m = cfg["groups"].get(key[1], {}).get(metric)
        if m is None:
            continue
        vals = np.array([np.nan if v is None else v for v in m["values"]], float)
        ax.plot(np.full(vals.size, i) + np.linspace(-0.15, 0.15, vals.size), vals, ".", color=color[key], alpha=0.6)
        if m["mean"] is not None:
            lo, hi = m["ci95"]
            ax.errorbar([i], [m["mean"]], yerr=[[m["mean"] - lo], [hi - m["mean"]]], fmt="o", color="k", capsize=4)
        ticks.append((i, " ".join(p for p in key if p and p != "all") or "all"))
    if metric == "final_eval_ratio":
        ax.axhline(0.85, color="k", ls=":", lw=1)
    elif metric == "last_fifth_supervisor_share":
        ax.axhline(0.28, color="k", ls=":", lw=1, label="the README's 28 % (section 3's parameters, seed 0)")
        ax.legend(fontsize=7)
    ax.set_xticks([t for t, _ in ticks], [s for _, s in ticks], rotation=30, ha="right", fontsize=7)
    ax.set_xlim(-0.6, max(len(series), 1) - 0.4)
    ax.set_ylabel(metric)
    ax.set_title("final metric: seeds (dots), mean and 95 % interval", fontsize=9)
    fig.suptitle(f"teleop sweep {summary_['spec']}: {summary_['cells_done']} of {summary_['cells']} cells"
                 f"{'' if summary_['complete'] else ' (incomplete)'}", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_outputs(spec: SweepSpec, out: Path, *, complete: bool) -> dict[str, Any]:
    """Writes sweep.parquet, sweep.png and summary.json (last) as one set; returns the summary."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from teleop.headless import write_json
    from teleop.paths import write_files

    walls = {}
    for c in spec.cells:
        meta = out / "logs" / f"{c.id}.json"
        if meta.is_file() and (out / "cells" / c.id / "results.json").is_file():
            walls[c.id] = json.loads(meta.read_text())["wall_s"]
    rows = table_rows(spec, out, walls)
    table = pa.Table.from_pylist(rows) if rows else pa.table({"cell": pa.array([], pa.string())})
    summ = summary(spec, out, walls, complete)
    write_files({out / "sweep.parquet": lambda p: pq.write_table(table, p),
                 out / "sweep.png": lambda p: plot(spec, out, summ, p),
                 out / "summary.json": lambda p: write_json(p, summ)})
    return summ
