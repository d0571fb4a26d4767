"""Adroit suite: the observation contract, object poses from the simulator, v0 semantics, DP3 scoring."""

import numpy as np
import pytest

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.suites import make_env
from mbabench.suites.adroit import keep_demo
from mbabench.suites.mujoco_camera import crop_and_sample
from mbabench.suites.base import check_env
from mbabench.tasks import get_task

TASKS = ["adroit/hammer", "adroit/door", "adroit/pen"]


@pytest.mark.parametrize("task", TASKS)
def test_contract(task):
    spec = get_task(task)
    env = make_env(spec)
    check_env(env, spec, seed=3, steps=2)
    obs, _ = env.reset(seed=3)
    assert obs[C.DEPTH].shape == (84, 84)
    # the v0 cameras exist in the model: `top` added for hammer/door, pen's vil_camera moved back
    cam = env.model.camera(spec.camera)
    expected = {"hammer": (0, 0, 1.1), "door": (0, 0, 1.5), "pen": (0, -0.8, 0.8)}[spec.name]
    np.testing.assert_allclose(cam.pos, expected)
    # the crop holds in the world frame, which is also the object-pose frame
    assert np.all(obs[C.POINT_CLOUD][:, 2] > spec.crop_min[2])
    # the object sits inside its own cloud: FPS spacing is a few cm, a wrong frame would be off by far more
    assert np.linalg.norm(obs[C.POINT_CLOUD][:, :3] - obs[C.OBJECT_POSE][:3], axis=1).min() < 0.1
    env.close()


def test_hammer_pose_is_the_body_pose_and_moves_when_pushed():
    spec = get_task("adroit/hammer")
    env = make_env(spec, render=False)
    obs, _ = env.reset(seed=0)
    body = env.data.body("Object")
    np.testing.assert_allclose(obs[C.OBJECT_POSE], np.concatenate([body.xpos, body.xquat]), atol=1e-6)
    # lift and turn the hammer through its slide/hinge joints (qpos OBJTz, OBJRz), then let it move
    qpos = env.data.qpos.copy()
    qpos[env.model.joint("OBJTz").qposadr[0]] += 0.1
    qpos[env.model.joint("OBJRz").qposadr[0]] += 0.5
    env.sim.set_state(qpos, env.data.qvel.copy())
    obs2, *_ = env.step(np.zeros(spec.action_dim, np.float32))
    np.testing.assert_allclose(obs2[C.OBJECT_POSE], np.concatenate([body.xpos, body.xquat]), atol=1e-6)
    # (the joint axes are in the hammer's rotated body frame, so the shift is not along world z)
    assert np.linalg.norm(obs2[C.OBJECT_POSE][:3] - obs[C.OBJECT_POSE][:3]) > 0.05
    assert abs(float(obs2[C.OBJECT_POSE][3:] @ obs[C.OBJECT_POSE][3:])) < 0.9999
    env.close()


def test_v0_success_and_dp3_scoring_on_door():
    """Door goal is v0's hinge > 1.4 (v1 says >= 1.35); DP3 scores the last two policy steps."""
    spec = get_task("adroit/door")
    env = make_env(spec, render=False, protocol="dp3")
    env.reset(seed=0)
    hinge = env.model.joint("door_hinge").qposadr[0]

    def step_at(theta):
        qpos = env.data.qpos.copy()
        qpos[hinge] = theta
        env.sim.set_state(qpos, np.zeros_like(env.data.qvel))
        # hold the door open against its damping: zero action keeps the hand still, the hinge stays put
        return env.step(np.zeros(spec.action_dim, np.float32))

    *_, info = step_at(1.37)
    assert not info["success"]  # v1 would call this a success
    *_, info = step_at(1.5)
    assert info["success"] and info["goal_achieved_substeps"] == 2
    assert info["episode_score"] == 0.5  # last two flags: False, True
    *_, info = step_at(1.5)
    assert info["episode_score"] == 1.0
    env.close()


def test_episode_length_and_pen_termination():
    spec = get_task("adroit/pen")
    env = make_env(spec, render=False)
    env.reset(seed=0)
    qpos = env.data.qpos.copy()
    # the pen body is turned by euler (0, 1.57, 0), so its local x slide moves it along world -z
    qpos[env.model.joint("OBJTx").qposadr[0]] += 0.3
    env.sim.set_state(qpos, np.zeros_like(env.data.qvel))
    assert env.data.body("Object").xpos[2] < 0.075  # below the drop height: v0 ends the episode
    *_, terminated, truncated, _ = env.step(np.zeros(spec.action_dim, np.float32))
    assert terminated and not truncated
    env.reset(seed=0)
    done, steps = False, 0
    while not done:
        *_, terminated, truncated, _ = env.step(np.zeros(spec.action_dim, np.float32))
        steps += 1
        done = terminated or truncated
    assert steps == spec.episode_length == 50 and truncated
    env.close()


def test_keep_demo_counts_raw_substeps():
    assert keep_demo([{"goal_achieved_substeps": 2}] * 5)
    assert not keep_demo([{"goal_achieved_substeps": 1}] * 9 + [{"goal_achieved_substeps": 0}])


def test_crop_and_sample():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (2000, 3)).astype(np.float32)
    pc = crop_and_sample(pts, np.zeros_like(pts), (-1, -1, 0.0), (1, 1, 1), 64)
    assert pc.shape == (64, 6) and np.all(pc[:, 2] > 0)
    np.testing.assert_array_equal(pc, crop_and_sample(pts, np.zeros_like(pts), (-1, -1, 0.0), (1, 1, 1), 64))
    with pytest.raises(MbabenchError):
        crop_and_sample(pts, pts, (5, 5, 5), (6, 6, 6), 64)


def test_bad_protocol():
    with pytest.raises(MbabenchError):
        make_env(get_task("adroit/door"), render=False, protocol="nope")
