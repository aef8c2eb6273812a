"""`teleop gym`: the Gymnasium task adapter, the two supervisors, determinism, the command's errors."""

from __future__ import annotations

import json
import subprocess
import sys

import gymnasium  # the test extra includes the gym extra
import numpy as np
import pytest
from gymnasium import spaces

from teleop.cli import main
from teleop.errors import ConfigError
from teleop.gain import ConstantGain
from teleop.gymrun import GymConfig, TileRange, build_session, load_supervisor, payload, run, tile_coder
from teleop.session import Session, SessionConfig
from teleop.supervisors.mountain_car import MountainCarSupervisor
from teleop.supervisors.pendulum import PendulumSupervisor
from teleop.tasks.gym import SUCCESS_RULES, GymTask, make_env


class Drift(gymnasium.Env):
    """A 1-D point with an unbounded observation: x' = x + a, ends at |x| > 3 (success) or after 20 steps."""

    observation_space = spaces.Box(-np.inf, np.inf, (1,), np.float64)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-0.5, 0.5))
        self.actions = []
        return np.array([self.x]), {}

    def step(self, action):
        self.actions.append(np.array(action))
        self.x += float(action[0])
        done = abs(self.x) > 3
        return np.array([self.x]), -1.0, done, False, {"is_success": done} if done else {}


gymnasium.register("teleoptest/Drift-v0", entry_point=Drift, max_episode_steps=20)


def _task(env_id, seed=0):
    rule = SUCCESS_RULES.get(env_id)
    return GymTask(make_env(env_id), np.random.default_rng(seed), success=rule() if rule else None, env_id=env_id)


def _supervised(task, supervisor, k=0.0):
    from teleop.gymrun import PRESETS, learner_config

    cfg = GymConfig(env_id=task.env_id)
    tiles, _ = tile_coder(task, None, PRESETS[task.env_id], 25)
    from teleop.learner import SupervisedActorCritic

    learner = SupervisedActorCritic(tiles, tiles, learner_config(cfg, task, PRESETS[task.env_id]),
                                    np.random.default_rng(1))
    return Session(task, learner, ConstantGain(k), SessionConfig(slot=None, k=k, learning=False, exploration=False),
                   supervisor=supervisor)


# -- the adapter -------------------------------------------------------------------------------
def test_the_adapter_gives_the_learner_the_observation_and_the_env_a_clipped_action():
    task = _task("Pendulum-v1")
    obs = task.reset()
    assert obs.s.dtype == np.float64 and obs.s.shape == (3,) and obs.time == 0.0
    assert np.array_equal(obs.s, np.asarray(obs.obs, dtype=np.float64))
    assert task.control_dt == 0.05 and list(task.action_low) == [-2.0] and list(task.action_high) == [2.0]
    tr = task.step(np.array([5.0]))  # beyond the Box: the environment gets its bound
    assert task.env.unwrapped.last_u == pytest.approx(2.0)
    assert tr.outcome is None and not tr.terminal and tr.observation.time == pytest.approx(0.05)
    assert tr.reward < 0
    for _ in range(199):
        tr = task.step(np.zeros(1))
    # Pendulum is truncated, never terminated: the critic bootstraps from V(s'); hanging is no success.
    assert tr.outcome == "timeout" and not tr.terminal


def test_termination_is_terminal_and_is_success_decides():
    task = _task("teleoptest/Drift-v0")
    task.reset()
    for _ in range(4):
        tr = task.step(np.array([1.0]))
    assert tr.outcome == "success" and tr.terminal
    task.reset()
    for _ in range(20):
        tr = task.step(np.array([0.0]))
    assert tr.outcome == "truncated" and not tr.terminal  # no is_success at a truncation: undefined


def test_each_episode_is_reset_from_a_seed_the_task_draws():
    a, b = _task("Pendulum-v1", seed=3), _task("Pendulum-v1", seed=3)
    firsts = [a.reset().s for _ in range(3)]
    assert [a.episode_seed] != [None]
    assert all(np.array_equal(x, b.reset().s) for x in firsts)
    assert not np.array_equal(firsts[0], firsts[1])
    seed = a.episode_seed
    fresh = make_env("Pendulum-v1")
    assert np.array_equal(np.asarray(fresh.reset(seed=seed)[0], dtype=np.float64), a.observe().s)


def test_tiles_come_from_the_bounds_or_the_flag_and_an_unbounded_dimension_needs_a_range():
    task = _task("MountainCarContinuous-v0")
    coder, info = tile_coder(task, None, None, 25)
    assert info["widths"] == pytest.approx([1.8 / 10, 0.14 / 10]) and info["low"] == pytest.approx([-1.2, -0.07])
    coder, info = tile_coder(task, (TileRange(0.3), TileRange(0.02)), None, 5)
    assert info["widths"] == pytest.approx([0.3, 0.02]) and coder.n_tilings == 5
    with pytest.raises(ConfigError, match="2 dimensions"):
        tile_coder(task, (TileRange(0.3),), None, 25)
    drift = _task("teleoptest/Drift-v0")
    with pytest.raises(ConfigError, match=r"dimension 0 is unbounded .*--tiles"):
        tile_coder(drift, None, None, 25)
    coder, info = tile_coder(drift, (TileRange(0.5, -4.0, 4.0),), None, 25)
    assert info["low"] == [-4.0] and info["high"] == [4.0]


# -- the supervisors ---------------------------------------------------------------------------
@pytest.mark.parametrize("env_id, supervisor, most_steps", [
    ("MountainCarContinuous-v0", MountainCarSupervisor, 130),
    ("Pendulum-v1", PendulumSupervisor, 200),
])
def test_each_supervisor_solves_its_task_from_every_start(env_id, supervisor, most_steps):
    session = _supervised(_task(env_id, seed=7), supervisor())
    results = [session.run_trial() for _ in range(20)]
    assert [r.outcome for r in results] == ["success"] * 20
    assert max(r.steps for r in results) <= most_steps
    assert all(r.supervisor_active_share == 1.0 and r.mean_k == 0.0 for r in results)
    if env_id == "Pendulum-v1":
        assert np.mean([r.return_ for r in results]) > -250  # hanging still costs about -1000 … -1200


def test_the_pendulum_supervisor_balances_near_the_top_and_pumps_below():
    sup = PendulumSupervisor()

    def act(theta, w):
        from teleop.tasks.gym import GymObservation

        return float(sup.act(GymObservation(np.array([np.cos(theta), np.sin(theta), w]), 0.0, None, {}))[0])

    assert act(0.1, 0.0) == pytest.approx(-1.0)  # PD: -(10 * 0.1)
    assert act(np.pi, 2.0) > 0 and act(np.pi, -2.0) < 0  # below, energy short: push along the motion
    assert abs(act(np.pi, 0.0)) > 0  # at rest at the bottom: a kick
    assert sup.energy(1.0, 0.0) == 0.0 and sup.energy(-1.0, 0.0) == pytest.approx(-30.0)


# -- learning, determinism -----------------------------------------------------------------
def test_with_the_supervisor_the_mountain_car_actor_learns_to_drive_alone():
    r = run(GymConfig(env_id="MountainCarContinuous-v0", trials=20, eval_every=0, eval_episodes=3), progress=False)
    assert r.results[0].outcome == "success" and r.results[0].mean_k == 0.0  # trial 1: the supervisor's
    assert r.results[-1].mean_k > 0.3  # the histogram has handed over part of the control
    assert r.evaluations[0].success_rate == 0.0  # the initial actor: no push, never at the flag
    assert r.evaluations[-1].success_rate == 1.0  # after 20 trials the actor alone gets there
    assert r.supervisor_alone.success_rate == 1.0


def test_the_same_seed_gives_the_same_results_and_another_seed_others():
    cfg = GymConfig(env_id="Pendulum-v1", trials=3, eval_every=2, eval_episodes=2, max_steps=40)
    first = json.dumps(payload(run(cfg, progress=False), cfg))
    assert json.dumps(payload(run(cfg, progress=False), cfg)) == first
    other = GymConfig(env_id="Pendulum-v1", trials=3, eval_every=2, eval_episodes=2, max_steps=40, seed=1)
    assert json.dumps(payload(run(other, progress=False), other)) != first


# -- supervisors by name or module:callable ------------------------------------------------------
def test_a_users_function_or_class_supervises(tmp_path, monkeypatch):
    (tmp_path / "my_sup.py").write_text(
        "import numpy as np\n"
        "def push(obs):\n    return np.array([1.0 if obs[1] >= 0 else -1.0])\n"
        "def idle(obs):\n    return None\n"
        "class Push:\n    def act(self, observation):\n        return [1.0 if observation.s[1] >= 0 else -1.0]\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    for spec in ("my_sup:push", "my_sup:Push"):
        session = _supervised(_task("MountainCarContinuous-v0"), load_supervisor(spec))
        assert session.run_trial().outcome == "success"
    session = _supervised(_task("MountainCarContinuous-v0"), load_supervisor("my_sup:idle"))
    r = session.run_trial()
    assert r.supervisor_active_share == 0.0 and r.outcome == "timeout"


@pytest.mark.parametrize("spec, message", [
    ("nosuch", "unknown supervisor 'nosuch'; valid: mountain_car, pendulum, none, or module:callable"),
    ("no_such_module_xyz:f", "cannot import 'no_such_module_xyz'"),
    ("math:nothing", "module 'math' has no 'nothing'"),
    ("math:pi", "'pi' is a float, not a callable"),
    (":f", "expected module:callable"),
])
def test_a_bad_supervisor_spec_is_one_line(spec, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load_supervisor(spec)


# -- the command -----------------------------------------------------------------------------
@pytest.mark.parametrize("argv, message", [
    (["gym", "NoSuchEnv-v9"], "unknown Gymnasium environment 'NoSuchEnv-v9'"),
    (["gym", "CartPole-v1", "--supervisor", "none"], "its action space is Discrete, not Box"),
    (["gym", "Pendulum-v1", "--supervisor", "bogus"], "unknown supervisor 'bogus'"),
    (["gym", "teleoptest/Drift-v0", "--supervisor", "none"], "dimension 0 is unbounded"),
    (["gym", "teleoptest/Drift-v0"], "teleop has no supervisor for teleoptest/Drift-v0"),
    (["gym", "Pendulum-v1", "--tiles", "0.1,0.1"], "gives 2 entries, but Pendulum-v1's observation has 3"),
    (["gym", "Pendulum-v1", "--tiles", "1:0:0.1,1,1"], "needs LO < HI"),
    (["gym", "Pendulum-v1", "--supervisor", "none", "--k", "0.5"], "--k does not apply with --supervisor none"),
    (["gym", "Pendulum-v1", "--sigma", "0.1,0.2"], "--sigma gives 2 values"),
])
def test_errors_are_one_line_and_exit_2(argv, message, capsys, tmp_path):
    assert main([*argv, "--out", str(tmp_path / "o"), "--trials", "1"]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err
    assert not (tmp_path / "o").exists()


def test_without_gymnasium_the_command_says_how_to_install_it(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "gymnasium", None)  # import gymnasium raises ImportError
    assert main(["gym", "Pendulum-v1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "needs gymnasium" in err and "pip install -e '.[gym]'" in err and err.count("\n") == 1


def test_build_session_reports_the_parameters_it_used():
    b = build_session(GymConfig(env_id="Pendulum-v1", learner={"alpha": 0.2}))
    p = b.session.parameters()
    assert p["learner"]["alpha"] == 0.2 and p["learner"]["gamma"] == 0.95
    assert p["gym"]["env_id"] == "Pendulum-v1" and "rad" in p["gym"]["success"]
    assert p["tiles"]["n_tilings"] == 25 and p["histogram"]["increment"] > 0
    assert b.trials == 200
    b.task.env.close()


def test_teleop_gym_end_to_end_writes_results_and_figure(tmp_path):
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "teleop.cli", "gym", "Pendulum-v1", "--trials", "4", "--eval-episodes",
                        "2", "--eval-every", "2", "--seed", "5", "--out", str(out)],
                       cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    data = json.loads((out / "results.json").read_text())
    assert len(data["trials"]) == 4 and data["env_id"] == "Pendulum-v1" and data["seed"] == 5
    row = data["trials"][0]
    for key in ("return", "steps", "success", "mean_k", "supervisor_active_share", "episode_seed"):
        assert key in row
    assert row["steps"] == 200 and row["success"] is True and row["mean_k"] == 0.0
    assert [e["after_trial"] for e in data["evaluations"]] == [0, 2, 4]
    assert len(data["supervisor_alone"]["returns"]) == 2
    assert (out / "learning.png").stat().st_size > 10_000
    assert "Pendulum-v1: 4 trials" in r.stdout


def test_a_constant_k_blends_at_that_k_and_auto_starts_with_the_supervisor():
    cfg = GymConfig(env_id="Pendulum-v1", k=0.5, trials=2, eval_every=0, eval_episodes=1, max_steps=20)
    r = run(cfg, progress=False)
    assert [x.mean_k for x in r.results] == [0.5, 0.5]
    r = run(GymConfig(env_id="Pendulum-v1", trials=2, eval_every=0, eval_episodes=1, max_steps=20), progress=False)
    assert r.results[0].mean_k == 0.0  # an empty histogram: the supervisor drives
    weights = r.built.session.gain.state_dict()["weights"]
    assert 0.0016 <= weights.max() <= 0.0016 * 0.999 + 0.0016  # visited tiles got the increment, once per trial


def test_the_tiles_flag_takes_widths_and_negative_ranges():
    from teleop.cli import build_parser

    args = build_parser().parse_args(["gym", "X-v0", "--tiles", "-1:1:0.2,0.5"])
    assert args.tiles == (TileRange(0.2, -1.0, 1.0), TileRange(0.5))


def test_a_supervisor_module_in_the_current_folder_is_found(tmp_path, monkeypatch):
    (tmp_path / "here_sup.py").write_text("def push(obs):\n    return [1.0 if obs[1] >= 0 else -1.0]\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    session = _supervised(_task("MountainCarContinuous-v0"), load_supervisor("here_sup:push"))
    assert session.run_trial().outcome == "success"
