"""`teleop run` end to end in a subprocess, as a user runs it."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def teleop(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "teleop.cli", *args], cwd=cwd, capture_output=True, text=True, timeout=300
    )


def test_run_without_out_creates_the_default_directory(tmp_path):
    # argparse applies an option's type to a string default only: the default must be one.
    r = teleop("run", "--trials", "1", "--k", "0", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "out" / "run" / "results.json").read_text())["trials"][0]["outcome"] == "success"
    assert (tmp_path / "out" / "run" / "learning.png").stat().st_size > 0


def test_run_writes_results_and_figure_and_eval_reuses_the_learner(tmp_path):
    out = tmp_path / "out"
    learner = tmp_path / "learner.npz"
    r = teleop("run", "--trials", "3", "--slot", "middle", "--k", "0", "--seed", "1",
               "--out", str(out), "--save-learner", str(learner), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    results = json.loads((out / "results.json").read_text())
    assert [t["outcome"] for t in results["trials"]] == ["success"] * 3
    row = results["trials"][0]
    for key in ("slot", "outcome", "time_s", "steps", "mean_k", "supervisor_active_share", "return"):
        assert key in row
    assert row["slot"] == "middle" and row["mean_k"] == 0.0 and row["supervisor_active_share"] == 1.0
    assert set(results["supervisor_time_s"]) == {"upper", "middle", "lower"}
    assert results["parameters"]["session"]["seed"] == 1
    assert (out / "learning.png").stat().st_size > 10_000
    r = teleop("run", "--eval", "--load-learner", str(learner), "--slot", "middle", "--trials", "1",
               "--out", str(tmp_path / "eval"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    ev = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert ev["eval"] is True and ev["trials"][0]["supervisor_active_share"] == 0.0


def test_replayed_supervisor_starts_with_the_recorded_slot_seed_and_parameters(tmp_path):
    # A person's (here: the scripted) session turned into a headless test needs no
    # --slot, --seed or learner flags: they come from the recording, and the outcomes repeat.
    rec = tmp_path / "s.mcap"
    r = teleop("run", "--trials", "2", "--slot", "lower", "--seed", "4", "--lam", "1", "--record", str(rec),
               "--out", str(tmp_path / "a"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = teleop("run", "--supervisor", f"replay:{rec}", "--trials", "2", "--out", str(tmp_path / "b"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "slot lower, seed 4, the other session parameters as recorded" in r.stderr
    a, b = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("a", "b"))
    assert [(t["slot"], t["outcome"], t["steps"]) for t in b["trials"]] == \
        [(t["slot"], t["outcome"], t["steps"]) for t in a["trials"]] == [("lower", "success", t["steps"]) for t in a["trials"]]
    assert b["parameters"]["session"]["seed"] == 4 and b["parameters"]["session"]["lam"] == 1.0


@pytest.mark.parametrize(
    "args, words",
    [
        (["--slot", "attic"], "invalid choice"),
        (["--k", "1.5"], "[0, 1]"),
        (["--k", "nan"], "[0, 1]"),
        (["--trials", "0"], "positive integer"),
        (["--model", "missing.xml"], "no such file"),
        (["--model", "bad.xml"], "cannot load model"),
        (["--supervisor", "wizard"], "unknown supervisor"),
        (["--load-learner", "bad.xml"], "learner"),
        (["--out", "/proc/forbidden"], "cannot write"),
        (["--sigma", "0.01,0.01"], "three numbers"),
        (["--sigma", "0.01,-1,0"], ">= 0"),
        (["--stall-cut", "2"], "[0, 1]"),
        (["--actor-delta-clip", "-5"], ">= 0"),
        (["--eval-every", "0"], "positive integer"),
    ],
)
def test_bad_input_is_one_line_and_nonzero(tmp_path, args, words):
    (tmp_path / "bad.xml").write_text("<mujoco><worldbody><geom type='sphere' size='x'/></worldbody></mujoco>")
    r = teleop("run", "--trials", "1", "--out", str(tmp_path / "o"), *args, cwd=tmp_path)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert words in lines[0]


def test_eval_every_reports_the_actor_alone_as_eval_would(tmp_path):
    out, learner = tmp_path / "out", tmp_path / "l.npz"
    r = teleop("run", "--trials", "4", "--k", "0", "--seed", "2", "--eval-every", "2", "--out", str(out),
               "--save-learner", str(learner), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "actor alone after trial 4" in r.stdout
    evals = json.loads((out / "results.json").read_text())["evaluations"]
    assert [e["after_trial"] for e in evals] == [2, 4]
    r = teleop("run", "--eval", "--load-learner", str(learner), "--trials", "1", "--seed", "2",
               "--out", str(tmp_path / "eval"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    alone = json.loads((tmp_path / "eval" / "results.json").read_text())["trials"][0]
    assert (evals[-1]["outcome"], evals[-1]["time_s"]) == (alone["outcome"], alone["time_s"])

