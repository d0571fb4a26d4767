"""`mbabench generate-demos` on a DexArt task: a PPO expert's episode becomes a store the trainer reads."""

from __future__ import annotations

import numpy as np
import pytest

from mbabench import constants as C
from mbabench.tasks import get_task

pytest.importorskip("sapien")
pytest.importorskip("mani_skill")
pytest.importorskip("stable_baselines3")


def _rendering_task(task_id: str):
    """The task's spec, or skip where SAPIEN cannot render (no Vulkan device)."""
    from mbabench.errors import MbabenchError
    from mbabench.suites.dexart import make_env

    spec = get_task(task_id)
    try:
        make_env(spec, render=True).close()
    except MbabenchError as e:
        if "found no Vulkan device" not in str(e):  # only a machine without Vulkan skips; any other error fails
            raise
        pytest.skip(f"no Vulkan device for SAPIEN rendering: {e}")
    return spec


def test_generate_demos_cli_writes_a_dexart_store_the_dataset_accepts(tmp_path):
    from typer.testing import CliRunner

    from mbabench.cli import app
    from mbabench.demos.dataset import DemoDataset
    from mbabench.demos.store import DemoStore, store_path
    from mbabench.experts import expert_dir
    from mbabench.experts import ppo
    from mbabench.experts.settings import resolve_settings

    spec = _rendering_task("dexart/laptop")
    experts = tmp_path / "experts"
    ppo.train(spec, expert_dir(experts, spec), resolve_settings(spec, "smoke", {"ppo.total_timesteps": 128}), resume=False)

    out = tmp_path / "data"
    result = CliRunner().invoke(app, ["generate-demos", "--tasks", "dexart/laptop", "--episodes", "1", "--no-filter",
                                      "--expert", str(experts), "--out", str(out)])
    assert result.exit_code == 0, result.output
    path = store_path(out, spec.id)
    store = DemoStore(path)
    assert store.num_episodes == 1
    steps = store.num_steps
    assert steps == spec.episode_length  # an untrained expert never succeeds, so the episode runs to the horizon
    assert store.arrays["point_cloud"].shape == (steps, 1024, 6)
    assert store.arrays["imagin_robot"].shape == (steps, 96, 7)
    assert store.arrays["img"].shape == (steps, 84, 84, 3)
    assert store.arrays["state"].shape == (steps, 32)
    assert store.arrays["action"].shape == (steps, 22)
    pose = store.arrays["object_pose"]
    assert pose.shape == (steps, 7)
    np.testing.assert_allclose(np.linalg.norm(pose[:, 3:], axis=1), 1.0, atol=1e-4)
    assert store.attrs["suite_version"] == C.SUITE_VERSION["dexart"]
    assert store.attrs["env_protocol"] == "dp3"  # made in DP3's fork of DexArt, as DP3's demos

    ds = DemoDataset(path, obs_keys=(C.POINT_CLOUD, C.AGENT_POS, C.IMAGINED_ROBOT), split="all", with_object_motion=True)
    item = ds[0]
    assert item[C.POINT_CLOUD].shape == (2, 1024, 3)
    assert item[C.IMAGINED_ROBOT].shape == (2, 96, 3)
    assert item[C.ACTION].shape == (16, 22)
    assert item[C.OBJECT_MOTION].shape == (16, 9)


def test_generate_demos_with_the_scripted_expert_keeps_a_successful_episode(tmp_path):
    """`--dexart-expert scripted`: no checkpoint needed; the kept episode succeeded and says which expert made it."""
    from typer.testing import CliRunner

    from mbabench.cli import app
    from mbabench.demos.store import DemoStore, store_path
    from mbabench.errors import MbabenchError

    spec = _rendering_task("dexart/toilet")
    out = tmp_path / "data"
    result = CliRunner().invoke(app, ["generate-demos", "--tasks", "dexart/toilet", "--episodes", "1",
                                      "--dexart-expert", "scripted", "--out", str(out)])
    assert result.exit_code == 0, result.output
    store = DemoStore(store_path(out, spec.id))
    assert store.num_episodes == 1
    assert store.num_steps < spec.episode_length  # a lid episode ends at its success
    assert store.attrs["expert"] == "dexart_scripted"
    assert store.arrays["point_cloud"].shape == (store.num_steps, 1024, 6)

    # The complete store is reused for the same expert, and asking for another expert is refused, not silently served.
    again = ["generate-demos", "--tasks", "dexart/toilet", "--episodes", "1", "--out", str(out), "--dexart-expert"]
    assert CliRunner().invoke(app, again + ["scripted"]).exit_code == 0
    other = CliRunner().invoke(app, again + ["ppo"])
    assert isinstance(other.exception, MbabenchError) and "dexart_scripted" in str(other.exception)
    assert DemoStore(store_path(out, spec.id)).num_steps == store.num_steps


def test_unknown_dexart_expert_is_a_clear_error(tmp_path):
    from typer.testing import CliRunner

    from mbabench.cli import app

    from mbabench.errors import MbabenchError

    result = CliRunner().invoke(app, ["generate-demos", "--tasks", "dexart/toilet", "--episodes", "1",
                                      "--dexart-expert", "rl", "--out", str(tmp_path)])
    assert isinstance(result.exception, MbabenchError) and "--dexart-expert" in str(result.exception)
    assert not (tmp_path / "dexart").exists()


def test_demos_are_made_in_dp3s_fork_of_dexart_and_metaworld_in_its_one_env():
    """DP3 generated its DexArt demos with its fork's relaxed thresholds and bucket early stop; the
    generation (and eval-expert, which scores its attempts) builds DexArt's env that way."""
    import importlib

    from mbabench.demos.generate import demo_env_kwargs

    assert demo_env_kwargs(importlib.import_module("mbabench.suites.dexart")) == {"protocol": "dp3"}
    assert demo_env_kwargs(importlib.import_module("mbabench.suites.metaworld")) == {}


def test_a_store_is_only_reused_by_the_expert_checkpoint_that_made_it(tmp_path, monkeypatch):
    """A retrained PPO checkpoint under the same folder must not be served the old checkpoint's demos, nor
    have its episodes mixed with a killed run's kept ones: the store and the partial folder carry the
    expert files' SHA-256."""
    import torch
    from typer.testing import CliRunner

    from mbabench.cli import app
    from mbabench.demos.generate import _expert_fingerprint
    from mbabench.demos.store import DemoStore, store_path
    from mbabench.experts import expert_dir
    from mbabench.experts import ppo
    from pathlib import Path

    from mbabench.experts.settings import resolve_settings

    spec = _rendering_task("dexart/laptop")
    experts = tmp_path / "data" / "experts"  # the default folder, seen from tmp_path
    ppo.train(spec, expert_dir(experts, spec), resolve_settings(spec, "smoke", {"ppo.total_timesteps": 128}), resume=False)
    out = tmp_path / "data"
    args = ["generate-demos", "--tasks", "dexart/laptop", "--episodes", "1", "--no-filter", "--dexart-expert", "ppo",
            "--expert", str(experts), "--out", str(out)]
    assert CliRunner().invoke(app, args).exit_code == 0
    path = store_path(out, spec.id)
    made_by = DemoStore(path).attrs["expert_sha256"]
    assert made_by == _expert_fingerprint(spec, experts, "ppo")
    monkeypatch.chdir(tmp_path)  # `--expert ppo` names a kind: its checkpoint is the default folder's
    assert _expert_fingerprint(spec, Path("ppo"), "ppo") == made_by
    assert CliRunner().invoke(app, args).exit_code == 0  # the same expert: the store is reused as it is

    checkpoint = expert_dir(experts, spec) / ppo.CHECKPOINT  # "retrain": other weights, same file name
    state = torch.load(checkpoint, weights_only=True)
    weights = next(v for v in state["policy"].values() if torch.is_tensor(v) and v.is_floating_point())
    weights.add_(0.5)
    torch.save(state, checkpoint)
    assert _expert_fingerprint(spec, experts, "ppo") != made_by
    before = {p: p.read_bytes() for p in path.rglob("*") if p.is_file()}
    result = CliRunner().invoke(app, args)
    assert result.exit_code != 0 and "another checkpoint of the ppo expert" in str(result.exception)
    assert {p: p.read_bytes() for p in path.rglob("*") if p.is_file()} == before  # nothing on disk lost
