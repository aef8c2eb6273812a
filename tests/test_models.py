"""Every model file loads and survives 10 s of random commands without a MuJoCo warning."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from teleop.paths import models_dir
from teleop.sim import ArmSim

MODEL_FILES = sorted(p.name for p in models_dir().glob("*.xml"))


def _assert_sane(data: mujoco.MjData, name: str) -> None:
    warnings = {mujoco.mjtWarning(i).name: int(n) for i, n in enumerate(data.warning.number) if n}
    assert not warnings, f"{name}: MuJoCo warnings {warnings}"
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel)), f"{name}: non-finite state"


def test_every_model_file_is_found() -> None:
    assert MODEL_FILES == ["arm.xml", "board.xml", "scene.xml"]


@pytest.mark.parametrize("name", MODEL_FILES)
def test_model_steps_random_controls_without_warnings(name: str) -> None:
    model = mujoco.MjModel.from_xml_path(str(models_dir() / name))
    data = mujoco.MjData(model)
    if model.nkey:
        mujoco.mj_resetDataKeyframe(model, data, 0)
    rng = np.random.default_rng(0)
    low, high = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    steps_per_command = 25
    for _ in range(int(10.0 / model.opt.timestep) // steps_per_command):
        if model.nu:
            data.ctrl[:] = rng.uniform(low, high)
        mujoco.mj_step(model, data, steps_per_command)
    _assert_sane(data, name)
    assert data.time == pytest.approx(10.0, abs=0.06)


def test_scene_survives_random_cartesian_commands() -> None:
    sim = ArmSim()
    rng = np.random.default_rng(1)
    for _ in range(int(10.0 / sim.config.control_dt)):
        v = rng.uniform(-1.0, 1.0, size=2)  # beyond max_speed on purpose: the controller limits it
        info = sim.step(np.array([v[0], v[1], rng.uniform()]))
        assert not info.unstable, info.reason
    _assert_sane(sim.data, "scene.xml via ArmSim")
    x0, x1, z0, z1 = sim.config.workspace
    x, z = sim.gripper_xz()
    assert x0 - 0.02 <= x <= x1 + 0.02 and z0 - 0.02 <= z <= z1 + 0.02


def test_scene_names_every_joint_actuator_site_and_body() -> None:
    model = mujoco.MjModel.from_xml_path(str(models_dir() / "scene.xml"))
    for kind, count in [
        (mujoco.mjtObj.mjOBJ_JOINT, model.njnt),
        (mujoco.mjtObj.mjOBJ_ACTUATOR, model.nu),
        (mujoco.mjtObj.mjOBJ_SITE, model.nsite),
        (mujoco.mjtObj.mjOBJ_BODY, model.nbody),
    ]:
        start = 1 if kind == mujoco.mjtObj.mjOBJ_BODY else 0  # body 0 is the world
        names = [mujoco.mj_id2name(model, kind, i) for i in range(start, count)]
        assert all(names), f"unnamed {kind.name}: {names}"
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "home") >= 0


def test_home_keyframe_is_at_rest() -> None:
    """At home nothing moves: the peg rests on its stand, the arm holds still."""
    sim = ArmSim()
    xz0, (peg0, _) = sim.gripper_xz(), sim.peg_pose()
    for _ in range(20):
        assert not sim.step(np.zeros(3)).unstable
    assert np.allclose(sim.gripper_xz(), xz0, atol=1e-3)
    assert np.allclose(sim.peg_pose()[0], peg0, atol=1e-3)
    assert not sim.held()
