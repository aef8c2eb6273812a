"""`teleop run` end to end in a subprocess, as a user runs it."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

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
    assert b["parameters"]["session"]["seed"] == 4 and b["parameters"]["learner"]["lam"] == 1.0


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
        (["--td-anneal", "150,300"], "expected START,END,FACTOR or off"),
        (["--td-anneal", "300,150,0.3"], "START < END"),
        (["--td-anneal", "150,300,2"], "[0, 1]"),
        (["--eval-every", "0"], "positive integer"),
        (["--seed", "-1"], "integer >= 0"),
        (["--save-learner", "/proc/forbidden.npz"], "cannot write to '/proc/forbidden.npz'"),
        (["--save-learner", "."], "is a directory"),
        (["--load-learner", "."], "is a directory"),
        (["--load-learner", "notes.txt"], "not a teleop learner file (not an .npz archive)"),
        (["--model", "tiny.xml"], "tiny.xml' is not a peg-insertion scene: it has no site 'gripper'"),
        (["--critic-init", "-1e400"], "expected a finite number, got -1e400"),  # a value, not an option
        # Saving a learner never destroys a recording (the one being written, or any other).
        (["--save-learner", "rec.mcap"], "will not replace 'rec.mcap': it is an MCAP recording"),
        (["--record", "same.mcap", "--save-learner", "same.mcap"], "name the same file"),
        (["--record", ""], "give a file name (or a folder) for the recording"),
        (["--model", "notes.txt"], "an MJCF scene is read from a file named *.xml, not *.txt"),
        # An abbreviation is a typo, not a guess at the flag meant.
        (["--trial", "3"], "teleop run: error: unrecognized arguments: --trial 3"),
        # --eval is the actor alone: flags for the supervisor or the learning would be ignored.
        (["--eval", "--k", "0.5"], "--k does not apply with --eval"),
        (["--eval", "--supervisor", "intermittent"], "--supervisor does not apply with --eval"),
        (["--eval", "--sigma", "0.01,0.01,0"], "--sigma does not apply with --eval"),
    ],
)
def test_bad_input_is_one_line_and_nonzero(tmp_path, args, words):
    (tmp_path / "rec.mcap").write_bytes(b"\x89MCAP0\r\n a recording")
    (tmp_path / "bad.xml").write_text("<mujoco><worldbody><geom type='sphere' size='x'/></worldbody></mujoco>")
    (tmp_path / "tiny.xml").write_text("<mujoco><worldbody><geom type='sphere' size='0.1'/></worldbody></mujoco>")
    (tmp_path / "notes.txt").write_text("not a learner\n")
    r = teleop("run", "--trials", "1", "--out", str(tmp_path / "o"), *args, cwd=tmp_path)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert words in lines[0]
    assert "%|" not in r.stderr  # refused before the first trial, not after the run
    assert not (tmp_path / "o").exists()  # and no empty output folder left behind
    assert (tmp_path / "rec.mcap").read_bytes() == b"\x89MCAP0\r\n a recording"
    assert not (tmp_path / "same.mcap").exists()


@pytest.mark.parametrize("args, words", [
    (["replay", "x.mcap", "--port", "8000"], "teleop replay: error: --port only applies with --serve"),
    (["replay", "x.mcap", "--serve", "--jobs", "2"], "--jobs only applies with --verify"),
    (["inspect", "x.mcap", "--verify"], "teleop inspect: error: unrecognized arguments: --verify (see 'teleop inspect --help')"),
    (["train", "x.mcap", "--save-learner", "rec.mcap"], "will not replace 'rec.mcap'"),
])
def test_flags_that_do_not_apply_are_refused_by_their_command(tmp_path, args, words):
    (tmp_path / "rec.mcap").write_bytes(b"\x89MCAP0\r\n a recording")
    r = teleop(*args, cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and words in r.stderr


def test_replayed_supervisor_runs_the_recorded_trials_and_says_what_differs(tmp_path):
    rec = tmp_path / "s.mcap"
    r = teleop("run", "--trials", "2", "--slot", "random", "--seed", "5", "--record", str(rec),
               "--out", str(tmp_path / "a"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert f"recording -> {rec}" in r.stdout  # where it went, also for a folder
    a = json.loads((tmp_path / "a" / "results.json").read_text())
    slots = [t["slot"] for t in a["trials"]]
    # No --trials: the recording's trials, each at its recorded slot.
    r = teleop("run", "--supervisor", f"replay:{rec}", "--out", str(tmp_path / "b"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    b = json.loads((tmp_path / "b" / "results.json").read_text())
    assert [(t["slot"], t["outcome"]) for t in b["trials"]] == [(t["slot"], t["outcome"]) for t in a["trials"]]
    if len(set(slots)) > 1:
        assert f"slots {', '.join(slots)}" in r.stderr
    # More trials than it holds: said, as is another model.
    scene = tmp_path / "m"
    assert teleop("inspect", str(rec), "--extract-model", str(scene), cwd=tmp_path).returncode == 0
    (scene / "scene.xml").write_text((scene / "scene.xml").read_text().replace('impratio="10"', 'impratio="9"'))
    r = teleop("run", "--supervisor", f"replay:{rec}", "--trials", "3", "--model", str(scene / "scene.xml"),
               "--out", str(tmp_path / "c"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "holds 2 trials; trial 3 runs without a supervisor" in r.stderr
    assert "was recorded with another model than" in r.stderr and "outcomes may differ" in r.stderr


def test_a_port_in_use_is_said_and_the_next_free_one_served(tmp_path):
    import socket

    from web.serving import serve

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        said: list[str] = []
        assert serve(port=port, until=lambda: True, out=said.append) == 0
    assert any(f"port {port} is in use; serving on" in line for line in said), said


def test_negative_values_in_any_notation_are_values(tmp_path):
    r = teleop("run", "--trials", "1", "--k", "0", "--critic-init", "-1.5e2", "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "o" / "results.json").read_text())["parameters"]["learner"]["critic_init"] == -150.0
    r = teleop("run", "--trials", "1", "--sigma", "-1,0,0", cwd=tmp_path)
    assert r.returncode == 2 and "expected a number >= 0, got -1" in r.stderr  # not "expected one argument"


def _read_until(proc: subprocess.Popen, marker: bytes, timeout: float) -> bytes:
    """What ``proc`` wrote to stderr up to and including ``marker`` (the test fails after ``timeout`` [s])."""
    import os
    import select

    got, deadline = b"", time.monotonic() + timeout
    fd = proc.stderr.fileno()
    while marker not in got:
        left = deadline - time.monotonic()
        assert left > 0 and proc.poll() is None, got.decode(errors="replace")
        if select.select([fd], [], [], min(left, 1.0))[0]:
            got += os.read(fd, 65536)
    return got


def test_results_and_figure_are_replaced_together(tmp_path):
    """A run's results.json and learning.png are one set: an interrupted run leaves the old pair."""
    out = tmp_path / "o"
    r = teleop("run", "--trials", "1", "--k", "0", "--seed", "1", "--out", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert set(before) == {"results.json", "learning.png"}
    proc = subprocess.Popen([sys.executable, "-m", "teleop.cli", "run", "--trials", "2000", "--seed", "2",
                             "--out", str(out)], cwd=tmp_path, stderr=subprocess.PIPE)
    # Interrupt once the run has really started (its first trial is on the progress bar),
    # not after a guess at how long imports and numba's first compile take.
    err = _read_until(proc, b"1/2000", timeout=120)
    proc.send_signal(signal.SIGINT)
    _, rest = proc.communicate(timeout=60)
    err = (err + rest).decode()
    assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err, err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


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



def test_write_together_keeps_the_old_set_when_one_file_fails(tmp_path):
    from teleop.paths import write_together

    (tmp_path / "results.json").write_text("old results")
    (tmp_path / "fig.png").write_text("old figure")

    def broken(path):
        path.write_text("half a fig")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_together(tmp_path, {"results.json": lambda p: p.write_text("new results"), "fig.png": broken})
    assert {p.name: p.read_text() for p in tmp_path.iterdir()} == {"results.json": "old results", "fig.png": "old figure"}
    write_together(tmp_path / "new", {"results.json": lambda p: p.write_text("new"), "fig.png": lambda p: p.write_text("f")})
    assert {p.name: p.read_text() for p in (tmp_path / "new").iterdir()} == {"results.json": "new", "fig.png": "f"}


@pytest.mark.parametrize("args, words", [
    (["serve", "--host", "999.1.1.1", "--port", "0"], "cannot serve on host '999.1.1.1'"),
    (["serve", "--host", "192.0.2.1", "--port", "0"], "not an address of this machine"),  # TEST-NET-1
    (["serve", "--port", "99999"], "port number 0..65535, got 99999"),
    (["replay", "missing.mcap", "--serve", "--port", "-1"], "port number 0..65535, got -1"),
])
def test_a_server_that_cannot_listen_fails_at_once(tmp_path, args, words):
    # viser retries a failed bind on the next port forever: this would hang, not fail.
    r = teleop(*args, cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert words in r.stderr.strip().splitlines()[-1]


def test_bench_web_without_playwright_says_what_to_install(monkeypatch, capsys):
    import importlib.util

    from teleop.cli import main

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "playwright" else real(name, *a))
    assert main(["bench", "web"]) == 2
    assert "pip install -e '.[test]'" in capsys.readouterr().err


def test_a_loaded_learner_keeps_its_parameters_and_run_checks_the_save_before_work(tmp_path, capsys):
    from teleop.cli import main
    from teleop.errors import ConfigError
    from teleop.headless import RunConfig, run
    from teleop.session import SessionConfig

    learner = tmp_path / "l.npz"
    assert main(["run", "--trials", "1", "--k", "0", "--save-learner", str(learner), "--out", str(tmp_path / "a")]) == 0
    # results.json would have reported 0.5 while learning used the learner's 0.05.
    assert main(["run", "--trials", "1", "--load-learner", str(learner), "--td-scale", "0.5",
                 "--out", str(tmp_path / "b")]) == 2
    assert "--td-scale does not apply with --load-learner" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()
    # From Python too, a save that would be refused is refused before the first trial.
    rec = tmp_path / "rec.mcap"
    rec.write_bytes(b"\x89MCAP0\r\n a recording")
    trials: list = []
    with pytest.raises(ConfigError, match="will not replace"):
        run(RunConfig(session=SessionConfig(), trials=1, save_learner=rec), progress=False,
            on_trial=trials.append)
    assert trials == [] and rec.read_bytes() == b"\x89MCAP0\r\n a recording"


def test_footnote_2_is_selectable_in_run(tmp_path):
    """Issue: footnote 2's stochastic k was implemented but no command could select it."""
    r = teleop("run", "--trials", "2", "--k", "0.5", "--seed", "4", "--stochastic-k", "--out", str(tmp_path / "o"),
               cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    d = json.loads((tmp_path / "o" / "results.json").read_text())
    assert d["parameters"]["session"]["stochastic_k"] is True
    # Each step's k is 0 or 1 drawn with probability 0.5: the mean is near 0.5, never a blend.
    assert all(0.3 < t["mean_k"] < 0.7 and 0.3 < t["k1_share"] < 0.7 for t in d["trials"])
    r = teleop("run", "--eval", "--stochastic-k", "--trials", "1", "--out", str(tmp_path / "e"), cwd=tmp_path)
    assert r.returncode == 2 and "--stochastic-k does not apply with --eval" in r.stderr


def test_k_trust_selects_the_trust_gain_and_an_intervention_takes_over(tmp_path):
    r = teleop("run", "--trials", "2", "--k", "trust", "--out", str(tmp_path / "a"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    results = json.loads((tmp_path / "a" / "results.json").read_text())
    assert results["parameters"]["setup"]["trust"] == {"rise": 0.02, "fall": 0.5, "histogram": True}
    assert results["parameters"]["session"]["supervisor_min_weight"] == 0.0  # the scripted supervisor blends
    assert results["trials"][0]["mean_k"] == 0.0 and results["trials"][1]["mean_k"] > 0.0
    r = teleop("run", "--trials", "1", "--k", "trust", "--supervisor", "intermittent", "--out", str(tmp_path / "b"),
               cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    results = json.loads((tmp_path / "b" / "results.json").read_text())
    assert results["parameters"]["session"]["supervisor_min_weight"] == 1.0
    default = json.loads((tmp_path / "a" / "results.json").read_text())
    assert default["parameters"]["session"]["k"] == "auto"
    r = teleop("run", "--trials", "1", "--k", "trusted", cwd=tmp_path)
    assert r.returncode == 2 and "trust" in r.stderr and "Traceback" not in r.stderr


def test_run_defaults_are_the_beat_the_supervisor_recipe_and_paper_restores_section_3(tmp_path):
    from dataclasses import asdict

    from teleop.headless import HIDDEN_SETUP, RUN_SETUP
    from teleop.supervisors import PAPER_SCRIPTED, ScriptedConfig
    from teleop.tasks.peg import PEG_LEARNER

    r = teleop("run", "--trials", "1", "--out", str(tmp_path / "a"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    p = json.loads((tmp_path / "a" / "results.json").read_text())["parameters"]
    assert p["setup"]["trust"] is not None and p["session"]["k"] == "auto"  # --k trust
    assert p["setup"]["stall"]["cut"] == RUN_SETUP.stall.cut == 1.0
    for name in ("lam", "td_scale", "actor_delta_clip"):
        assert p["learner"][name] == getattr(RUN_SETUP.learner, name) != getattr(PEG_LEARNER, name)
    assert tuple(p["learner"]["td_anneal"]) == RUN_SETUP.learner.td_anneal and PEG_LEARNER.td_anneal is None
    r = teleop("run", "--trials", "1", "--td-anneal", "off", "--out", str(tmp_path / "e"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    p = json.loads((tmp_path / "e" / "results.json").read_text())["parameters"]
    assert p["learner"]["td_anneal"] is None and p["learner"]["td_scale"] == RUN_SETUP.learner.td_scale
    assert p["scripted_supervisor"] == asdict(ScriptedConfig()) != asdict(PAPER_SCRIPTED)
    r = teleop("run", "--trials", "1", "--paper", "--lam", "0.9", "--out", str(tmp_path / "b"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    p = json.loads((tmp_path / "b" / "results.json").read_text())["parameters"]
    assert p["setup"]["trust"] is None and p["setup"]["stall"]["cut"] == 0.0 and p["session"]["k"] == "auto"
    assert p["learner"]["lam"] == 0.9 and p["learner"]["td_scale"] == PEG_LEARNER.td_scale  # flags still apply
    assert p["learner"]["td_anneal"] is None
    assert list(p["learner"]["sigma"]) == list(PEG_LEARNER.sigma)
    assert p["scripted_supervisor"] == asdict(PAPER_SCRIPTED)  # the supervisor as it was, too
    # The recipe is the scripted supervisor's: an intermittent one gets section 3's parameters, and
    # --paper the supervisor as it was inside it.
    r = teleop("run", "--trials", "1", "--supervisor", "intermittent", "--out", str(tmp_path / "c"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    p = json.loads((tmp_path / "c" / "results.json").read_text())["parameters"]
    assert p["setup"]["trust"] is None and p["setup"]["stall"]["cut"] == 0.0 and p["session"]["k"] == 0.0
    assert p["learner"]["lam"] == PEG_LEARNER.lam and p["learner"]["td_scale"] == PEG_LEARNER.td_scale
    assert p["learner"]["critic_init"] == HIDDEN_SETUP.learner.critic_init == PEG_LEARNER.critic_init
    assert p["scripted_supervisor"] == asdict(ScriptedConfig())
    r = teleop("run", "--trials", "1", "--supervisor", "intermittent", "--paper", "--out", str(tmp_path / "d"),
               cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    p = json.loads((tmp_path / "d" / "results.json").read_text())["parameters"]
    assert p["learner"]["critic_init"] == PEG_LEARNER.critic_init == -150.0 and p["session"]["k"] == 0.0
    assert p["scripted_supervisor"] == asdict(PAPER_SCRIPTED)
    r = teleop("run", "--eval", "--paper", "--trials", "1", cwd=tmp_path)
    assert r.returncode == 2 and "--paper does not apply with --eval" in r.stderr


def test_paper_runs_what_the_defaults_ran_before_the_recipe(tmp_path):
    """`--paper` is PegSetup(), the histogram and the earlier supervisor: the same trials as a
    RunConfig built from them."""
    from teleop.headless import RunConfig, run
    from teleop.session import SessionConfig
    from teleop.supervisors import PAPER_SCRIPTED

    r = teleop("run", "--trials", "3", "--paper", "--seed", "2", "--out", str(tmp_path / "a"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    got = [(t["outcome"], t["steps"], t["return"]) for t in
           json.loads((tmp_path / "a" / "results.json").read_text())["trials"]]
    _, results = run(RunConfig(session=SessionConfig(slot="upper", k="auto", seed=2), trials=3,
                               scripted=PAPER_SCRIPTED), progress=False)
    assert got == [(t.outcome, t.steps, t.return_) for t in results]
