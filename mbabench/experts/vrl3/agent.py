"""The VRL3 agent: encoder + actor + twin critic + target critic, with VRL3's stage-2/3 update (docs/vrl3.md#losses)."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mbabench.experts.vrl3.config import VRL3Profile
from mbabench.experts.vrl3.networks import Actor, Critic, RandomShift, ResNet6Encoder, safe_q_target, sample_action


class VRL3Agent(nn.Module):
    """Encoder + actor + twin critic + target critic, with VRL3's stage-2/3 update (docs/vrl3.md#losses)."""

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
            next_h = self.features(next_image, batch["next_sensor"])  # no target encoder (docs/vrl3.md#actor-and-critic)
        metrics = self._update_critic(h, batch["action"], batch["reward"], batch["discount"], next_h, std,
                                      conservative=stage == 2)
        bc_weight = p.stage2_bc_weight if stage == 2 else 0.0
        metrics.update(self._update_actor(h.detach(), std, batch["action"], bc_weight))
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
        # pi(s) keeps its graph, as VRL3's update_critic_vrl3: the encoder also gets the conservative
        # loss's gradient through the actor (the actor's own stray gradient is cleared before its step)
        pi_now = sample_action(self.actor(h)[0], std, p.stddev_clip)
        with torch.no_grad():
            pi_next = sample_action(self.actor(next_h)[0], std, p.stddev_clip)
        c1, c2 = self.critic(h, pi_now)
        n1, n2 = self.critic(h, pi_next)
        loss = 0.0
        for rq, dq, cq, nq in ((r1, q1_data, c1, n1), (r2, q2_data, c2, n2)):
            cat = torch.cat([rq.view(b, n), dq, cq, nq], dim=1)  # (B, 13)
            lse = torch.logsumexp(cat / p.cql_temp, dim=1).mean() * p.cql_temp
            loss = loss + p.cql_weight * (lse - dq.mean())
        return loss

    def _update_actor(self, h, std, data_action=None, bc_weight: float = 0.0) -> dict[str, float]:
        p = self.profile
        mu, pre_tanh = self.actor(h)
        action = sample_action(mu, std, p.stddev_clip)
        q1, q2 = self.critic(h, action)
        loss = -torch.min(q1, q2).mean()
        loss = loss + p.pretanh_penalty * (pre_tanh.abs() - p.pretanh_threshold).clamp(min=0).pow(2).mean()
        if bc_weight > 0:  # VRL3's BC term: MSE of the (tanh) mean to the batch's actions, demo data only in stage 2
            loss = loss + bc_weight * F.mse_loss(mu, data_action)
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
