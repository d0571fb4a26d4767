"""The flow-matching head and the policy that uses it (a `DiffusionPolicy` whose `make_head` makes one)."""

from __future__ import annotations

import dataclasses

import torch
import torch.nn.functional as F
from torch import nn

from mbabench.errors import MbabenchError
from mbabench.policies.policy import DiffusionPolicy
from mbabench.policies.unet1d import ConditionalUnet1D, UNetConfig


@dataclasses.dataclass(frozen=True)
class FlowConfig:
    num_steps: int = 10
    """Euler steps from noise (t = 0) to a chunk (t = 1) per sampled chunk"""
    time_scale: float = 100.0
    """t in [0, 1] is fed to the UNet's sinusoidal step embedding as t * time_scale (DDPM's step range)"""

    def __post_init__(self):
        if self.num_steps < 1:
            raise MbabenchError(f"flow.num_steps must be >= 1, got {self.num_steps}")
        if self.time_scale <= 0:
            raise MbabenchError(f"flow.time_scale must be > 0, got {self.time_scale}")


class FlowHead(nn.Module):
    """Learns p(x | cond) for x (B, horizon, dim) by conditional flow matching; samples by Euler integration."""

    def __init__(self, dim: int, horizon: int, cond_dim: int, unet: UNetConfig, config: FlowConfig):
        super().__init__()
        unet.check_horizon(horizon)
        self.model = ConditionalUnet1D(dim, cond_dim, unet)
        self.config = config
        self.dim, self.horizon, self.cond_dim = dim, horizon, cond_dim

    def velocity(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return self.model(x, t * self.config.time_scale, cond).float()  # fp32 arithmetic under bf16 autocast

    def loss(self, x1: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """x1 (B, T, D) normalized targets -> MSE between the predicted and the path's velocity, x1 - z.

        Noise and t come from torch's global RNG, so a seeded (and resumed) run is reproducible."""
        z = torch.randn(x1.shape, device=x1.device)
        t = torch.rand(x1.shape[0], device=x1.device)
        xt = (1 - t)[:, None, None] * z + t[:, None, None] * x1
        return F.mse_loss(self.velocity(xt, t, cond), x1 - z)

    @torch.no_grad()
    def sample(self, cond: torch.Tensor, generator: torch.Generator | list[torch.Generator] | None = None,
               num_steps: int | None = None) -> torch.Tensor:
        """cond (B, C) -> (B, T, D) by `num_steps` (default `config.num_steps`) Euler steps from Gaussian noise;
        `generator` may be one per row, as for mbabench's diffusion head (an episode's own noise)."""
        shape = (self.horizon, self.dim)
        if isinstance(generator, (list, tuple)):
            if len(generator) != cond.shape[0]:
                raise ValueError(f"{len(generator)} generators for a batch of {cond.shape[0]}")
            x = torch.stack([torch.randn(shape, generator=g, device=g.device) for g in generator])
        else:
            device = cond.device if generator is None else generator.device
            x = torch.randn((cond.shape[0], *shape), generator=generator, device=device)
        x = x.to(cond.device)
        n = num_steps or self.config.num_steps
        for i in range(n):
            t = torch.full((cond.shape[0],), i / n, device=cond.device)
            x = x + self.velocity(x, t, cond) / n
        return x


class FlowPolicy(DiffusionPolicy):
    """DP3's policy with flow heads: `scheduler_config` holds the `FlowConfig` (see `build_dp3`'s head_config)."""

    def make_head(self, dim: int, cond_dim: int) -> FlowHead:
        return FlowHead(dim, self.horizon, cond_dim, self.unet_config, self.scheduler_config)
