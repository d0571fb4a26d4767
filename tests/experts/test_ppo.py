"""The DexArt PPO expert: SB3 smoke training, resumable checkpoints, Parquet log, loading."""

from __future__ import annotations

import numpy as np
import pytest

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.tasks import get_task

pytest.importorskip("stable_baselines3")
pytest.importorskip("sapien")
pytest.importorskip("mani_skill")

from mbabench.experts import ppo  # noqa: E402
from mbabench.experts.settings import resolve_settings  # noqa: E402


def _train(spec, folder, resume=True, **fields):
    """`ppo.train` on the smoke profile with `--set ppo.FIELD=value` for each of `fields`."""
    return ppo.train(spec, folder, resolve_settings(spec, "smoke", {f"ppo.{k}": v for k, v in fields.items()}),
                     resume=resume)


def test_smoke_training_writes_a_resumable_checkpoint_and_a_log(tmp_path):
    spec = get_task("dexart/laptop")
    ckpt = _train(spec, tmp_path, resume=False, total_timesteps=256)
    assert ckpt == tmp_path / ppo.CHECKPOINT and ckpt.is_file()
    log = ppo.training_log(tmp_path)
    assert list(log.timesteps) == [128, 256]
    assert {"mean_return", "success_rate", "episodes", "fps"} <= set(log.columns)
    assert log.episodes.sum() == 1  # one 250-step laptop episode ended within 256 steps
    assert np.isfinite(log.mean_return.dropna()).all()

    _train(spec, tmp_path, total_timesteps=384)  # continues, does not restart
    log = ppo.training_log(tmp_path)
    assert list(log.timesteps) == [128, 256, 384]

    expert = ppo.load_expert(spec, tmp_path)
    from mbabench.suites.dexart import make_env

    env = make_env(spec, seed=0, render=False)
    obs, _ = env.reset(seed=0)
    a1, a2 = expert.act(obs), expert.act(obs)
    assert a1.shape == (22,) and np.array_equal(a1, a2), "deterministic actions"
    assert np.all(np.abs(a1) <= 1)
    with pytest.raises(MbabenchError, match="full_state"):
        expert.act({C.FULL_STATE: np.zeros(3, dtype=np.float32)})


def test_missing_expert_names_the_training_command(tmp_path):
    with pytest.raises(MbabenchError, match="mbabench train-expert --task dexart/faucet"):
        ppo.load_expert(get_task("dexart/faucet"), tmp_path)


def test_unknown_profile_is_a_clear_error(tmp_path):
    with pytest.raises(MbabenchError, match="unknown PPO profile 'huge'"):
        resolve_settings(get_task("dexart/laptop"), "huge")


def test_paper_profile_matches_dexart_readme():
    p = ppo.PROFILES["paper"]
    assert (p.n_envs, p.n_steps, p.batch_size, p.n_epochs, p.learning_rate) == (10, 2000, 500, 10, 1e-4)
    assert p.n_envs * p.n_steps == 20_000 and p.total_timesteps == 100_000_000


def test_vecnormalize_statistics_are_saved_and_applied_when_acting(tmp_path):
    spec = get_task("dexart/laptop")
    _train(spec, tmp_path, resume=False, total_timesteps=128, normalize=True)
    stats = np.load(tmp_path / ppo.NORMALIZE, allow_pickle=False)
    assert stats["obs_mean"].shape == (74,) and float(stats["obs_count"]) > 100
    assert np.any(stats["obs_mean"] != 0), "statistics must have been updated from the rollouts"

    expert = ppo.load_expert(spec, tmp_path)
    from mbabench.suites.dexart import make_env

    obs, _ = make_env(spec, seed=0, render=False).reset(seed=0)
    state = obs[C.FULL_STATE]
    normed = np.clip((state - stats["obs_mean"]) / np.sqrt(stats["obs_var"] + stats["epsilon"]), -10, 10)
    want, _ = expert.model.predict(normed.astype(np.float32), deterministic=True)
    np.testing.assert_allclose(expert.act(obs), np.clip(want, -1, 1), atol=1e-6)

    (tmp_path / ppo.NORMALIZE).unlink()
    with pytest.raises(MbabenchError, match="VecNormalize"):
        ppo.load_expert(spec, tmp_path)


def test_cpu_profile_normalizes_and_paper_profile_does_not():
    assert ppo.PROFILES["cpu"].normalize and not ppo.PROFILES["paper"].normalize


def test_discounted_returns_restart_at_each_episode():
    from mbabench.experts import ppo_warmstart

    rewards = np.array([1.0, 1.0, 1.0, 2.0, 2.0])
    starts = np.array([True, False, False, True, False])
    np.testing.assert_allclose(ppo_warmstart.discounted_returns(rewards, starts, 0.5),
                               [1.75, 1.5, 1.0, 3.0, 2.0])


def test_warm_start_clones_the_scripted_expert_into_the_actor(tmp_path):
    """One scripted faucet episode, cloned: the actor's mean tracks the scripted actions far better than
    at initialisation, the log-std is reset for exploration, and the checkpoint records the warm start."""
    import torch
    from stable_baselines3 import PPO

    from mbabench.experts import ppo_warmstart

    spec = get_task("dexart/faucet")
    data = ppo_warmstart.collect(spec, episodes=1, seed=0)
    assert data.kept == 1 and data.episode_starts.sum() == 1 and data.episode_starts[0]
    assert data.obs.shape == (len(data.actions), spec.agent_pos_dim + 42) and data.actions.shape[1] == 22

    env = ppo._vec_env(spec, 1, 0)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, policy_kwargs={"net_arch": [64, 64]}, device="cpu", seed=0)
    obs_t = torch.as_tensor(data.obs)

    def action_mse():
        with torch.no_grad():
            mean = model.policy.get_distribution(obs_t).distribution.mean.clamp(-1, 1)
        return float(torch.mean((mean - torch.as_tensor(data.actions)) ** 2))

    before = action_mse()
    stats = ppo_warmstart.clone(model, data, epochs=60, batch_size=64, log_std=-1.2)
    env.close()
    assert stats["action_mse"] == pytest.approx(action_mse(), rel=1e-4)
    assert stats["action_mse"] < 0.2 * before
    assert torch.allclose(model.policy.log_std, torch.full_like(model.policy.log_std, -1.2))

    _train(spec, tmp_path, resume=False, total_timesteps=128, warm_start_episodes=1)
    from mbabench.io import read_json

    meta = read_json(tmp_path / ppo.META)
    assert meta["warm_start"]["episodes"] == 1 and meta["profile"]["warm_start_episodes"] == 1


def test_negative_warm_start_is_a_clear_error():
    with pytest.raises(MbabenchError, match="ppo.warm_start_episodes must be an integer >= 0, got -1"):
        resolve_settings(get_task("dexart/faucet"), "smoke", {"ppo.warm_start_episodes": "-1"})


def test_warm_start_freezes_the_normalisation_it_fitted(tmp_path):
    """PPO's own rollouts must not move VecNormalize's statistics away from those the cloned actor was
    trained on (they did, and one PPO iteration took the faucet expert from 10/20 to 0/20)."""
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    from mbabench.experts import ppo_warmstart

    spec = get_task("dexart/faucet")
    _train(spec, tmp_path, resume=False, total_timesteps=256, normalize=True, warm_start_episodes=1, warm_start_epochs=2)
    saved = ppo._load_normalize(tmp_path / ppo.NORMALIZE)

    expected = RunningMeanStd(shape=saved["obs_mean"].shape)  # VecNormalize's prior, then the scripted steps
    expected.update(ppo_warmstart.collect(spec, 1, seed=0).obs.astype(np.float64))
    np.testing.assert_allclose(saved["obs_mean"], expected.mean, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(saved["obs_var"], expected.var, rtol=1e-6, atol=1e-8)


def test_dagger_round_adds_the_scripted_labels_of_the_clones_own_states():
    import torch
    from stable_baselines3 import PPO

    from mbabench.experts import ppo_warmstart

    spec = get_task("dexart/faucet")
    data = ppo_warmstart.collect(spec, episodes=1, seed=0)
    env = ppo._vec_env(spec, 1, 0)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, policy_kwargs={"net_arch": [32, 32]}, device="cpu", seed=0)
    ppo_warmstart.clone(model, data, epochs=5, log_std=-2.0)
    stats = ppo_warmstart.relabel(model, data, spec, rounds=1, episodes=1, epochs=2, log_std=-2.0)
    env.close()
    assert [s["round"] for s in stats] == [1] and stats[0]["beta"] == 0.5
    assert len(data.obs) < stats[0]["samples"] <= len(data.obs) + spec.episode_length
    assert np.isfinite(stats[0]["action_mse"]) and 0.0 <= stats[0]["mixture_success"] <= 1.0
    assert torch.allclose(model.policy.log_std, torch.full_like(model.policy.log_std, -2.0))


def test_resume_refuses_other_model_settings_and_the_legacy_zip(tmp_path):
    """The model is rebuilt from the asked settings: a resume under other PPO settings would train another
    model, and an SB3 zip beside no checkpoint of ours is refused by name (it is never opened)."""
    spec = get_task("dexart/laptop")
    _train(spec, tmp_path, resume=False, total_timesteps=128)
    before = (tmp_path / ppo.CHECKPOINT).read_bytes()
    with pytest.raises(MbabenchError, match=r"trained with other settings \(ppo.learning_rate: 0.0003 -> 0.001\)"):
        _train(spec, tmp_path, total_timesteps=256, learning_rate=1e-3)
    assert (tmp_path / ppo.CHECKPOINT).read_bytes() == before
    (tmp_path / ppo.CHECKPOINT).rename(tmp_path / ppo.LEGACY_CHECKPOINT)
    with pytest.raises(MbabenchError, match="an SB3 zip checkpoint, which mbabench no longer reads"):
        _train(spec, tmp_path, total_timesteps=256)
    with pytest.raises(MbabenchError, match="an SB3 zip checkpoint"):
        ppo.load_expert(spec, tmp_path)
