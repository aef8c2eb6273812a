"""`teleop sweep`: specs refused before any work, cells identical to the commands they stand
for, resume, a killed worker retried, Ctrl-C, and a Ray cluster joined by address.

One embedded Ray serves the in-process tests (its start-up costs seconds); the
Ctrl-C and cluster tests run the command in a subprocess, as a user does.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq  # the sweep extra; the test extra installs it
import pytest
import ray

from teleop.cli import main as teleop

RUN_SPEC = """
experiment = "run"
[flags]
trials = 3
eval-every = 2
td-scale = 0.5
sigma = [0.0075, 0.0075, 0.02]
[grid]
slot = ["upper", "lower"]
seed = { start = 0, count = 2 }
"""

SHIP_SPEC = """
experiment = "ship"
[flags]
runs = 2
trials = 30
cases = "sac,two_phase"
[grid]
seed = [0, 3]
"""


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def argv_of(cell_dir: Path) -> list[str]:
    return json.loads((cell_dir.parent.parent / "logs" / f"{cell_dir.name}.json").read_text())["argv"]


@pytest.fixture(scope="module", autouse=True)
def _ray_down_at_the_end():
    yield
    ray.shutdown()


@pytest.fixture
def shared_ray():
    """One embedded Ray for the tests of this file (started by the first that needs it)."""
    if not ray.is_initialized():
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)


# ---------------------------------------------------------------- refused before any work


BAD = [
    ('experiment = "gym"\n', "experiment", "unknown experiment 'gym'"),
    ('experiment = "run"\n[grid]\nfoo = [1, 2]\n', "grid.foo", "teleop run has no flag --foo"),
    ('experiment = "ship"\n[flags]\ntrails = 3\n', "flags.trails", "teleop ship has no flag --trails"),
    ('experiment = "run"\n[grid]\nslot = []\n', "grid.slot", "empty axis"),
    ('experiment = "run"\n[grid]\nseed = { start = 0, count = 0 }\n', "grid.seed", "empty axis"),
    ('experiment = "run"\n[grid]\nlam = [0.5, 2]\n', "grid.lam (cell lam=2)", "expected a number in [0, 1], got 2"),
    ('experiment = "run"\n[grid]\nslot = ["upper", "side"]\n', "grid.slot (cell slot=side)", "invalid choice: 'side'"),
    ('experiment = "run"\n[flags]\ntrials = true\n', "flags.trials", "expected one argument"),
    ('experiment = "ship"\n[flags]\ncases = "sac,bogus"\n', "flags.cases", "unknown case 'bogus'"),
    ('experiment = "run"\n[flags]\neval = true\nlam = 0.5\n', "flags.lam", "--lam does not apply with --eval"),
    ('experiment = "run"\n[flags]\nsupervisor = "nobody"\n', "flags.supervisor", "unknown supervisor 'nobody'"),
    ('experiment = "run"\n[flags]\nout = "x"\n', "flags.out", "a sweep cannot set --out"),
    ('experiment = "run"\n[flags]\nseed = 1\n[grid]\nseed = [1, 2]\n', "grid.seed", "also set in [flags]"),
    ('experiment = "run"\nflag = 1\n', "flag", "unknown key"),
    ('experiment = "run"\n[grid\n', "not valid TOML", ""),
]


@pytest.mark.parametrize("text,key,why", BAD, ids=[b[1] + ":" + b[2][:20] for b in BAD])
def test_a_bad_spec_is_one_line_naming_its_key_before_any_work(tmp_path, capsys, text, key, why):
    spec = write(tmp_path / "bad.toml", text)
    out = tmp_path / "out"
    assert teleop(["sweep", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert f"{spec}: {key}" in err and why in err, err
    assert not out.exists()  # nothing started


def test_a_missing_spec_and_a_bad_address_are_one_line(tmp_path, capsys):
    assert teleop(["sweep", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "none.toml" in capsys.readouterr().err
    spec = write(tmp_path / "s.toml", RUN_SPEC)
    assert teleop(["sweep", str(spec), "--address", "not an address", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert teleop(["sweep", str(spec), "--address", f"127.0.0.1:{_free_port()}", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "no Ray head answers there" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_without_ray_it_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a))
    spec = write(tmp_path / "s.toml", RUN_SPEC)
    assert teleop(["sweep", str(spec), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install -e '.[sweep]'" in err


def test_bench_sweep_times_each_worker_count_apart_from_rays_start_up():
    from teleop.sweep.bench import bench_sweep

    ray.shutdown()  # it starts a Ray of its own per worker count
    b = bench_sweep(workers=(1, 2), trials=1, seeds=1)
    assert b["cells"] == 2 and b["identical"] == {1: 2, 2: 2}
    for n in (1, 2):
        r = b["runs"][n]
        assert r["wall_s"] > 0 and r["ray_start_s"] > 0 and r["mean_cell_s"] > 0
    assert not ray.is_initialized()


# ---------------------------------------------------------------- cells are the commands


def test_every_cell_is_byte_identical_to_its_command_and_the_outputs_hold_every_trial(tmp_path, shared_ray, capsys):
    spec = write(tmp_path / "run.toml", RUN_SPEC)
    out = tmp_path / "sweep"
    assert teleop(["sweep", str(spec), "--out", str(out), "--workers", "2"]) == 0, capsys.readouterr().err
    cells = sorted((out / "cells").iterdir())
    assert [c.name for c in cells] == ["slot=lower,seed=0", "slot=lower,seed=1", "slot=upper,seed=0",
                                       "slot=upper,seed=1"]
    for cell in cells[::3]:  # two of them, direct, as a user types them
        direct = tmp_path / f"direct-{cell.name}"
        assert teleop([*argv_of(cell), "--out", str(direct)]) == 0
        assert (cell / "results.json").read_bytes() == (direct / "results.json").read_bytes()
    assert argv_of(cells[0]) == ["run", "--trials", "3", "--eval-every", "2", "--td-scale", "0.5",
                                 "--sigma", "0.0075,0.0075,0.02", "--slot", "lower", "--seed", "0"]

    table = pq.read_table(out / "sweep.parquet").to_pylist()
    assert len(table) == 4 * 3  # cells x trials, once each
    assert {(r["cell"], r["trial"]) for r in table} == {(c.name, t) for c in cells for t in (1, 2, 3)}
    row = table[0]
    for column in ("slot", "seed", "trials", "eval_every", "td_scale", "sigma", "outcome", "time_s", "return",
                   "k1_share", "supervisor_share", "eval_ratio_to_supervisor", "cell_wall_s"):
        assert column in row, column
    assert row["seed"] in (0, 1) and isinstance(row["seed"], int)
    results = json.loads((out / "cells" / row["cell"] / "results.json").read_text())
    assert row["time_s"] == results["trials"][row["trial"] - 1]["time_s"]
    evaluated = [r for r in table if r["eval_outcome"] is not None]
    assert sorted({r["trial"] for r in evaluated}) == [2, 3]  # every 2 trials and after the last

    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and summary["final_metric"] == "final_eval_ratio"
    assert [c["configuration"] for c in summary["configurations"]] == ["slot=upper", "slot=lower"]
    for c in summary["configurations"]:
        m = c["groups"][""]["success_rate"]
        assert m["n"] == 2 and m["ci95"][0] <= m["mean"] <= m["ci95"][1]
        times = c["groups"][""]["mean_success_time_s"]
        assert times["mean"] == pytest.approx(np.mean(times["values"]))
    import matplotlib.image

    assert matplotlib.image.imread(out / "sweep.png").shape[1] > 1000  # curves and the comparison panel


def test_a_ship_cell_is_byte_identical_to_teleop_ship(tmp_path, shared_ray, capsys):
    spec = write(tmp_path / "ship.toml", SHIP_SPEC)
    out = tmp_path / "sweep"
    assert teleop(["sweep", str(spec), "--out", str(out)]) == 0, capsys.readouterr().err
    cell = out / "cells" / "seed=3"
    direct = tmp_path / "direct"
    assert teleop(["ship", "--runs", "2", "--trials", "30", "--cases", "sac,two_phase", "--seed", "3",
                   "--out", str(direct)]) == 0
    assert (cell / "results.json").read_bytes() == (direct / "results.json").read_bytes()
    rows = pq.read_table(out / "sweep.parquet").to_pylist()
    # per seed: sac 2 runs x 30 trials, two_phase 2 x 30 RL trials + 2 x 1000 seed trials
    assert len(rows) == 2 * (60 + 60 + 2000)
    summary = json.loads((out / "summary.json").read_text())
    groups = summary["configurations"][0]["groups"]
    assert set(groups) == {"sac", "two_phase"} and groups["sac"]["mean_time_last_30_s"]["n"] == 2


def test_resume_recomputes_nothing_that_finished(tmp_path, shared_ray, capsys):
    spec = write(tmp_path / "run.toml", RUN_SPEC.replace("trials = 3", "trials = 1").replace("eval-every = 2\n", ""))
    out = tmp_path / "sweep"
    assert teleop(["sweep", str(spec), "--out", str(out)]) == 0
    capsys.readouterr()
    assert teleop(["sweep", str(spec), "--out", str(out)]) == 2  # not without --resume
    assert "--resume continues it" in capsys.readouterr().err
    lost = out / "cells" / "slot=lower,seed=1" / "results.json"
    lost.unlink()
    kept = {p: p.stat().st_mtime_ns for p in (out / "cells").glob("*/results.json")}
    assert teleop(["sweep", str(spec), "--out", str(out), "--resume"]) == 0
    assert "1 run in" in capsys.readouterr().out and lost.is_file()
    assert all(p.stat().st_mtime_ns == t for p, t in kept.items())
    assert teleop(["sweep", str(spec), "--out", str(out), "--resume"]) == 0  # all done: nothing runs
    assert "0 run in" in capsys.readouterr().out
    other = write(tmp_path / "other.toml", RUN_SPEC)
    assert teleop(["sweep", str(other), "--out", str(out), "--resume"]) == 2
    assert "holds a different sweep" in capsys.readouterr().err


def test_a_worker_killed_mid_cell_is_retried_and_nothing_is_lost_or_duplicated(tmp_path, shared_ray):
    from teleop.cli.sweep import check_cells
    from teleop.sweep import engine, results
    from teleop.sweep.spec import spec_from_dict

    spec = spec_from_dict({"experiment": "run", "flags": {"trials": 8}, "grid": {"seed": [0, 1, 2]}}, "kill")
    out = tmp_path / "sweep"
    check_cells(spec, out)
    killed: dict[str, int] = {}

    def on_update(state):
        for cell, s in state.items():
            if not killed and s["done"] >= 2 and s["done"] < s["total"]:  # mid-cell
                killed[cell] = s["pid"]
                os.kill(s["pid"], signal.SIGKILL)

    report = engine.run_sweep(engine.SweepConfig(spec=spec, out=out, workers=2, progress=False), teleop,
                              on_update=on_update)
    assert killed, "no cell was seen mid-way"
    (cell, pid), = killed.items()
    assert report.attempts[cell] == 2 and not report.failed
    assert sorted(report.computed) == sorted(c.id for c in spec.cells)
    direct = tmp_path / "direct"
    assert teleop([*next(c for c in spec.cells if c.id == cell).argv, "--out", str(direct)]) == 0
    assert (out / "cells" / cell / "results.json").read_bytes() == (direct / "results.json").read_bytes()
    results.write_outputs(spec, out, complete=True)
    rows = pq.read_table(out / "sweep.parquet").to_pylist()
    assert sorted((r["cell"], r["trial"]) for r in rows) == sorted((c.id, t) for c in spec.cells for t in range(1, 9))
    assert not list((out / "cells").glob("*/.*"))  # no temporary file left behind


# ---------------------------------------------------------------- as a user runs it


def _cli(*args, cwd, **kw):
    return subprocess.Popen([sys.executable, "-m", "teleop.cli", *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, **kw)


def _session_alive(sid: int) -> list[str]:
    """Processes of the session ``sid`` (Ray's workers have process groups of their own)."""
    ps = subprocess.run(["ps", "-eo", "sid=,pid=,args="], capture_output=True, text=True).stdout
    return [ln for ln in ps.splitlines() if ln.split()[0] == str(sid)]


def test_ctrl_c_stops_cleanly_keeps_finished_cells_and_resume_finishes(tmp_path, shared_ray, capsys):
    spec = write(tmp_path / "run.toml", RUN_SPEC.replace("trials = 3", "trials = 4").replace("eval-every = 2\n", ""))
    out = tmp_path / "sweep"
    p = _cli("sweep", str(spec), "--out", str(out), "--workers", "1", cwd=tmp_path)
    deadline = time.monotonic() + 120
    while not list((out / "cells").glob("*/results.json")):
        assert p.poll() is None and time.monotonic() < deadline, p.communicate()
        time.sleep(0.1)
    os.killpg(p.pid, signal.SIGINT)  # as Ctrl-C does: the terminal's whole foreground group
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err and "--resume continues" in err
    time.sleep(1)
    assert not _session_alive(p.pid), "Ray's processes outlived the sweep"
    done = {c: c.stat().st_mtime_ns for c in (out / "cells").glob("*/results.json")}
    assert 1 <= len(done) < 4
    assert not json.loads((out / "summary.json").read_text())["complete"]
    assert teleop(["sweep", str(spec), "--out", str(out), "--resume"]) == 0
    assert f"{4 - len(done)} run in" in capsys.readouterr().out
    assert all(c.stat().st_mtime_ns == t for c, t in done.items())
    assert json.loads((out / "summary.json").read_text())["complete"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_sweep_joins_a_ray_cluster_by_address(tmp_path):
    port = _free_port()
    ray_cli = Path(sys.executable).parent / "ray"
    temp = Path(tempfile.gettempdir()) / f"teleop-ray-{os.getpid()}"  # Ray's socket paths must stay short
    head = subprocess.Popen([str(ray_cli), "start", "--head", "--port", str(port), "--num-cpus", "2",
                             "--temp-dir", str(temp), "--include-dashboard", "false", "--disable-usage-stats",
                             "--block"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 90
        while True:
            assert head.poll() is None, head.communicate()[1]
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            assert time.monotonic() < deadline, "the Ray head did not come up"
            time.sleep(0.3)
        spec = write(tmp_path / "run.toml", RUN_SPEC.replace("trials = 3", "trials = 1")
                     .replace("eval-every = 2\n", "").replace('["upper", "lower"]', '["upper"]'))
        out = tmp_path / "sweep"
        p = _cli("sweep", str(spec), "--address", f"127.0.0.1:{port}", "--out", str(out), cwd=tmp_path)
        stdout, err = p.communicate(timeout=240)
        assert p.returncode == 0, err
        assert "2 cells: 2 run in" in stdout and "on 2 workers" in stdout
        assert len(pq.read_table(out / "sweep.parquet")) == 2
        # It joined the head, not a Ray of its own: the head's session holds the cells' worker logs.
        assert list(temp.glob("session_*/logs/worker-*")), "no worker of the head ran"
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        try:
            head.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
            head.wait()
        time.sleep(1)
        for line in _session_alive(head.pid):
            os.kill(int(line.split()[1]), signal.SIGKILL)
        shutil.rmtree(temp, ignore_errors=True)


@pytest.mark.parametrize("path", sorted((Path(__file__).parent.parent / "sweeps").glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_spec_passes_the_checks_a_sweep_makes_before_any_work(path: Path, tmp_path: Path) -> None:
    """The specs the docs cite as the way to regenerate their tables must at least start."""
    from teleop.cli.sweep import check_cells
    from teleop.sweep.spec import load_spec

    spec = load_spec(path)
    assert spec.cells
    check_cells(spec, tmp_path / "out")


def test_an_intermittent_supervisors_sweep_is_judged_by_its_share_of_the_last_fifth(tmp_path: Path) -> None:
    """The hidden-target rows: the final metric is the supervisor's share of the last 20 of 100
    trials, and the figure gets a curve of that share (a scripted supervisor's, always 1, does not)."""
    from teleop.sweep import results
    from teleop.sweep.spec import spec_from_dict

    hidden = spec_from_dict({"experiment": "run", "flags": {"supervisor": "intermittent", "trials": 100},
                             "grid": {"seed": [0, 1]}})
    assert results.final_metric_name(hidden) == "last_fifth_supervisor_share"
    assert results.final_metric_name(spec_from_dict({"experiment": "run", "grid": {"seed": [0]}})) == \
        "last_tenth_success_time_s"
    shares = [0.9] * 80 + [0.2] * 10 + [0.4] * 10
    trials = [{"trial": i + 1, "slot": "upper", "outcome": "success", "time_s": 10.0, "steps": 200, "return": -200.0,
               "k1_share": 1 - s, "mean_k": 1 - s, "supervisor_active_share": s} for i, s in enumerate(shares)]
    cell = tmp_path / "cell"
    cell.mkdir()
    (cell / "results.json").write_text(json.dumps({
        "supervisor": "intermittent", "trials": trials, "evaluations": [],
        "summary": {"success_rate": 1.0, "mean_success_time_s": 10.0, "mean_supervisor_share": float(np.mean(shares)),
                    "mean_k1_share": 1 - float(np.mean(shares))}}))
    assert results.final_metric(hidden, cell) == pytest.approx(0.3)
    curves = results.EXPERIMENTS["run"].curves(results.load(cell))[""]
    assert curves["supervisor's share of steps"][1].tolist() == shares
    for t in trials:
        t["supervisor_active_share"] = 1.0
    (cell / "results.json").write_text(json.dumps({"supervisor": "scripted", "trials": trials, "evaluations": [],
                                                   "summary": {"success_rate": 1.0, "mean_success_time_s": 10.0,
                                                               "mean_supervisor_share": 1.0, "mean_k1_share": 0.0}}))
    assert "supervisor's share of steps" not in results.EXPERIMENTS["run"].curves(results.load(cell))[""]
