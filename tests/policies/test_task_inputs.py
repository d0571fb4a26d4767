"""Per-task policy inputs from tasks.yaml: DexArt's imagined hand points, its unnormalized clouds, its 90 demos."""

import numpy as np
import pytest
import torch

from mbabench import constants as C
from mbabench.demos.dataset import DemoDataset
from mbabench.demos.store import write_store
from mbabench.errors import MbabenchError
from mbabench.policies import build_task_policy
from mbabench.profiles import resolve_profile
from mbabench.tasks import get_task, load_registry
from mbabench.profiles import task_profile

B, To = 2, 2


def _dexart_obs(spec, rng):
    return {C.POINT_CLOUD: torch.from_numpy(rng.standard_normal((B, To, spec.num_points, 3)).astype(np.float32)),
            C.IMAGINED_ROBOT: torch.from_numpy(rng.standard_normal((B, To, 96, 3)).astype(np.float32)),
            C.AGENT_POS: torch.from_numpy(rng.standard_normal((B, To, spec.agent_pos_dim)).astype(np.float32))}


@pytest.mark.parametrize("pid", ["dp3", "dp3_mba"])
def test_dexart_policies_read_the_imagined_hand_points(pid):
    spec = get_task("dexart/laptop")
    policy = build_task_policy(pid, spec, resolve_profile("smoke")).eval()
    assert C.IMAGINED_ROBOT in policy.obs_keys
    obs = _dexart_obs(spec, np.random.default_rng(0))
    moved = dict(obs, **{C.IMAGINED_ROBOT: obs[C.IMAGINED_ROBOT] + 5.0})  # only the hand points change
    host = policy.host if pid.endswith("_mba") else policy
    with torch.no_grad():
        assert not torch.allclose(host.encode(obs), host.encode(moved))
    assert C.IMAGINED_ROBOT not in build_task_policy(pid, get_task("metaworld/hammer"), resolve_profile("smoke")).obs_keys


def test_point_cloud_normalization_is_per_suite_as_dp3():
    smoke = resolve_profile("smoke")
    dexart = build_task_policy("dp3", get_task("dexart/faucet"), smoke)
    metaworld = build_task_policy("dp3", get_task("metaworld/hammer"), smoke)
    assert get_task("dexart/faucet").point_cloud_norm == "identity" and get_task("adroit/door").point_cloud_norm == "limits"
    assert C.POINT_CLOUD not in dexart.normalized_obs_keys and C.AGENT_POS in dexart.normalized_obs_keys
    assert C.POINT_CLOUD in metaworld.normalized_obs_keys
    # Identity: the encoder sees the raw cloud, whatever the fitted statistics.
    spec = get_task("dexart/faucet")
    obs = _dexart_obs(spec, np.random.default_rng(1))
    dexart.fit_normalizer({C.ACTION: np.random.rand(50, 22), C.AGENT_POS: np.random.rand(50, 32),
                           C.POINT_CLOUD: 100 * np.random.rand(50, 3)})
    seen = {}
    dexart.encoder.register_forward_hook(lambda m, inp, out: seen.setdefault("pc", inp[0][C.POINT_CLOUD]))
    with torch.no_grad():
        dexart.encode(obs)
    assert torch.equal(seen["pc"], obs[C.POINT_CLOUD].reshape(-1, spec.num_points, 3))


def test_imagined_points_share_the_cloud_normalization_under_limits():
    from mbabench.policies.dp3 import build_dp3

    policy = build_dp3(4, 9, resolve_profile("smoke").dp3, imagined_points=True, point_cloud_norm="limits")
    assert policy.normalizer_alias == {C.IMAGINED_ROBOT: C.POINT_CLOUD}
    with pytest.raises(MbabenchError, match="point_cloud_norm"):
        build_dp3(4, 9, resolve_profile("smoke").dp3, point_cloud_norm="minmax")


def test_dexart_trains_on_90_demos_from_the_registry_and_set_still_wins(tmp_path):
    spec = get_task("dexart/laptop")
    assert spec.training_overrides == {"training.max_train_episodes": 90}
    assert get_task("metaworld/hammer").training_overrides == {}
    assert task_profile(spec, "paper").training.max_train_episodes == 90
    assert task_profile(get_task("metaworld/hammer"), "paper").training.max_train_episodes is None
    assert task_profile(spec, "paper", {"training.max_train_episodes": "50"}).training.max_train_episodes == 50
    # 100 demos -> 2 held out, 98 left, 90 kept.
    rng = np.random.default_rng(0)
    eps = [{"point_cloud": rng.standard_normal((12, 8, 6)).astype(np.float32),
            "imagin_robot": rng.standard_normal((12, 96, 7)).astype(np.float32),
            "state": np.zeros((12, 32), np.float32), "action": np.zeros((12, 22), np.float32)} for _ in range(100)]
    path = write_store(tmp_path / "laptop.zarr", eps, {})
    ds = DemoDataset(path, obs_keys=(C.POINT_CLOUD, C.AGENT_POS, C.IMAGINED_ROBOT), max_train_episodes=90)
    assert len(ds.episodes) == 90 and len(ds.split_view("val").episodes) == 2
    assert ds[0][C.IMAGINED_ROBOT].shape == (To, 96, 3)


def _registry(tmp_path, extra: str) -> str:
    text = ("suites:\n  dexart:\n    expert: ppo\n    num_demos: 100\n    action_repeat: 1\n    action_dim: 22\n"
            "    agent_pos_dim: 32\n    camera: c\n    image_size: 84\n    depth_size: 84\n    num_points: 1024\n"
            "    success: end_of_episode\n    crop_min: [0, 0, 0]\n    crop_max: [1, 1, 1]\n"
            f"tasks:\n  - id: dexart/laptop\n    group: dexart\n    env_id: laptop\n    episode_length: 250\n"
            f"    object: link\n    object_note: n\n{extra}")
    p = tmp_path / "tasks.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("extra, message", [
    ("    training:\n      max_train_episodes: 0\n", "training.max_train_episodes must be a positive integer"),
    ("    training:\n      num_epochs: 10\n", "unknown training option 'num_epochs'"),
    ("    training: 90\n", "training must be a mapping"),
    ("    point_cloud_norm: minmax\n", "point_cloud_norm 'minmax'"),
    ("    imagined_points: maybe\n", "imagined_points must be true or false"),
])
def test_bad_task_inputs_name_the_task(tmp_path, extra, message):
    with pytest.raises(MbabenchError, match=message) as e:
        load_registry(_registry(tmp_path, extra))
    assert "dexart/laptop" in str(e.value)


def test_yaml_errors_give_the_line(tmp_path):
    p = _registry(tmp_path, "    training: [90\n")
    with pytest.raises(MbabenchError, match=r"not valid YAML \(line \d+, column \d+: ") as e:
        load_registry(p)
    assert len(str(e.value).splitlines()) == 1
