"""DexArt suite: generated objects, success thresholds, observations (docs/dexart.md)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.suites.base import check_env, check_obs
from mbabench.tasks import get_task

sapien = pytest.importorskip("sapien")
pytest.importorskip("mani_skill")

from mbabench.suites.dexart import keep_demo, make_env  # noqa: E402
from mbabench.suites.dexart import objects as O  # noqa: E402

TASKS = ("laptop", "faucet", "toilet", "bucket")


@pytest.fixture(scope="module")
def laptop_render():
    """One rendering laptop env for the whole module (the first lavapipe frame compiles shaders)."""
    try:
        env = make_env(get_task("dexart/laptop"), seed=0, render=True)
    except MbabenchError as e:
        if "found no Vulkan device" not in str(e):  # only a machine without Vulkan skips; any other error fails
            raise
        pytest.skip(f"no Vulkan device for SAPIEN rendering (run scripts/install-vulkan.sh): {e}")
    yield env
    env.close()


@pytest.mark.parametrize("task", TASKS)
def test_every_generated_urdf_loads_and_its_joint_moves_when_driven(task):
    insts = O.procedural_instances(task, "seen") + O.procedural_instances(task, "unseen")
    assert (len(O.procedural_instances(task, "seen")), len(O.procedural_instances(task, "unseen"))) == O.SPLIT_SIZES[task]
    assert len({i.urdf for i in insts}) == len(insts), "instances must differ in their sizes"
    for inst in insts:
        scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
        scene.set_timestep(0.004)
        loader = scene.create_urdf_loader()
        loader.fix_root_link = True
        text = re.sub(r"<visual>.*?</visual>", "", inst.urdf, flags=re.S)
        from mbabench.suites.dexart.robot import _write_cached

        art = loader.load(str(_write_cached(text, inst.name + "_novis")))
        assert art is not None, inst.name
        joints = {j.name: j for j in art.get_active_joints()}
        assert list(joints) == [inst.joint], inst.name
        lo, hi = art.get_qlimits()[0]
        target = inst.left + 0.8 * (inst.middle - inst.left) if inst.middle != inst.left else hi * 0.8
        start = inst.left
        art.set_qpos(np.array([start], dtype=np.float32))
        joints[inst.joint].set_drive_properties(5000.0, 200.0, 1e4)
        joints[inst.joint].set_drive_target(float(target))
        for _ in range(250):
            scene.step()
        q = float(art.get_qpos()[0])
        assert abs(q - target) < 0.1 * abs(target - start), f"{inst.name}: joint at {q:.3f}, driven to {target:.3f}"


def _force_firm_contact(env):
    """Pretend the hand holds the moving part firmly (stage 3): success also needs that state."""
    env.stage = 3


@pytest.mark.parametrize("task,protocol,threshold", [
    ("laptop", "mbabench", 0.95), ("laptop", "dp3", 0.8), ("toilet", "mbabench", 0.95), ("toilet", "dp3", 0.95),
])
def test_lid_success_fires_past_the_progress_threshold_and_not_before(task, protocol, threshold):
    env = make_env(get_task(f"dexart/{task}"), seed=0, render=False, protocol=protocol)
    env.reset(seed=0)
    inst, margin = env.instance, env.setting.progress_margin
    span = abs(inst.left - inst.middle) - margin
    below = inst.middle - (1 - threshold + 0.02) * span
    above = inst.middle - (1 - threshold - 0.02) * span
    env.set_joint(above)
    assert env.progress > threshold
    assert not env._success(), "an open lid without a firm grasp (stage < 3) is no success"
    env.set_joint(below)
    _force_firm_contact(env)
    assert not env._success()
    env.set_joint(above)
    _force_firm_contact(env)
    assert env._success()


@pytest.mark.parametrize("protocol,threshold", [("mbabench", 1.5), ("dp3", 1.2)])
def test_faucet_success_needs_the_openness_threshold(protocol, threshold):
    env = make_env(get_task("dexart/faucet"), seed=0, render=False, protocol=protocol)
    env.reset(seed=0)
    for sign in (1, -1):  # DexArt counts either turning direction
        env.set_joint(sign * (threshold - 0.05))
        _force_firm_contact(env)
        assert not env._success()
        env.set_joint(sign * (threshold + 0.05))
        _force_firm_contact(env)
        assert env._success()


@pytest.mark.parametrize("protocol,lift_ok", [("mbabench", False), ("dp3", True)])
def test_bucket_success_needs_an_upright_handle_and_a_lift(protocol, lift_ok):
    env = make_env(get_task("dexart/bucket"), seed=0, render=False, protocol=protocol)
    env.reset(seed=0)
    assert not env._success()
    env.set_joint(env.instance.middle)  # handle upright
    assert not env._success(), "no lift yet"
    pose = env.object.get_root_pose()
    env.object.set_root_pose(sapien.Pose(pose.p + np.array([0, 0, 0.2]), pose.q))  # 0.2 m: above DP3's 0.15, below 0.25
    env._update_cache()
    assert env.lift == pytest.approx(0.2, abs=1e-3)
    assert env._success() is lift_ok


def test_a_bucket_knocked_on_its_side_is_not_lifted():
    """PPO found that tipping the bucket raises its frame origin; the lift counts the lowest point."""
    env = make_env(get_task("dexart/bucket"), seed=0, render=False)
    env.reset(seed=0)
    pose = env.object.get_root_pose()
    radius = np.max(np.linalg.norm(env._body_vertices[:, :2], axis=1))
    side = sapien.Pose(pose.p + np.array([0, 0, radius]), [np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0])
    env.object.set_root_pose(side)
    env._update_cache()
    assert float(env.body_link.entity_pose.p[2]) - pose.p[2] > 0.09  # its origin rose by a radius ...
    assert env.lift < 0.02  # ... but it lies on the table


def test_a_finger_fits_between_the_folded_bucket_handle_and_the_wall():
    """Hooking the folded handle needs room for a ~2 cm finger beside the ~2 cm bar (suite version 3)."""
    env = make_env(get_task("dexart/bucket"), seed=0, render=False)
    env.reset(seed=0)
    assert env.joint_q == pytest.approx(np.pi / 2, abs=0.05)  # folded, resting on its joint limit
    bucket = env.body_link.entity_pose.to_transformation_matrix()
    handle = bucket[:3, :3].T @ (np.asarray(env.handle_pos) - bucket[:3, 3])  # body frame: folded along +x
    v = env._body_vertices
    wall = np.max(np.abs(v[(np.abs(v[:, 1]) < 0.05) & (v[:, 2] > 0.05), 0]))  # the wall's outside, beside it
    seg_half = 0.012  # the thickest handle segment's half width (objects._bucket)
    gap = abs(handle[0]) - seg_half - wall
    assert gap > 0.02, f"only {gap:.3f} m between the folded handle and the wall"


def test_the_forearm_lies_behind_the_wrist_along_the_hand():
    """The forearm stand-in extends back from the wrist along the hand's axis (suite version 3 fixed
    it lying across the wrist, which made it a post along the palm normal)."""
    env = make_env(get_task("dexart/laptop"), seed=0, render=False)
    env.reset(seed=0)
    forearm = env.links["forearm"]
    shape = forearm.get_collision_shapes()[0]
    world = forearm.entity_pose.to_transformation_matrix() @ shape.get_local_pose().to_transformation_matrix()
    fingers = env.palm_rot[:, 2]  # the hand's z axis points along the fingers
    assert abs(world[:3, 0] @ fingers) > 0.999  # SAPIEN capsules lie along their local x
    assert (world[:3, 3] - env.palm_pos) @ fingers == pytest.approx(-0.26, abs=1e-3)


def test_object_pose_is_in_the_robot_frame_and_turns_as_the_lid_opens():
    env = make_env(get_task("dexart/laptop"), seed=0, render=False)
    obs, _ = env.reset(seed=0)
    world = env.moving_link.entity_pose
    np.testing.assert_allclose(obs[C.OBJECT_POSE][:3], np.asarray(world.p) - np.asarray(env.setting.robot_base), atol=1e-5)
    q0 = obs[C.OBJECT_POSE][3:].copy()
    env.set_joint(1.2)
    q1 = env._object_pose()[3:]
    angle = 2 * np.arccos(min(1.0, abs(float(np.dot(q0, q1)))))
    assert angle == pytest.approx(1.0, abs=0.02)  # the lid turned from 0.2 to 1.2 rad about its hinge


def test_state_only_env_has_no_camera_keys_and_runs_with_the_22d_action():
    spec = get_task("dexart/bucket")
    env = make_env(spec, seed=1, render=False)
    check_env(env, spec, render=False)
    obs, _ = env.reset(seed=1)
    assert C.POINT_CLOUD not in obs and C.IMAGE not in obs
    assert obs[C.AGENT_POS].shape == (33,)
    before = env.palm_pos.copy()
    a = np.zeros(22, dtype=np.float32)
    a[2] = 1.0  # palm up at 1 m/s for 0.04 s
    env.step(a)
    assert env.palm_pos[2] - before[2] == pytest.approx(0.04, abs=0.01)


def test_point_cloud_lies_in_the_crop_box_with_the_imagined_hand(laptop_render):
    env, spec = laptop_render, get_task("dexart/laptop")
    check_env(env, spec, steps=2)
    obs, _ = env.reset(seed=3)
    check_obs(obs, spec)
    pc = obs[C.POINT_CLOUD]
    lo, hi = np.asarray(spec.crop_min), np.asarray(spec.crop_max)
    tol = 0.02 * np.maximum(np.abs(lo), np.abs(hi))  # multiplicative 0.5% noise after cropping
    assert np.all(pc[:, :3] >= lo - tol) and np.all(pc[:, :3] <= hi + tol)
    assert len(np.unique(pc[:, :3], axis=0)) > 500, "the laptop and hand should fill the cloud"
    assert pc[:, 3:].max() > 1.0, "colours are 0-255"
    hand = obs[C.IMAGINED_ROBOT]
    assert hand.shape == (96, 7)
    np.testing.assert_array_equal(hand[:, 3:], np.tile([0, 0, 1, 0], (96, 1)))
    palm = np.asarray(env.palm_pos) - np.asarray(env.setting.robot_base)
    assert np.all(np.linalg.norm(hand[:, :3] - palm, axis=1) < 0.3), "imagined points sit on the hand"
    assert obs[C.IMAGE].shape == (84, 84, 3) and obs[C.IMAGE].std() > 5


def test_keep_demo_is_success_at_any_step():
    assert keep_demo([{"success": False}, {"success": True}, {"success": False}])
    assert not keep_demo([{"success": False}] * 3)


def test_bad_protocol_and_split_are_clear_errors():
    with pytest.raises(MbabenchError, match="protocol"):
        make_env(get_task("dexart/laptop"), render=False, protocol="nope")
    with pytest.raises(MbabenchError, match="split"):
        make_env(get_task("dexart/laptop"), render=False, split="train")


def test_original_assets_path_names_the_missing_file(tmp_path, monkeypatch):
    monkeypatch.setenv(O.ASSETS_ENV, str(tmp_path))
    with pytest.raises(MbabenchError, match="laptop_joint_annotation.json"):
        O.instances("laptop")


def test_rendering_does_not_change_the_physics(laptop_render):
    """generate-demos probes episodes without cameras and replays the kept ones with cameras."""
    blind = make_env(get_task("dexart/laptop"), render=False)
    traces = []
    for env in (blind, laptop_render):
        obs, _ = env.reset(seed=123)
        rng = np.random.default_rng(0)
        trace = []
        for _ in range(10):
            obs, reward, *_ = env.step(rng.uniform(-1, 1, 22).astype(np.float32))
            trace.append(np.concatenate([[reward], obs[C.FULL_STATE]]))
        traces.append(np.stack(trace))
    np.testing.assert_array_equal(traces[0], traces[1])


def test_original_assets_layout_loads_instead_of_the_generated_objects(tmp_path, monkeypatch):
    """A stand-in for DexArt's assets/ folder (our own URDFs under PartNet ids) takes the assets path."""
    seen = O.PARTNET_IDS["laptop"][0]
    (tmp_path / "annotation").mkdir()
    ann = {}
    for pid, inst in zip(seen, O.procedural_instances("laptop") * 2):
        folder = tmp_path / "sapien" / str(pid)
        folder.mkdir(parents=True)
        (folder / "mobility.urdf").write_text(inst.urdf)
        ann[str(pid)] = {"left": 0.0, "middle": 1.5707963}
    import json

    (tmp_path / "annotation" / "laptop_joint_annotation.json").write_text(json.dumps(ann))
    monkeypatch.setenv(O.ASSETS_ENV, str(tmp_path))
    env = make_env(get_task("dexart/laptop"), seed=0, render=False)
    obs, info = env.reset(seed=0)
    assert info["instance"] in {str(p) for p in seen}
    assert env.moving_link.name == "lid" and env.progress == pytest.approx(0.0, abs=1e-3)
    # The handle point comes from the lid's collision vertices at `middle`: the free edge's centre.
    depth = O.procedural_instances("laptop")[seen.index(int(info["instance"])) % 11].handle_point[0]
    assert env.handle_local[0] == pytest.approx(depth, abs=1e-3) and abs(env.handle_local[1]) < 1e-3


@pytest.mark.parametrize("task", ("laptop", "bucket"))
def test_full_state_parts_lie_where_its_layout_says(task):
    from mbabench.suites.dexart.observations import full_state_dim, full_state_slices

    spec = get_task(f"dexart/{task}")
    env = make_env(spec, seed=0, render=False)
    obs, _ = env.reset(seed=0)
    env.close()
    full, part = obs[C.FULL_STATE], full_state_slices(spec.agent_pos_dim)
    assert full.shape == (full_state_dim(spec.agent_pos_dim),) == env.observation_space[C.FULL_STATE].shape
    assert part["stage"].stop == len(full)
    np.testing.assert_array_equal(full[part["agent_pos"]], obs[C.AGENT_POS])
    np.testing.assert_array_equal(full[part["object_pose"]], obs[C.OBJECT_POSE])
    assert full[part["stage"]].sum() == 1.0 and set(full[part["finger_contact"]]) <= {0.0, 1.0}


def test_an_unseeded_reset_takes_the_instance_of_its_episode_index():
    """The dp3 protocol's batched evaluation hands env k its episode index: instance k mod n, as DP3's
    one env stepping through the list; without one the env goes on to its next instance."""
    env = make_env(get_task("dexart/faucet"), render=False)
    n = len(env.unwrapped.instances)
    env.unwrapped.episode_index = n + 1
    env.reset()
    assert env.unwrapped.instance is env.unwrapped.instances[1] and env.unwrapped.episode_index is None
    env.reset()
    assert env.unwrapped.instance is env.unwrapped.instances[2 % n]
    env.close()


def _stand_in_assets(root, task, with_positions=True):
    """DexArt's assets/ layout with our own URDFs under the PartNet ids of `task`'s seen split."""
    import json

    seen = O.PARTNET_IDS[task][0]
    (root / "annotation").mkdir(parents=True)
    ann, positions = {}, {}
    for pid, inst in zip(seen, O.procedural_instances(task) * 2):
        folder = root / "sapien" / str(pid)
        folder.mkdir(parents=True)
        (folder / "mobility.urdf").write_text(inst.urdf)
        ann[str(pid)] = {"left": inst.left, "middle": inst.middle}
        positions[str(pid)] = list(inst.offset)
    (root / "annotation" / f"{task}_joint_annotation.json").write_text(json.dumps(ann))
    if with_positions:
        name = f"{task}_allegro_hand_xarm6_wrist_mounted_face_front_relative_position.json"
        (root / "annotation" / name).write_text(json.dumps(positions))


def test_original_faucet_assets_take_the_switch_links_origin_as_the_handle(tmp_path, monkeypatch):
    """DexArt's faucet handle point is the `switch` link's origin (docs/dexart.md#faucet), not the highest
    vertex of the handle, which the original-assets path used for every task."""
    _stand_in_assets(tmp_path, "faucet")
    monkeypatch.setenv(O.ASSETS_ENV, str(tmp_path))
    env = make_env(get_task("dexart/faucet"), seed=0, render=False)
    env.reset(seed=0)
    switch = next(j for j in env.object.get_active_joints() if j.name == "switch")
    assert env.moving_link.name == switch.child_link.name and np.allclose(env.handle_local, 0.0)
    assert np.allclose(env.handle_pos, np.asarray(switch.child_link.entity_pose.p), atol=1e-6)  # its origin, in the world
    env.close()


@pytest.mark.parametrize("task", ("faucet", "toilet", "bucket"))
def test_original_assets_without_their_relative_positions_are_an_error(tmp_path, monkeypatch, task):
    """DexArt raises for the faucet, toilet and bucket (only the laptop falls back to a default
    offset: the laptop stand-in above has no such file and loads)."""
    _stand_in_assets(tmp_path, task, with_positions=False)
    monkeypatch.setenv(O.ASSETS_ENV, str(tmp_path))
    with pytest.raises(MbabenchError, match=f"{task}_allegro_hand_xarm6_wrist_mounted_face_front_relative_position.json is missing"):
        make_env(get_task(f"dexart/{task}"), seed=0, render=False)
