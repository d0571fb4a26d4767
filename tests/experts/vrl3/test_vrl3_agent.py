"""VRL3 agent: updates learn, safe-Q bounds the target, replay returns are n-step, checkpoints round-trip."""

import dataclasses

import numpy as np
import pytest
import torch

from mbabench.errors import MbabenchError
from mbabench.experts.settings import resolve_settings
from mbabench.experts.vrl3 import PROFILES, ReplayBuffer, VRL3Agent, load_expert, safe_q_target
from mbabench.io import torch_load, torch_save
from mbabench.tasks import get_task

torch.set_num_threads(1)
TINY = dataclasses.replace(PROFILES["smoke"], hidden_dim=32, batch_size=8)


def _batch(b=8, a=28, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"image": torch.randint(0, 256, (b, 3, 84, 84), generator=g, dtype=torch.uint8),
            "next_image": torch.randint(0, 256, (b, 3, 84, 84), generator=g, dtype=torch.uint8),
            "sensor": torch.randn(b, 24, generator=g), "next_sensor": torch.randn(b, 24, generator=g),
            "action": torch.rand(b, a, generator=g) * 2 - 1, "reward": torch.rand(b, 1, generator=g) * 3,
            "discount": torch.full((b, 1), 0.99**3)}


@pytest.mark.numerics
def test_update_reduces_critic_loss_on_a_fixed_batch():
    torch.manual_seed(0)
    agent = VRL3Agent(28, 24, dataclasses.replace(TINY, lr=1e-3))  # VRL3's 1e-4 needs more steps than a unit test
    batch = _batch()
    losses = [agent.update(batch)["critic_loss"] for _ in range(30)]
    assert np.isfinite(losses).all()
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5])


def test_stage2_update_adds_the_conservative_term():
    torch.manual_seed(0)
    agent = VRL3Agent(28, 24, TINY)
    m = agent.update(_batch(), stage=2)
    assert np.isfinite(m["cql_loss"]) and np.isfinite(m["actor_loss"])


def test_safe_q_bound():
    y = torch.linspace(-50.0, 1e5, 10_001).unsqueeze(1)
    out = safe_q_target(y, threshold=200.0, factor=0.5)
    below = y <= 201
    assert torch.equal(out[below], y[below])  # untouched up to threshold + 1
    assert torch.all(out[~below] <= 200 + torch.sqrt(y[~below] - 200) + 1e-4)
    assert torch.all(out[~below] > 200) and torch.all(torch.diff(out[:, 0]) >= -1e-4)  # monotone
    # in the agent: a huge reward cannot push the TD target past the bound
    agent = VRL3Agent(28, 24, TINY)
    h = torch.randn(4, 280)
    target = agent.critic_target_value(torch.full((4, 1), 1e6), torch.ones(4, 1), h, std=0.1)
    assert torch.all(target <= 200 + (target.new_tensor(1e6) + 10) ** 0.5)


def test_replay_n_step_return_stops_at_a_terminal():
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(capacity=100, nstep=3, discount=0.5, rng=rng)
    n = 3
    buf.add_episode({"image": np.arange(n + 1, dtype=np.uint8).reshape(-1, 1, 1, 1).repeat(3, 1),
                     "sensor": np.zeros((n + 1, 24), np.float32), "action": np.zeros((n, 28), np.float32),
                     "reward": np.array([1.0, 2.0, 4.0], np.float32), "discount": np.array([1.0, 1.0, 0.0], np.float32)})
    b = buf.sample(16, torch.device("cpu"))
    # a 3-step episode has one full 3-step window: R = 1 + 0.5*2 + 0.25*4, gamma_n = 0 (terminal)
    np.testing.assert_allclose(b["reward"][:, 0].numpy(), 3.0)
    np.testing.assert_allclose(b["discount"][:, 0].numpy(), 0.0)
    assert torch.all(b["next_image"][:, 0, 0, 0] == 3)


def test_replay_is_fifo_by_episode():
    buf = ReplayBuffer(capacity=5, nstep=1, discount=0.99, rng=np.random.default_rng(0))
    for k in range(3):
        buf.add_episode({"image": np.full((4, 3, 1, 1), k, np.uint8), "sensor": np.zeros((4, 24), np.float32),
                         "action": np.zeros((3, 28), np.float32), "reward": np.zeros(3, np.float32),
                         "discount": np.ones(3, np.float32)})
    assert len(buf) == 3 and buf.episodes[0]["image"][0, 0, 0, 0] == 2


def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    agent = VRL3Agent(28, 24, TINY)
    agent.update(_batch())
    path = tmp_path / "ck.pt"
    torch_save({"agent": agent.state(), "rng": {"numpy": np.random.default_rng(3).bit_generator.state}}, path)
    loaded = torch_load(path)
    other = VRL3Agent(28, 24, TINY)
    other.load_state(loaded["agent"])
    img, sen = np.full((3, 84, 84), 7, np.uint8), np.linspace(-1, 1, 24).astype(np.float32)
    np.testing.assert_array_equal(agent.act(img, sen), other.act(img, sen))
    assert loaded["rng"]["numpy"] == np.random.default_rng(3).bit_generator.state
    for a, b in zip(agent.critic_opt.state_dict()["state"].values(), other.critic_opt.state_dict()["state"].values()):
        assert torch.equal(a["exp_avg"], b["exp_avg"])


def test_missing_checkpoint_names_the_training_command(tmp_path):
    with pytest.raises(MbabenchError, match="mbabench train-expert --task adroit/door"):
        load_expert(get_task("adroit/door"), tmp_path)


def test_profiles():
    door = get_task("adroit/door")
    assert PROFILES["paper"].frames == 4_100_000 and PROFILES["paper"].batch_size == 256
    assert resolve_settings(door, "cpu", {"vrl3.frames": "123"}).config.frames == 123
    with pytest.raises(MbabenchError, match="unknown VRL3 profile 'gpu'"):
        resolve_settings(door, "gpu")
    with pytest.raises(MbabenchError, match="unknown field 'batchsize'"):
        resolve_settings(door, "cpu", {"vrl3.batchsize": "3"})


def test_pretrained_weights_load_from_our_own_encoders_state_dict(tmp_path):
    """`--encoder` with a state dict saved from this encoder used to fail: its normalisation buffers
    were counted as weights ("33 encoder tensors, resnet6_32channel has 31")."""
    from mbabench.experts.vrl3.networks import ResNet6Encoder

    trained, fresh = ResNet6Encoder(), ResNet6Encoder()
    with torch.no_grad():
        for p in trained.parameters():
            p.add_(1.0)
    torch_save(trained.state_dict(), tmp_path / "encoder.pt")
    fresh.load_pretrained(tmp_path / "encoder.pt")
    assert all(torch.equal(a, b) for a, b in zip(fresh.state_dict().values(), trained.state_dict().values()))
