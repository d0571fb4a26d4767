"""VRL3 (Wang et al., NeurIPS 2022): the pixel actor-critic that generates DP3's Adroit demos (docs/vrl3.md).

DP3 downloads pickled VRL3 agents that need VRL3's source to unpickle; mbabench trains its own.
What is here, by the stages of docs/vrl3.md §1:

* Stage 1 (ImageNet pretraining of the encoder) cannot run here. The encoder starts from scratch
  by default; `encoder_weights` (a local `.pth`/`.pt` with a `state_dict` of VRL3's resnet6_32channel
  classifier, or a plain state dict) loads pretrained weights, non-strict, `module.` prefix stripped,
  the `fc` head ignored, as VRL3 does (§4.1).
* Stage 2 (offline RL on demos with a conservative Q loss, §6) runs when demonstrations are given
  (`demos=`: an `.npz` of DAPG-style paths, see `load_demo_paths`). DAPG's 25 human demos per task
  are not available here, so by default stage 2 is skipped and stage 3 starts from an empty buffer:
  VRL3 then behaves like DrQ-v2 with sparse rewards, which docs/vrl3.md §2.5 expects to learn much
  more slowly (VRL3's paper numbers assume the demos).
* Stage 3 (online RL, §7-§9): twin-Q critic on n-step returns with the safe-Q target, deterministic
  actor with a fixed small exploration σ, random-shift augmentation, encoder trained through the
  critic only, Polyak target critic, episode-uniform replay.

Deviations, each also noted where it happens: the replay buffer lives in memory (VRL3: episode files
and 4 loader workers; same sampling rule), a resumed run restores networks, optimisers, counters and
RNGs but not the replay buffer (it is refilled online), and the `cpu`/`smoke` profiles shrink batch,
width and budget. Checkpoints are state dicts (docs/style.md habit 12), never pickled agents.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mbabench import constants as C
from mbabench.checkpoint import resolve_device, rng_state, set_rng_state, truncate_log
from mbabench.errors import MbabenchError
from mbabench.io import append_parquet, read_json, torch_load, torch_save, write_json
from mbabench.tasks import TaskSpec

CHECKPOINT = "checkpoint.pt"
LOG = "vrl3_log.parquet"
PROFILE_FILE = "profile.json"
# VRL3's evaluation success: raw sub-steps with the goal achieved must exceed this (docs/vrl3.md §2.2).
SUCCESS_SUBSTEPS = {"hammer": 25, "door": 25, "pen": 20}
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


# =====================================================================================  profiles
@dataclasses.dataclass(frozen=True)
class VRL3Profile:
    """VRL3 hyperparameters (docs/vrl3.md §10); `paper` is the released config, the others shrink it."""

    name: str
    frames: int
    """stage-3 environment frames (raw steps = agent steps x action repeat); VRL3: 4.1 M for every task"""
    stage2_updates: int = 30_000
    """offline updates on the demos (only when demos are given)"""
    batch_size: int = 256
    replay_size: int = 1_000_000
    """transitions kept (FIFO by episode; VRL3 keeps 1 M)"""
    hidden_dim: int = 1024
    feature_dim: int = 50
    update_every_steps: int = 2
    """one update every this many agent steps"""
    nstep: int = 3
    discount: float = 0.99
    lr: float = 1e-4
    encoder_lr_scale: float = 1.0
    """encoder lr = lr x this (VRL3: 1 for door/hammer/pen)"""
    critic_target_tau: float = 0.01
    std: float = 0.01
    """stage-3 exploration sigma (constant: std0 = std1 = 0.01)"""
    stddev_clip: float = 0.3
    stage2_std: float = 0.1
    cql_weight: float = 1.0
    cql_temp: float = 1.0
    cql_n_random: int = 10
    safe_q_threshold: float = 200.0
    safe_q_factor: float = 0.5
    pretanh_threshold: float = 5.0
    pretanh_penalty: float = 1e-3
    aug_pad: int = 4
    eval_every_frames: int = 50_000
    eval_episodes: int = 25
    checkpoint_every_frames: int = 10_000
    min_replay_steps: int = 0
    """agent steps stored before the first update (VRL3: 0, no seed phase); small profiles warm up a little"""
    encoder_weights: str | None = None
    """stage 1 substitute: a local file of pretrained encoder weights; None trains the encoder from scratch"""

    def __post_init__(self):
        if self.frames <= 0 or self.batch_size <= 0 or self.nstep <= 0:
            raise MbabenchError(f"VRL3 profile {self.name}: frames, batch_size and nstep must be positive")


PROFILES = {
    "paper": VRL3Profile("paper", frames=4_100_000),
    # A CPU run: one task in a few hours on a shared laptop-class CPU. Same algorithm, smaller nets and batch.
    "cpu": VRL3Profile("cpu", frames=200_000, batch_size=32, replay_size=100_000, hidden_dim=256,
                       eval_every_frames=10_000, eval_episodes=5, checkpoint_every_frames=2_000, min_replay_steps=200),
    # Plumbing only: seconds.
    "smoke": VRL3Profile("smoke", frames=400, stage2_updates=2, batch_size=4, replay_size=2_000, hidden_dim=16,
                         eval_every_frames=200, eval_episodes=1, checkpoint_every_frames=100, min_replay_steps=10),
}


def get_profile(name: str, **overrides) -> VRL3Profile:
    if name not in PROFILES:
        raise MbabenchError(f"unknown VRL3 profile {name!r}; expected one of {', '.join(PROFILES)}")
    fields = {f.name for f in dataclasses.fields(VRL3Profile)}
    bad = set(overrides) - fields
    if bad:
        raise MbabenchError(f"unknown VRL3 profile field(s): {', '.join(sorted(bad))}")
    return dataclasses.replace(PROFILES[name], **{k: v for k, v in overrides.items() if v is not None})


# =====================================================================================  networks
def _weight_init(m: nn.Module) -> None:
    """DrQ-v2/VRL3 init for the heads: orthogonal Linear weights, zero bias."""
    if isinstance(m, nn.Linear):
        nn.init.orthogonal_(m.weight.data)
        if m.bias is not None:
            m.bias.data.fill_(0.0)


class ResNet6Encoder(nn.Module):
    """VRL3's resnet6_32channel with the fc head removed: (B, 3, 84, 84) uint8-range -> (B, 256).

    Stem 3x3 s2 (no padding, bias) -> 41x41, then four one-conv blocks (3x3, BN, ReLU, no skip)
    32 -> 32, 64 (s2), 128 (s2), 256 (s2) -> 6x6, global average pool (docs/vrl3.md §4.1).
    """

    repr_dim = 256

    def __init__(self, in_channels: int = 3):
        super().__init__()
        layers = [nn.Conv2d(in_channels, 32, 3, stride=2, bias=True), nn.BatchNorm2d(32), nn.ReLU(inplace=True)]
        for cin, cout, stride in ((32, 32, 1), (32, 64, 2), (64, 128, 2), (128, 256, 2)):
            layers += [nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(cout),
                       nn.ReLU(inplace=True)]
        self.net = nn.Sequential(*layers)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        frames = in_channels // 3
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN * frames).view(1, -1, 1, 1))
        self.register_buffer("std", torch.tensor(IMAGENET_STD * frames).view(1, -1, 1, 1))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = (obs / 255.0 - self.mean) / self.std
        return self.net(x).mean(dim=(2, 3))

    def load_pretrained(self, path: Path) -> None:
        """Stage-1 weights from a local file: VRL3's classifier checkpoint (`state_dict` key) or a plain dict."""
        state = torch_load(path)
        state = state.get("state_dict", state) if isinstance(state, dict) else state
        if not isinstance(state, dict):
            raise MbabenchError(f"{path}: expected a state dict of encoder weights")
        # VRL3's ResNet84 names its layers conv1/bn1/layer1..4; map them onto our Sequential in order.
        ours = [k for k in self.state_dict() if k.startswith("net.")]
        theirs = [k for k in (k.removeprefix("module.") for k in state) if not k.startswith("fc.")]
        values = {k.removeprefix("module."): v for k, v in state.items()}
        if len(theirs) != len(ours):
            raise MbabenchError(f"{path}: {len(theirs)} encoder tensors, resnet6_32channel has {len(ours)}")
        mapped = {}
        for a, b in zip(ours, theirs):
            if self.state_dict()[a].shape != values[b].shape:
                raise MbabenchError(f"{path}: {b} has shape {tuple(values[b].shape)}, expected {tuple(self.state_dict()[a].shape)}")
            mapped[a] = values[b]
        self.load_state_dict(mapped, strict=False)


class Actor(nn.Module):
    """Features (B, 280) -> tanh mean (B, A) and the pre-tanh output (B, A)."""

    def __init__(self, in_dim: int, action_dim: int, feature_dim: int, hidden_dim: int):
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(in_dim, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())
        self.policy = nn.Sequential(nn.Linear(feature_dim, hidden_dim), nn.ReLU(inplace=True),
                                    nn.Linear(hidden_dim, hidden_dim), nn.ReLU(inplace=True),
                                    nn.Linear(hidden_dim, action_dim))
        self.apply(_weight_init)

    def forward(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        pre_tanh = self.policy(self.trunk(h))
        return torch.tanh(pre_tanh), pre_tanh


class Critic(nn.Module):
    """Twin Q: features (B, 280), action (B, A) -> Q1, Q2 (B, 1), sharing one trunk."""

    def __init__(self, in_dim: int, action_dim: int, feature_dim: int, hidden_dim: int):
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(in_dim, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())

        def q():
            return nn.Sequential(nn.Linear(feature_dim + action_dim, hidden_dim), nn.ReLU(inplace=True),
                                 nn.Linear(hidden_dim, hidden_dim), nn.ReLU(inplace=True), nn.Linear(hidden_dim, 1))

        self.q1, self.q2 = q(), q()
        self.apply(_weight_init)

    def forward(self, h: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([self.trunk(h), action], dim=-1)
        return self.q1(x), self.q2(x)


def sample_action(mu: torch.Tensor, std: float, clip: float | None = None) -> torch.Tensor:
    """VRL3's "truncated normal": mu + clip(std*eps), clamped to (-1, 1) with a straight-through gradient."""
    noise = torch.randn_like(mu) * std
    if clip is not None:
        noise = noise.clamp(-clip, clip)
    x = mu + noise
    return x - x.detach() + x.detach().clamp(-1 + 1e-6, 1 - 1e-6)


def safe_q_target(y: torch.Tensor, threshold: float, factor: float) -> torch.Tensor:
    """VRL3's safe-Q: targets above threshold + 1 become threshold + (y - threshold)^factor (docs/vrl3.md §8.1)."""
    over = y > threshold + 1
    soft = threshold + (y - threshold).clamp(min=1.0).pow(factor)
    return torch.where(over, soft, y)


class RandomShift(nn.Module):
    """DrQ-v2 augmentation: replicate-pad `pad` px, then an integer shift in [0, 2*pad] per sample (bilinear grid_sample)."""

    def __init__(self, pad: int):
        super().__init__()
        self.pad = pad

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, _, h, w = x.shape
        if self.pad == 0:
            return x
        x = F.pad(x, (self.pad,) * 4, mode="replicate")
        eps = 1.0 / (h + 2 * self.pad)
        arange = torch.linspace(-1.0 + eps, 1.0 - eps, h + 2 * self.pad, device=x.device)[:h]
        arange = arange.unsqueeze(0).repeat(h, 1).unsqueeze(2)
        base = torch.cat([arange, arange.transpose(1, 0)], dim=2).unsqueeze(0).repeat(n, 1, 1, 1)
        shift = torch.randint(0, 2 * self.pad + 1, size=(n, 1, 1, 2), device=x.device, dtype=x.dtype)
        shift *= 2.0 / (h + 2 * self.pad)
        return F.grid_sample(x, base + shift, padding_mode="zeros", align_corners=False)


# =====================================================================================  agent
class VRL3Agent(nn.Module):
    """Encoder + actor + twin critic + target critic, with VRL3's stage-2/3 update (docs/vrl3.md §6-§8)."""

    def __init__(self, action_dim: int, sensor_dim: int, profile: VRL3Profile, device: str = "cpu"):
        super().__init__()
        self.profile = profile
        self.encoder = ResNet6Encoder()
        in_dim = ResNet6Encoder.repr_dim + sensor_dim  # 256 + 24: pixels concatenated with proprioception
        self.actor = Actor(in_dim, action_dim, profile.feature_dim, profile.hidden_dim)
        self.critic = Critic(in_dim, action_dim, profile.feature_dim, profile.hidden_dim)
        self.critic_target = Critic(in_dim, action_dim, profile.feature_dim, profile.hidden_dim)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.aug = RandomShift(profile.aug_pad)
        self.to(device)
        self.device = torch.device(device)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=profile.lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=profile.lr)
        self.update_encoder = profile.encoder_lr_scale > 0
        self.encoder_opt = torch.optim.Adam(self.encoder.parameters(), lr=profile.lr * max(profile.encoder_lr_scale, 1e-12))

    def features(self, image: torch.Tensor, sensor: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.encoder(image), sensor], dim=-1)

    @torch.no_grad()
    def act(self, image: np.ndarray, sensor: np.ndarray, std: float | None = None) -> np.ndarray:
        """(3, 84, 84) uint8, (24,) -> (A,) in [-1, 1]; deterministic (tanh mean) when std is None."""
        was_training = self.training
        self.eval()  # BN running statistics when acting, as VRL3
        img = torch.as_tensor(image, device=self.device).float().unsqueeze(0)
        sen = torch.as_tensor(sensor, device=self.device).float().unsqueeze(0)
        mu, _ = self.actor(self.features(img, sen))
        a = mu if std is None else sample_action(mu, std)
        self.train(was_training)
        return a[0].cpu().numpy().astype(np.float32)

    def update(self, batch: dict[str, torch.Tensor], stage: int = 3) -> dict[str, float]:
        """One VRL3 update on a batch (B = batch size): critic (+ CQL in stage 2), actor, target Polyak."""
        p = self.profile
        std = p.stage2_std if stage == 2 else p.std
        self.train()
        image = self.aug(batch["image"].float())
        next_image = self.aug(batch["next_image"].float())
        h = self.features(image, batch["sensor"])
        with torch.no_grad():
            next_h = self.features(next_image, batch["next_sensor"])  # no target encoder (§4.2)
        metrics = self._update_critic(h, batch["action"], batch["reward"], batch["discount"], next_h, std,
                                      conservative=stage == 2)
        metrics.update(self._update_actor(h.detach(), std))
        with torch.no_grad():
            for tp, op in zip(self.critic_target.parameters(), self.critic.parameters()):
                tp.lerp_(op, p.critic_target_tau)
        return metrics

    def critic_target_value(self, reward, discount, next_h, std) -> torch.Tensor:
        """y = R + gamma_n * min Q_targ(s', a'), with safe-Q applied (B, 1)."""
        p = self.profile
        with torch.no_grad():
            mu, _ = self.actor(next_h)
            next_action = sample_action(mu, std, p.stddev_clip)
            tq1, tq2 = self.critic_target(next_h, next_action)
            y = reward + discount * torch.min(tq1, tq2)
            return safe_q_target(y, p.safe_q_threshold, p.safe_q_factor)

    def _update_critic(self, h, action, reward, discount, next_h, std, conservative: bool) -> dict[str, float]:
        p = self.profile
        y = self.critic_target_value(reward, discount, next_h, std)
        q1, q2 = self.critic(h, action)
        loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        metrics = {"critic_loss": loss.item(), "q": q1.mean().item(), "target_q": y.mean().item()}
        if conservative and p.cql_weight > 0:
            cql = self._conservative_loss(h, action, next_h, q1, q2, std)
            loss = loss + cql
            metrics["cql_loss"] = cql.item()
        self.critic_opt.zero_grad(set_to_none=True)
        if self.update_encoder:
            self.encoder_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()
        if self.update_encoder:
            self.encoder_opt.step()
        return metrics

    def _conservative_loss(self, h, action, next_h, q1_data, q2_data, std) -> torch.Tensor:
        """Stage 2: w*T*logsumexp(Q/T) over 10 random + data + pi(s) + pi(s') actions at s, minus w*Q(s, a_data)."""
        p = self.profile
        b, a_dim = action.shape
        n = p.cql_n_random
        h_rep = h.unsqueeze(1).expand(b, n, h.shape[-1]).reshape(b * n, -1)
        rand = torch.empty(b * n, a_dim, device=h.device).uniform_(-1, 1)
        r1, r2 = self.critic(h_rep, rand)
        with torch.no_grad():
            pi_now = sample_action(self.actor(h.detach())[0], std, p.stddev_clip)
            pi_next = sample_action(self.actor(next_h)[0], std, p.stddev_clip)
        c1, c2 = self.critic(h, pi_now)
        n1, n2 = self.critic(h, pi_next)
        loss = 0.0
        for rq, dq, cq, nq in ((r1, q1_data, c1, n1), (r2, q2_data, c2, n2)):
            cat = torch.cat([rq.view(b, n), dq, cq, nq], dim=1)  # (B, 13)
            lse = torch.logsumexp(cat / p.cql_temp, dim=1).mean() * p.cql_temp
            loss = loss + p.cql_weight * (lse - dq.mean())
        return loss

    def _update_actor(self, h, std) -> dict[str, float]:
        p = self.profile
        mu, pre_tanh = self.actor(h)
        action = sample_action(mu, std, p.stddev_clip)
        q1, q2 = self.critic(h, action)
        loss = -torch.min(q1, q2).mean()
        loss = loss + p.pretanh_penalty * (pre_tanh.abs() - p.pretanh_threshold).clamp(min=0).pow(2).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.actor_opt.step()
        return {"actor_loss": loss.item()}

    # ------------------------------------------------------------------ checkpoints (state dicts)
    def state(self) -> dict:
        return {"encoder": self.encoder.state_dict(), "actor": self.actor.state_dict(),
                "critic": self.critic.state_dict(), "critic_target": self.critic_target.state_dict(),
                "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
                "encoder_opt": self.encoder_opt.state_dict()}

    def load_state(self, state: dict, with_optimizers: bool = True) -> None:
        for name in ("encoder", "actor", "critic", "critic_target"):
            getattr(self, name).load_state_dict(state[name])
        if with_optimizers:
            for name in ("actor_opt", "critic_opt", "encoder_opt"):
                getattr(self, name).load_state_dict(state[name])


# =====================================================================================  replay
class ReplayBuffer:
    """Episode-uniform n-step replay (docs/vrl3.md §9), in memory, FIFO by episode.

    VRL3 writes episodes to files read by 4 loader workers; the sampling rule is the same: an episode
    uniformly, then a start index uniformly. Each episode holds L+1 observations and L transitions.
    """

    def __init__(self, capacity: int, nstep: int, discount: float, rng: np.random.Generator):
        self.capacity, self.nstep, self.discount, self.rng = capacity, nstep, discount, rng
        self.episodes: list[dict[str, np.ndarray]] = []
        self.size = 0

    def add_episode(self, ep: dict[str, np.ndarray]) -> None:
        n = len(ep["action"])
        if n < 1:
            return
        if len(ep["image"]) != n + 1:
            raise MbabenchError("replay episode needs one more observation than actions")
        self.episodes.append(ep)
        self.size += n
        while self.size > self.capacity and len(self.episodes) > 1:
            self.size -= len(self.episodes.pop(0)["action"])

    def __len__(self) -> int:
        return self.size

    def sample(self, batch_size: int, device: torch.device) -> dict[str, torch.Tensor]:
        """n-step batch: R = sum_i (prod_{j<i} gamma d_j) r_i, gamma_n = prod gamma d_i (truncated at episode end)."""
        cols = {k: [] for k in ("image", "sensor", "action", "reward", "discount", "next_image", "next_sensor")}
        for e in self.rng.integers(len(self.episodes), size=batch_size):
            ep = self.episodes[e]
            length = len(ep["action"])
            # VRL3 starts only full n-step windows (index in [1, len - n + 1] of its obs-inclusive episodes)
            t = int(self.rng.integers(0, max(length - self.nstep, 0) + 1))
            end = min(t + self.nstep, length)
            ret, disc = 0.0, 1.0
            for i in range(t, end):
                ret += disc * ep["reward"][i]
                disc *= self.discount * ep["discount"][i]
            cols["image"].append(ep["image"][t])
            cols["sensor"].append(ep["sensor"][t])
            cols["action"].append(ep["action"][t])
            cols["reward"].append([ret])
            cols["discount"].append([disc])
            cols["next_image"].append(ep["image"][end])
            cols["next_sensor"].append(ep["sensor"][end])
        return {k: torch.as_tensor(np.asarray(v), device=device).float() if k not in ("image", "next_image")
                else torch.as_tensor(np.asarray(v), device=device) for k, v in cols.items()}


# =====================================================================================  env I/O
def _pixels(obs: dict) -> np.ndarray:
    """(84, 84, 3) uint8 -> (3, 84, 84), VRL3's channels-first frame (frame stack 1)."""
    return np.ascontiguousarray(obs[C.IMAGE].transpose(2, 0, 1))


def _make_env(spec: TaskSpec, **kwargs):
    from mbabench.suites.adroit import make_env

    return make_env(spec, point_cloud=False, **kwargs)  # VRL3 sees pixels + hand joints only


def run_episode(env, agent: VRL3Agent, seed: int, std: float | None) -> tuple[dict[str, np.ndarray], float, int]:
    """Roll one episode; returns the replay episode, the (rescaled) return and raw goal sub-steps."""
    obs, _ = env.reset(seed=seed)
    images, sensors, actions, rewards, discounts = [_pixels(obs)], [obs[C.AGENT_POS]], [], [], []
    ret, goal = 0.0, 0
    done = False
    while not done:
        a = agent.act(images[-1], sensors[-1], std=std)
        obs, r, terminated, truncated, info = env.step(a)
        images.append(_pixels(obs))
        sensors.append(obs[C.AGENT_POS])
        actions.append(a)
        rewards.append(r)
        discounts.append(0.0 if terminated else 1.0)  # time-limit ends keep discount 1 (§2.4)
        ret += r
        goal += info["goal_achieved_substeps"]
        done = terminated or truncated
    ep = {"image": np.stack(images), "sensor": np.stack(sensors).astype(np.float32),
          "action": np.stack(actions).astype(np.float32), "reward": np.asarray(rewards, np.float32),
          "discount": np.asarray(discounts, np.float32)}
    return ep, ret, goal


def evaluate(env, agent: VRL3Agent, spec: TaskSpec, episodes: int, seed: int) -> dict[str, float]:
    """VRL3's eval: deterministic actions; success when goal sub-steps > 25 (door, hammer) / > 20 (pen)."""
    rets, successes = [], []
    for k in range(episodes):
        _, ret, goal = run_episode(env, agent, seed=seed + k, std=None)
        rets.append(ret)
        successes.append(goal > SUCCESS_SUBSTEPS[spec.name])
    return {"return": float(np.mean(rets)), "success_rate": float(np.mean(successes))}


def load_demo_paths(path: Path, spec: TaskSpec) -> list[dict]:
    """DAPG-style demos from an `.npz`: for path k, `actions_k` (T, A), `qpos_k`, `qvel_k` and the task's
    extra init-state key (`board_pos_k` hammer, `door_body_pos_k` door, `desired_orien_k` pen).
    (DAPG ships them as a pickle; convert once with numpy so nothing is unpickled here.)"""
    extra = {"hammer": "board_pos", "door": "door_body_pos", "pen": "desired_orien"}[spec.name]
    try:
        data = np.load(path)
    except (OSError, ValueError) as e:
        raise MbabenchError(f"{path}: not a readable .npz of demos ({e})") from None
    paths, k = [], 0
    while f"actions_{k}" in data:
        try:
            init = {key: np.asarray(data[f"{key}_{k}"], np.float64) for key in ("qpos", "qvel", extra)}
        except KeyError as e:
            raise MbabenchError(f"{path}: demo {k} lacks {e.args[0]}") from None
        paths.append({"actions": np.asarray(data[f"actions_{k}"], np.float32), "init_state_dict": init})
        k += 1
    if not paths:
        raise MbabenchError(f"{path}: no demos (expected arrays actions_0, qpos_0, qvel_0, {extra}_0, ...)")
    return paths


def replay_demos(spec: TaskSpec, paths: list[dict], seed: int) -> list[dict[str, np.ndarray]]:
    """Render demos into replay episodes as VRL3 does: action repeat 1, reset to the demo's initial state (§2.5)."""
    demo_spec = dataclasses.replace(spec, action_repeat=1, episode_length=10**9)
    env = _make_env(demo_spec)
    out = []
    try:
        for p in paths:
            obs, _ = env.reset(seed=seed, options={"initial_state_dict": p["init_state_dict"]})
            ep = {"image": [_pixels(obs)], "sensor": [obs[C.AGENT_POS]], "action": [], "reward": [], "discount": []}
            for a in np.clip(p["actions"], -1, 1):
                obs, r, terminated, _, _ = env.step(a.astype(np.float32))
                ep["image"].append(_pixels(obs))
                ep["sensor"].append(obs[C.AGENT_POS])
                ep["action"].append(a.astype(np.float32))
                ep["reward"].append(r)
                ep["discount"].append(0.0 if terminated else 1.0)
                if terminated:
                    break
            out.append({k: np.asarray(v, dtype=np.uint8 if k == "image" else np.float32) for k, v in ep.items()})
    finally:
        env.close()
    return out


# =====================================================================================  training
def train(spec: TaskSpec, out: Path, profile: str = "cpu", budget: int | None = None, device: str = "auto",
          resume: bool = True, encoder_weights: str | Path | None = None, demos: str | Path | None = None,
          seed: int = 1, console=None) -> Path:
    """Train VRL3 on one Adroit task; returns `<out>/checkpoint.pt`. `budget` overrides the profile's frames.

    Resumable: the checkpoint (every `checkpoint_every_frames` and at the end) holds networks,
    optimisers, counters and RNG states; the replay buffer is refilled online after a resume.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    if spec.suite != "adroit":
        raise MbabenchError(f"{spec.id}: VRL3 is the Adroit expert")
    prof = get_profile(profile, frames=budget, encoder_weights=str(encoder_weights) if encoder_weights else None)
    dev = resolve_device(device)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / CHECKPOINT
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    agent = VRL3Agent(spec.action_dim, spec.agent_pos_dim, prof, dev)
    counters = {"frame": 0, "step": 0, "episode": 0, "stage2_done": False}
    if resume and ckpt_path.exists():
        ckpt = torch_load(ckpt_path, map_location=dev)
        if ckpt["task"] != spec.id:
            raise MbabenchError(f"{ckpt_path} is a checkpoint of {ckpt['task']}, not {spec.id}")
        old = ckpt["profile"].get("name")
        if (ckpt["profile"].get("hidden_dim"), ckpt["profile"].get("feature_dim")) != (prof.hidden_dim, prof.feature_dim):
            raise MbabenchError(f"{ckpt_path} was trained with the {old!r} profile's network sizes; "
                                f"resume with --profile {old} or start over with --no-resume")
        agent.load_state(ckpt["agent"])
        counters = dict(ckpt["counters"])
        set_rng_state(ckpt["rng"], numpy_rng=rng)
        truncate_log(out / LOG, "frame", last=counters["frame"])  # rows written after that checkpoint will be redone
    else:
        (out / LOG).unlink(missing_ok=True)  # a fresh run starts a fresh log
        if prof.encoder_weights:
            if not Path(prof.encoder_weights).is_file():
                raise MbabenchError(f"encoder weights not found: {prof.encoder_weights}")
            agent.encoder.load_pretrained(Path(prof.encoder_weights))
    write_json(out / PROFILE_FILE, {"task": spec.id, **dataclasses.asdict(prof)})

    def save() -> None:
        torch_save({"task": spec.id, "profile": dataclasses.asdict(prof), "agent": agent.state(),
                    "counters": counters, "rng": rng_state(numpy_rng=rng)}, ckpt_path)

    log_rows: list[dict] = []

    def log(kind: str, **values) -> None:
        log_rows.append({"task": spec.id, "kind": kind, "frame": counters["frame"], "step": counters["step"],
                         "episode": counters["episode"], "wall_time": time.time(),
                         **{k: values.get(k, math.nan) for k in ("return", "success", "success_rate",
                                                                  "critic_loss", "actor_loss", "q")}})

    def flush() -> None:
        if log_rows:
            append_parquet(out / LOG, log_rows)
            log_rows.clear()

    replay = ReplayBuffer(prof.replay_size, prof.nstep, prof.discount, rng)
    train_env = _make_env(spec)
    eval_env = _make_env(spec)
    try:
        if demos is not None and not counters["stage2_done"]:
            for ep in replay_demos(spec, load_demo_paths(Path(demos), spec), seed):
                replay.add_episode(ep)
            for i in range(prof.stage2_updates):
                metrics = agent.update(replay.sample(prof.batch_size, agent.device), stage=2)
            if prof.stage2_updates:
                log("stage2", **metrics)
            counters["stage2_done"] = True
            save()
        # Stage 3. One "step" = one agent step = action_repeat frames; updates every 2 steps from step 0.
        columns = [TextColumn(f"VRL3 {spec.id}"), BarColumn(), MofNCompleteColumn(), TextColumn("frames"),
                   TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[status]}")]
        with Progress(*columns, console=console, transient=False) as progress:
            bar = progress.add_task("train", total=prof.frames, completed=counters["frame"], status="")
            last_eval = counters["frame"] // prof.eval_every_frames
            last_ckpt = counters["frame"] // prof.checkpoint_every_frames
            if counters["frame"] == 0:
                res = evaluate(eval_env, agent, spec, prof.eval_episodes, seed=10_000)
                log("eval", **res)
            metrics: dict[str, float] = {}
            while counters["frame"] < prof.frames:
                obs, _ = train_env.reset(seed=int(rng.integers(2**31)))
                ep = {"image": [_pixels(obs)], "sensor": [obs[C.AGENT_POS]], "action": [], "reward": [], "discount": []}
                ret, goal, done = 0.0, 0, False
                while not done:
                    a = agent.act(ep["image"][-1], ep["sensor"][-1], std=prof.std)
                    obs, r, terminated, truncated, info = train_env.step(a)
                    done = terminated or truncated
                    ep["image"].append(_pixels(obs))
                    ep["sensor"].append(obs[C.AGENT_POS])
                    ep["action"].append(a)
                    ep["reward"].append(r)
                    ep["discount"].append(0.0 if terminated else 1.0)
                    ret += r
                    goal += info["goal_achieved_substeps"]
                    counters["step"] += 1
                    counters["frame"] += spec.action_repeat
                    # VRL3 samples only finished episodes; the first update waits for one (and min_replay_steps).
                    if (counters["step"] % prof.update_every_steps == 0 and replay.episodes
                            and len(replay) >= prof.min_replay_steps):
                        metrics = agent.update(replay.sample(prof.batch_size, agent.device), stage=3)
                    progress.update(bar, completed=min(counters["frame"], prof.frames))
                replay.add_episode({k: np.asarray(v, dtype=np.uint8 if k == "image" else np.float32)
                                    for k, v in ep.items()})
                counters["episode"] += 1
                log("train", **{"return": ret, "success": float(goal > SUCCESS_SUBSTEPS[spec.name])}, **metrics)
                if counters["frame"] // prof.eval_every_frames > last_eval or counters["frame"] >= prof.frames:
                    last_eval = counters["frame"] // prof.eval_every_frames
                    res = evaluate(eval_env, agent, spec, prof.eval_episodes, seed=10_000 + counters["frame"])
                    log("eval", **res)
                    progress.update(bar, status=f"eval success {res['success_rate']:.2f} return {res['return']:.2f}")
                    flush()
                if counters["frame"] // prof.checkpoint_every_frames > last_ckpt:
                    last_ckpt = counters["frame"] // prof.checkpoint_every_frames
                    save()
                    flush()
        save()
        flush()
    finally:
        train_env.close()
        eval_env.close()
    return ckpt_path


# =====================================================================================  expert
def _checkpoint_path(spec: TaskSpec, checkpoint: Path | None) -> Path:
    from mbabench.experts import find_checkpoint

    return find_checkpoint(spec, checkpoint, CHECKPOINT, "VRL3")


class VRL3Expert:
    """A trained VRL3 agent as a demo expert: deterministic tanh-mean actions from image + hand joints."""

    needs_render = True  # acts on the camera image: demo generation renders every attempt

    def __init__(self, agent: VRL3Agent):
        self.agent = agent
        self.agent.eval()

    def reset(self) -> None:
        pass  # frame stack 1: the agent is memoryless

    def act(self, obs: dict) -> np.ndarray:
        return self.agent.act(_pixels(obs), obs[C.AGENT_POS], std=None)


def load_expert(spec: TaskSpec, checkpoint: Path | None = None) -> VRL3Expert:
    path = _checkpoint_path(spec, checkpoint)
    ckpt = torch_load(path)
    if ckpt.get("task") != spec.id:
        raise MbabenchError(f"{path} is a VRL3 checkpoint of {ckpt.get('task')}, not {spec.id}")
    fields = {f.name for f in dataclasses.fields(VRL3Profile)}
    prof = VRL3Profile(**{k: v for k, v in ckpt["profile"].items() if k in fields})
    agent = VRL3Agent(spec.action_dim, spec.agent_pos_dim, prof, "cpu")
    agent.load_state(ckpt["agent"], with_optimizers=False)
    return VRL3Expert(agent)


def read_profile(out: Path) -> dict:
    """The resolved profile a training run wrote (for reports)."""
    return read_json(Path(out) / PROFILE_FILE)
