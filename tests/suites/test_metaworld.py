"""MetaWorld adapter: the observation contract, the point cloud, object poses, seeding, bad inputs."""

import dataclasses

import numpy as np
import pytest

pytest.importorskip("metaworld")

from mbabench import constants as C  # noqa: E402
from mbabench.errors import MbabenchError  # noqa: E402
from mbabench.experts import load_expert  # noqa: E402
from mbabench.suites import make_env  # noqa: E402
from mbabench.suites.base import check_env  # noqa: E402
from mbabench.suites.metaworld import keep_demo, object_body_id  # noqa: E402
from mbabench.tasks import get_task, select_tasks  # noqa: E402


@pytest.fixture(scope="module")
def drawer_env():
    spec = get_task("metaworld/drawer-open")
    env = make_env(spec)
    yield spec, env
    env.close()


def test_contract_shapes_dtypes_and_seeded_determinism(drawer_env):
    spec, env = drawer_env
    check_env(env, spec, seed=3, steps=2)
    obs, _ = env.reset(seed=3)
    assert obs[C.DEPTH].shape == (spec.depth_size, spec.depth_size) and obs[C.DEPTH].dtype == np.float32
    assert obs[C.FULL_STATE].shape == (39,) and obs[C.FULL_STATE].dtype == np.float32
    assert obs[C.POINT_CLOUD].shape == (512, 6)


def test_point_cloud_is_cropped_and_fps_gives_distinct_points(drawer_env):
    spec, env = drawer_env
    obs, _ = env.reset(seed=5)
    xyz, rgb = obs[C.POINT_CLOUD][:, :3], obs[C.POINT_CLOUD][:, 3:]
    assert np.all(xyz > np.array(spec.crop_min)) and np.all(xyz < np.array(spec.crop_max))
    assert len(np.unique(xyz, axis=0)) == spec.num_points
    assert rgb.min() >= 0 and rgb.max() <= 255 and rgb.std() > 0
    # The cloud is in the world frame and sees the scene: the gripper pads are within 2 cm of a point.
    raw = env.unwrapped_metaworld
    for pad in ("rightpad", "leftpad"):
        assert np.linalg.norm(xyz - raw.data.body(pad).xpos, axis=1).min() < 0.02
    # Depth is metric: the camera is 0.6-3 m from everything it sees.
    assert 0.3 < obs[C.DEPTH].min() and np.median(obs[C.DEPTH]) < 3.0


def test_num_points_and_image_size_are_configurable_and_render_false_skips_cameras():
    spec = get_task("metaworld/reach")
    env = make_env(spec, num_points=128, image_size=64)
    obs, _ = env.reset(seed=0)
    assert obs[C.POINT_CLOUD].shape == (128, 6) and obs[C.IMAGE].shape == (64, 64, 3)
    env.close()
    env = make_env(spec, render=False)
    obs, _ = env.reset(seed=0)
    assert not {C.POINT_CLOUD, C.IMAGE, C.DEPTH} & set(obs)
    env.close()


@pytest.mark.numerics
@pytest.mark.parametrize("task", ["metaworld/drawer-open", "metaworld/pick-place"])
def test_object_pose_is_the_mujoco_body_and_moves_with_the_expert(task):
    spec = get_task(task)
    env = make_env(spec, render=False)
    expert = load_expert(spec)
    obs, _ = env.reset(seed=1)
    raw = env.unwrapped_metaworld
    body = object_body_id(raw.model, spec)
    start = obs[C.OBJECT_POSE].copy()
    successes = []
    for _ in range(spec.episode_length):
        np.testing.assert_allclose(obs[C.OBJECT_POSE], np.r_[raw.data.xpos[body], raw.data.xquat[body]], atol=1e-6)
        obs, _, _, truncated, info = env.step(expert.act(obs))
        successes.append(info["success"])
        if truncated:
            break
    assert keep_demo([{"success": s} for s in successes])
    assert np.linalg.norm(obs[C.OBJECT_POSE][:3] - start[:3]) > 0.1  # drawer pulled 10+ cm, puck carried
    env.close()


def test_episode_truncates_at_200_steps():
    spec = get_task("metaworld/reach")
    env = make_env(spec, render=False)
    env.reset(seed=0)
    flags = [env.step(np.zeros(4, dtype=np.float32))[3] for _ in range(spec.episode_length)]
    assert flags[-1] and not any(flags[:-1])
    env.close()


def test_reset_seed_sets_the_placement():
    spec = get_task("metaworld/pick-place")
    env = make_env(spec, render=False)
    a = env.reset(seed=7)[0][C.OBJECT_POSE]
    b = env.reset(seed=8)[0][C.OBJECT_POSE]
    c = env.reset(seed=7)[0][C.OBJECT_POSE]
    assert np.array_equal(a, c) and not np.array_equal(a, b)
    env.close()


def test_every_metaworld_object_names_a_body():
    from mbabench.suites.metaworld import _raw_env

    for spec in select_tasks(suite="metaworld"):
        raw = _raw_env(spec.env_id)
        assert object_body_id(raw.model, spec) > 0, spec.id  # 0 is the world body
        raw.close()


def test_keep_demo_is_dp3s_five_step_rule():
    assert not keep_demo([{"success": True}] * 4 + [{"success": False}] * 10)
    assert keep_demo([{"success": False}] * 10 + [{"success": True}] * 5)


def test_bad_inputs_are_one_line_errors():
    spec = get_task("metaworld/reach")
    with pytest.raises(MbabenchError, match="body 'nope'"):
        make_env(dataclasses.replace(spec, object="nope"), render=False)
    with pytest.raises(MbabenchError, match="unknown MetaWorld env id"):
        make_env(dataclasses.replace(spec, env_id="reach-v9"), render=False)
    with pytest.raises(MbabenchError, match="protocol"):
        make_env(spec, render=False, protocol="nope")


def test_mujoco_gl_is_set_by_the_package_before_a_suite_imports_mujoco():
    """mbabench/__init__.py sets MUJOCO_GL once: importing a suite (or running `python -m mbabench.sweep`,
    whose parent package is imported first) renders offscreen without the user setting it."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    probe = ("import sys, mbabench.suites.metaworld, os; "
             "print(os.environ.get('MUJOCO_GL'), 'mujoco' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["egl", "True"]
    env["MUJOCO_GL"] = "osmesa"  # the user's choice wins
    out = subprocess.run([sys.executable, "-c", "import mbabench, os; print(os.environ['MUJOCO_GL'])"], env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "osmesa"
