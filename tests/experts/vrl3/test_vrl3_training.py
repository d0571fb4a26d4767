"""VRL3 training end to end on the smoke profile: stage 2 from demos, stage 3, log, checkpoint, resume, expert."""

import dataclasses
import os

import numpy as np
import pandas as pd
import pytest
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

from mbabench.errors import MbabenchError  # noqa: E402
from mbabench.experts import load_expert, train_expert  # noqa: E402
from mbabench.experts.vrl3 import CHECKPOINT, LOG, ReplayBuffer, load_demo_paths  # noqa: E402
from mbabench.io import torch_load  # noqa: E402
from mbabench.suites import make_env  # noqa: E402
from mbabench.tasks import get_task  # noqa: E402

torch.set_num_threads(1)


def _demo_file(tmp_path, spec):
    """Two short DAPG-style demos recorded from reset states (the real ones are DAPG's human demos)."""
    env = make_env(spec, render=False)
    arrays, rng = {}, np.random.default_rng(0)
    for k in range(2):
        env.reset(seed=k)
        state = env.get_env_state()
        arrays |= {f"qpos_{k}": state["qpos"], f"qvel_{k}": state["qvel"], f"door_body_pos_{k}": state["door_body_pos"],
                   f"actions_{k}": rng.uniform(-1, 1, (6, spec.action_dim))}
    env.close()
    path = tmp_path / "door_demos.npz"
    np.savez(path, **arrays)
    return path


def test_smoke_training_with_demos_resumes_and_loads(tmp_path, monkeypatch):
    # 20-step episodes keep the test fast; everything else is the registry's door task
    spec = dataclasses.replace(get_task("adroit/door"), episode_length=20)
    demos = _demo_file(tmp_path, spec)
    assert len(load_demo_paths(demos, spec)) == 2
    settings = {"vrl3.stage2_bc_weight": 1.0, "vrl3.eval_every_frames": 100, "vrl3.snapshots": True}
    ckpt = train_expert(spec, out=tmp_path / "experts", profile="smoke", overrides={"vrl3.frames": 200, **settings},
                        device="cpu", demos=demos)
    assert ckpt.name == CHECKPOINT and ckpt.is_file()
    # a snapshot right after stage 2 (frame 0) and one per evaluation (at the end of the 40-frame episode
    # that crosses each 100 frames, and at the end), each loadable as an expert
    snaps = sorted(p.name for p in (ckpt.parent / "snapshots").glob("*.pt"))
    assert snaps == ["frame00000000.pt", "frame00000120.pt", "frame00000200.pt"]
    assert torch_load(ckpt.parent / "snapshots" / snaps[0])["counters"] == {"frame": 0, "step": 0, "episode": 0,
                                                                            "stage2_done": True}
    load_expert(spec, ckpt.parent / "snapshots" / snaps[0])
    log = pd.read_parquet(ckpt.parent / LOG)
    assert {"stage2", "train", "eval"} <= set(log["kind"])
    assert log.loc[log.kind == "train", "critic_loss"].notna().any()  # stage 3 updated the critic
    assert torch_load(ckpt)["counters"]["frame"] == 200
    # resume to a larger budget (the same settings otherwise): continues from frame 200, stage 2 is not redone,
    # the demos are back in replay
    added = []
    monkeypatch.setattr("mbabench.experts.vrl3.training.ReplayBuffer.add_episode",
                        lambda self, ep, _orig=ReplayBuffer.add_episode: (added.append(len(ep["action"])), _orig(self, ep)))
    train_expert(spec, out=tmp_path / "experts", profile="smoke", overrides={"vrl3.frames": 280, **settings}, device="cpu",
                 demos=demos)
    assert added[:2] == [6, 6]  # the two 6-step demos first, then online episodes
    log2 = pd.read_parquet(ckpt.parent / LOG)
    assert torch_load(ckpt)["counters"]["frame"] == 280 and (log2.kind == "stage2").sum() == 1
    expert = load_expert(spec, tmp_path / "experts")
    env = make_env(spec, point_cloud=False)
    obs, _ = env.reset(seed=0)
    a1, a2 = expert.act(obs), expert.act(obs)
    assert a1.shape == (spec.action_dim,) and np.array_equal(a1, a2) and np.all(np.abs(a1) <= 1)
    env.close()


def test_bad_inputs(tmp_path):
    spec = get_task("adroit/door")
    with pytest.raises(MbabenchError, match="encoder weights not found"):
        train_expert(spec, out=tmp_path, profile="smoke", overrides={"vrl3.encoder_weights": tmp_path / "none.pt"},
                     device="cpu")
    with pytest.raises(MbabenchError, match="not a readable"):
        load_demo_paths(tmp_path / "none.npz", spec)
    with pytest.raises(MbabenchError, match="is a VRL3 checkpoint of|no VRL3 expert"):
        load_expert(get_task("adroit/pen"), tmp_path)


def test_demo_store_replays_into_the_recorded_episodes(tmp_path):
    """`--demos <store>`: generate-demos' episodes, replayed from their seeds, are the recorded ones (images too)."""
    from mbabench.demos.generate import generate
    from mbabench.demos.store import DemoStore, episode_actions, store_path
    from mbabench.experts.vrl3 import demo_episodes

    spec = get_task("adroit/door")
    generate([spec], episodes=1, out=tmp_path, expert="adroit_scripted")
    store = DemoStore(store_path(tmp_path, spec.id))
    (ep,) = demo_episodes(episode_actions(store_path(tmp_path, spec.id), spec.id), spec, seed=0)
    np.testing.assert_array_equal(ep["action"], store.arrays["action"])
    np.testing.assert_array_equal(ep["image"][:-1].transpose(0, 2, 3, 1), store.arrays["img"])
    np.testing.assert_allclose(ep["sensor"][:-1], store.arrays["state"])
    assert ep["reward"][-1] > 0  # the door is open at the end: VRL3's sparse reward is positive
    with pytest.raises(MbabenchError, match="not adroit/pen"):
        episode_actions(store_path(tmp_path, spec.id), "adroit/pen")


def test_a_resumed_run_refills_its_replay_buffer_before_updating(tmp_path, monkeypatch):
    """The buffer is not checkpointed: a resumed agent used to update as soon as one fresh episode was
    in, on the demos and that episode alone."""
    from mbabench.experts.vrl3.config import PROFILES

    spec = dataclasses.replace(get_task("adroit/door"), episode_length=20)
    demos = _demo_file(tmp_path, spec)
    train_expert(spec, out=tmp_path / "experts", profile="smoke", overrides={"vrl3.frames": 200}, device="cpu", demos=demos)
    sampled_at = []
    monkeypatch.setattr("mbabench.experts.vrl3.training.ReplayBuffer.sample",
                        lambda self, *a, _orig=ReplayBuffer.sample, **k: (sampled_at.append(len(self)), _orig(self, *a, **k))[1])
    train_expert(spec, out=tmp_path / "experts", profile="smoke", overrides={"vrl3.frames": 360}, device="cpu", demos=demos)
    demo_steps, refill = 12, PROFILES["smoke"].resume_refill_steps  # two 6-step demos; 30 steps
    assert sampled_at and min(sampled_at) >= demo_steps + refill  # the second fresh episode's end, not the first's


def test_the_settings_are_recorded_and_a_resume_under_other_settings_is_refused(tmp_path):
    from mbabench.experts.settings import read_settings

    spec = dataclasses.replace(get_task("adroit/door"), episode_length=20)  # 40 frames per episode
    out, folder = tmp_path / "experts", tmp_path / "experts" / "adroit" / "door"
    train_expert(spec, out=out, profile="smoke", overrides={"vrl3.frames": 40}, device="cpu")
    record = read_settings(folder)
    assert (record["task"], record["expert"], record["profile"]) == ("adroit/door", "vrl3", "smoke")
    assert record["vrl3"]["frames"] == 40 and record["vrl3"]["hidden_dim"] == 16
    before = (folder / CHECKPOINT).read_bytes()
    with pytest.raises(MbabenchError, match=r"other settings \(vrl3.hidden_dim: 16 -> 32; vrl3.nstep: 3 -> 2\)"):
        train_expert(spec, out=out, profile="smoke", overrides={"vrl3.frames": 80, "vrl3.hidden_dim": 32,
                                                                 "vrl3.nstep": 2}, device="cpu")
    assert (folder / CHECKPOINT).read_bytes() == before and read_settings(folder) == record
    # more frames and another evaluation period train the same agent further
    train_expert(spec, out=out, profile="smoke", overrides={"vrl3.frames": 80, "vrl3.eval_every_frames": 40}, device="cpu")
    assert torch_load(folder / CHECKPOINT)["counters"]["frame"] == 80 and read_settings(folder)["vrl3"]["frames"] == 80
