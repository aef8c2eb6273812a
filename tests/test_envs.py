"""teleop.envs: the Gymnasium environments, their registration, the supervisor wrapper, rendering
and ``teleop bench env``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import gymnasium
import numpy as np
import pytest

from teleop.envs import ENV_IDS, PEG_ID, SHIP_ID, register_envs
from teleop.envs.supervised import SupervisorInfo
from teleop.errors import ConfigError

register_envs()  # in this process other tests may have imported gymnasium before the hook could


def _fresh_python(code: str, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          env={**os.environ, **env})


def test_make_by_id_needs_no_import_of_teleop() -> None:
    # A fresh interpreter: only the installed hook can have registered the ids.
    r = _fresh_python("import sys, gymnasium\n"
                      "assert 'teleop.envs.peg' not in sys.modules and 'mujoco' not in sys.modules\n"
                      "for i in ('teleop/PegInsertion-v0', 'teleop/ShipSteering-v0'):\n"
                      "    e = gymnasium.make(i); print(i, type(e.unwrapped).__name__, e.observation_space.shape)\n")
    assert r.returncode == 0, r.stderr
    assert "teleop/PegInsertion-v0 PegInsertionEnv (3,)" in r.stdout
    assert "teleop/ShipSteering-v0 ShipSteeringEnv (2,)" in r.stdout


def test_importing_teleop_works_without_gymnasium_and_the_envs_say_how_to_install_it() -> None:
    block = "import sys; sys.modules['gymnasium'] = None\n"  # import gymnasium now fails
    r = _fresh_python(block + "import teleop, teleop.envs, teleop.cli, teleop.export\n"
                      "try:\n    import teleop.envs.peg\nexcept ImportError as e:\n    print('ERR', e)\n")
    assert r.returncode == 0, r.stderr
    line = r.stdout.strip()
    assert line.startswith("ERR") and "\n" not in line and "pip install" in line and "gymnasium" in line
    r = _fresh_python(block + "from teleop.cli import main; raise SystemExit(main(['bench', 'env']))")
    assert r.returncode == 2 and "Traceback" not in r.stderr and "pip install" in r.stderr


CHECK = """
import json, warnings
import gymnasium
from gymnasium.utils.env_checker import check_env
out = {}
for env_id in ('teleop/PegInsertion-v0', 'teleop/ShipSteering-v0'):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        check_env(gymnasium.make(env_id).unwrapped)  # for each render mode it also makes and renders one
    out[env_id] = [str(w.message) for w in caught]
print(json.dumps(out))
"""


def test_check_env_passes() -> None:
    # A fresh interpreter as a user has it (no display, MuJoCo not imported yet): check_env also
    # renders an rgb_array copy of the peg environment, and in this process MuJoCo was imported
    # before any environment module could choose the offscreen backend.
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL")}
    r = subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True, timeout=180, env=env)
    assert r.returncode == 0, r.stderr
    messages = json.loads(r.stdout.strip().splitlines()[-1])
    assert messages[PEG_ID] == []
    # The ship's heading is unbounded, as in the task: gymnasium only warns about that.
    assert messages[SHIP_ID] and all("infinity" in m or "symmetric and normalized" in m for m in messages[SHIP_ID])


def _rollout(env: gymnasium.Env, seed: int, n: int) -> tuple[np.ndarray, np.ndarray, list]:
    env.action_space.seed(seed)
    obs, info = env.reset(seed=seed)
    observations, rewards, infos = [obs], [], [info]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        observations.append(obs)
        rewards.append(r)
        infos.append(info)
        if term or trunc:
            obs, info = env.reset()
            observations.append(obs)
    return np.array(observations), np.array(rewards), infos


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_same_seed_same_trajectory_another_seed_another(env_id: str) -> None:
    kwargs = {"start": "random"} if env_id == SHIP_ID else {}
    a = _rollout(gymnasium.make(env_id, **kwargs), 3, 60)
    b = _rollout(gymnasium.make(env_id, **kwargs), 3, 60)
    c = _rollout(gymnasium.make(env_id, **kwargs), 4, 60)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])


def _supervised_trial(env: gymnasium.Env, **reset) -> tuple[int, float, dict, bool, bool]:
    _, info = env.reset(**reset)
    n, ret = 0, 0.0
    while True:
        _, r, term, trunc, info = env.step(info["supervisor_action"])
        n, ret = n + 1, ret + r
        if term or trunc:
            return n, ret, info, term, trunc


@pytest.mark.parametrize("slot", ["upper", "middle", "lower"])
def test_peg_supervisor_in_info_inserts_into_the_hidden_slot(slot: str) -> None:
    env = SupervisorInfo(gymnasium.make(PEG_ID, slot=slot))
    obs, info = env.reset(seed=0)
    assert obs.shape == (3,) and env.observation_space.contains(obs)
    assert info["slot"] == slot and info["supervisor_active"] and info["supervisor_action"].shape == (3,)
    n, ret, info, term, trunc = _supervised_trial(env, seed=0)
    assert (term, trunc, info["outcome"], info["is_success"]) == (True, False, "success", True)
    assert ret == -n and info["slot"] == slot  # -1 per control step


def test_the_slot_is_hidden_from_the_observation() -> None:
    env = gymnasium.make(PEG_ID)
    first = [env.reset(seed=1, options={"slot": s})[0] for s in ("upper", "middle", "lower")]
    assert all(np.array_equal(first[0], o) for o in first)


def test_peg_timeout_truncates_and_a_failure_terminates_with_its_charge() -> None:
    env = gymnasium.make(PEG_ID, max_time=1.0)
    env.reset(seed=0)
    for i in range(20):
        obs, r, term, trunc, info = env.step(np.zeros(3))
    assert (term, trunc, info["outcome"], info["is_success"], r) == (False, True, "timeout", False, -1.0)
    # The supervisor carries the peg away from its stand, then the fingers open in the air: it falls.
    env = SupervisorInfo(gymnasium.make(PEG_ID, slot="upper"))
    _, info = env.reset(seed=0)
    steps = 0
    while env.supervisor.phase != "align":
        _, _, term, trunc, info = env.step(info["supervisor_action"])
        steps += 1
        assert not (term or trunc)
    while True:
        _, r, term, trunc, info = env.step(np.array([0.0, 0.0, 0.0]))
        steps += 1
        if term or trunc:
            break
    assert (term, trunc, info["outcome"]) == (True, False, "dropped")
    assert r == -1.0 - (600 - steps)  # the rest of the 30-s limit


def test_reset_options_fix_slot_offset_and_limit_and_bad_ones_are_refused() -> None:
    env = gymnasium.make(PEG_ID)
    _, info = env.reset(seed=5, options={"slot": "lower", "peg_offset": -0.0015, "max_time": 2.0})
    assert info["slot"] == "lower" and info["peg_offset"] == -0.0015
    assert env.unwrapped.task.time_limit == 2.0
    with pytest.raises(ConfigError, match="peg_offset"):
        env.reset(options={"peg_offset": 0.5})
    with pytest.raises(ConfigError, match="unknown reset option 'target'"):
        env.reset(options={"target": "upper"})
    with pytest.raises(ConfigError, match="unknown slot"):
        gymnasium.make(PEG_ID, slot="top")
    from teleop.envs.peg import PegInsertionEnv

    with pytest.raises(ConfigError, match="human"):  # not native (gymnasium.make would wrap rgb_array)
        PegInsertionEnv(render_mode="human")


def test_full_observation_is_the_learner_state_then_the_simulator_state() -> None:
    env = gymnasium.make(PEG_ID, observation="full")
    learner = gymnasium.make(PEG_ID)
    m = env.unwrapped.task.sim.model
    obs, _ = env.reset(seed=2)
    s, _ = learner.reset(seed=2)
    assert obs.shape == (3 + m.nq + m.nv + 4,) and env.observation_space.contains(obs)
    a = np.array([0.1, -0.05, 1.0])
    obs, s = env.step(a)[0], learner.step(a)[0]
    assert np.array_equal(obs[:3], s)
    assert np.array_equal(obs[3:3 + m.nq], env.unwrapped.task.sim.data.qpos)


def test_ship_supervisor_takes_the_papers_time_and_the_cap_truncates() -> None:
    env = SupervisorInfo(gymnasium.make(SHIP_ID))
    n, ret, info, term, trunc = _supervised_trial(env, seed=0)
    assert (term, trunc, info["outcome"]) == (True, False, "success")
    assert ret == -1111.0 and info["time"] == 1111.0 and n == 45  # section 3.1: 1111 s, 25-s decisions
    env = gymnasium.make(SHIP_ID, max_time=100.0)
    env.reset(seed=0)
    out = [env.step(np.array([np.pi])) for _ in range(4)]
    assert [(o[2], o[3]) for o in out] == [(False, False)] * 3 + [(False, True)]
    assert out[-1][4]["outcome"] == "timeout"
    obs, _ = env.reset(options={"start": (1.0, 0.5)})
    assert np.array_equal(obs, [1.0, 0.5])


def test_an_inactive_supervisor_is_nan_and_inactive() -> None:
    class Sometimes:
        def __init__(self) -> None:
            self.n = 0

        def act(self, observation):
            self.n += 1
            return None if self.n % 2 else np.array([0.0, 0.5, 7.0])

    env = SupervisorInfo(gymnasium.make(PEG_ID), Sometimes())
    _, info = env.reset(seed=0)
    assert not info["supervisor_active"] and np.isnan(info["supervisor_action"]).all()
    info = env.step(np.zeros(3))[4]
    assert info["supervisor_active"]
    assert np.array_equal(info["supervisor_action"], [0.0, 0.25, 1.0])  # clipped to the action space
    with pytest.raises(ConfigError, match="unknown supervisor"):
        SupervisorInfo(gymnasium.make(PEG_ID), "steer_to_origin")


@pytest.mark.parametrize("vector", ["sync", "async"])
def test_vector_envs_step_as_the_single_envs_do(vector: str) -> None:
    fns = [lambda: SupervisorInfo(gymnasium.make(PEG_ID)) for _ in range(2)]
    venv = gymnasium.vector.SyncVectorEnv(fns) if vector == "sync" else gymnasium.vector.AsyncVectorEnv(fns)
    try:
        obs, info = venv.reset(seed=[10, 11])
        singles = [SupervisorInfo(gymnasium.make(PEG_ID)) for _ in range(2)]
        one = [s.reset(seed=sd) for s, sd in zip(singles, (10, 11))]
        assert np.array_equal(obs, np.stack([o for o, _ in one]))
        assert list(info["slot"]) == [i["slot"] for _, i in one]
        for _ in range(30):
            obs, rew, term, trunc, info = venv.step(info["supervisor_action"])
            one = [s.step(i["supervisor_action"]) for s, (_, i) in zip(singles, one)]
            one = [(o[0], o[4]) for o in one]
            assert np.array_equal(obs, np.stack([o for o, _ in one]))
        assert info["supervisor_action"].shape == (2, 3) and not (term.any() or trunc.any())
    finally:
        venv.close()


RENDER = """
import json, sys
import gymnasium, numpy as np
from teleop.envs.supervised import SupervisorInfo
env = SupervisorInfo(gymnasium.make('teleop/PegInsertion-v0', render_mode='rgb_array', slot='upper'))
_, info = env.reset(seed=0)
first = env.render()
for _ in range(60):
    _, _, _, _, info = env.step(info['supervisor_action'])
later = env.render()
mark = np.all(later == (250, 200, 40), axis=-1)
np.save(sys.argv[1], later)
print(json.dumps({'shape': later.shape, 'dtype': str(later.dtype), 'std': float(later.std()),
                  'changed': float(np.mean(np.any(first != later, axis=-1))), 'mark': int(mark.sum()),
                  'none': gymnasium.make('teleop/PegInsertion-v0').unwrapped.render() is None}))
"""


def test_rgb_array_frames_show_the_scene_offscreen(tmp_path) -> None:
    out = tmp_path / "frame.npy"
    # No display, no MUJOCO_GL: the environment module must choose EGL before MuJoCo is imported.
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL")}
    r = subprocess.run([sys.executable, "-c", RENDER, str(out)], capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["shape"] == [356, 320, 3] and got["dtype"] == "uint8" and got["none"]
    assert got["std"] > 20  # not a blank picture
    assert 0.005 < got["changed"] < 0.5  # the arm moved, the board and the floor did not
    assert got["mark"] >= 9  # the target slot's marker
    frame = np.load(out)
    # The lower third of the picture is the floor and the stand, the top the dark sky.
    assert frame[:40].mean() < frame[-80:].mean()


def test_bench_env_prints_the_ratio_and_replays_the_sessions_trajectory(capsys) -> None:
    from teleop.envs.bench import bench_env, print_env

    b = bench_env(control_steps=200, repeats=1)
    assert b.same_trajectory
    assert b.ratio > 0 and b.ratio_supervised > 0 and b.substeps == 25
    print_env(b)
    out = capsys.readouterr().out
    assert "ratio env / session" in out and "aim >= 0.8" in out
