"""A diffusion head: a conditional UNet plus a diffusers DDIM scheduler, with `loss` and `sample`.

Both DP and DP3 (and MBA's object head) are this: given a global condition (B, C), learn and sample
sequences (B, T, D) in normalized units. The scheduler is diffusers' `DDIMScheduler` with DP3's
settings (docs/protocol.md#noise-scheduler): 100 training steps, squaredcos_cap_v2, clip_sample,
set_alpha_to_one, steps_offset 0; DP3 predicts the clean `sample`, DP the noise (`epsilon`)
(docs/protocol.md#image-diffusion-policy-dp).
"""

from __future__ import annotations

import dataclasses

import torch
import torch.nn.functional as F
from torch import nn

from mbabench.errors import MbabenchError
from mbabench.policies.unet1d import ConditionalUnet1D, UNetConfig

PREDICTION_TYPES = ("sample", "epsilon")
BETA_SCHEDULES = ("linear", "scaled_linear", "squaredcos_cap_v2")  # what diffusers' DDIMScheduler implements


@dataclasses.dataclass(frozen=True)
class SchedulerConfig:
    num_train_timesteps: int = 100
    num_inference_steps: int = 10
    """DDIM denoising steps per sampled chunk (DP3: 10)"""
    prediction_type: str = "sample"
    """`sample` (DP3) or `epsilon` (DP)"""
    beta_schedule: str = "squaredcos_cap_v2"

    def __post_init__(self):
        if self.prediction_type not in PREDICTION_TYPES:
            raise MbabenchError(f"prediction_type must be one of {', '.join(PREDICTION_TYPES)}, got {self.prediction_type!r}")
        if self.beta_schedule not in BETA_SCHEDULES:
            raise MbabenchError(f"beta_schedule must be one of {', '.join(BETA_SCHEDULES)}, got {self.beta_schedule!r}")
        if not 1 <= self.num_inference_steps <= self.num_train_timesteps:
            raise MbabenchError(f"num_inference_steps must be in 1..{self.num_train_timesteps}, got {self.num_inference_steps}")

    def make(self):
        from diffusers import DDIMScheduler

        return DDIMScheduler(num_train_timesteps=self.num_train_timesteps, beta_start=1e-4, beta_end=0.02,
                             beta_schedule=self.beta_schedule, clip_sample=True, set_alpha_to_one=True,
                             steps_offset=0, prediction_type=self.prediction_type)


class DiffusionHead(nn.Module):
    """Learns p(x | cond) for x (B, horizon, dim) with DDPM training and DDIM sampling."""

    def __init__(self, dim: int, horizon: int, cond_dim: int, unet: UNetConfig, scheduler: SchedulerConfig):
        super().__init__()
        unet.check_horizon(horizon)
        self.model = ConditionalUnet1D(dim, cond_dim, unet)
        self.scheduler = scheduler.make()
        self.scheduler_config = scheduler
        self.dim, self.horizon, self.cond_dim = dim, horizon, cond_dim

    def loss(self, x0: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """x0 (B, T, D) clean normalized target, cond (B, C) -> scalar MSE over all B*T*D entries.

        Noise and timesteps come from torch's global RNG, so a seeded (and resumed) run is reproducible.
        """
        noise = torch.randn(x0.shape, device=x0.device)
        t = torch.randint(0, self.scheduler.config.num_train_timesteps, (x0.shape[0],), device=x0.device).long()
        noisy = self.scheduler.add_noise(x0, noise, t)
        pred = self.model(noisy, t, cond).float()  # under bf16 autocast: the loss is reduced in fp32
        target = x0 if self.scheduler_config.prediction_type == "sample" else noise
        return F.mse_loss(pred, target)

    @torch.no_grad()
    def sample(self, cond: torch.Tensor, generator: torch.Generator | list[torch.Generator] | None = None,
               num_steps: int | None = None) -> torch.Tensor:
        """cond (B, C) -> (B, T, D) by `num_steps` (default `num_inference_steps`) DDIM steps (eta 0) from Gaussian noise.

        `generator` may be a list of B generators, one per row: row b's noise then depends on its own
        generator only, so an episode samples the same actions whether it runs alone or in a batch.
        """
        shape = (self.horizon, self.dim)
        if isinstance(generator, (list, tuple)):
            if len(generator) != cond.shape[0]:
                raise ValueError(f"{len(generator)} generators for a batch of {cond.shape[0]}")
            x = torch.stack([torch.randn(shape, generator=g, device=g.device) for g in generator])
        else:
            x = torch.randn((cond.shape[0], *shape), generator=generator, device=cond.device if generator is None else generator.device)
        x = x.to(cond.device)
        # A scheduler instance carries the timestep list, so the head owns one and resets it per call.
        self.scheduler.set_timesteps(num_steps or self.scheduler_config.num_inference_steps, device=cond.device)
        for t in self.scheduler.timesteps:
            out = self.model(x, t.to(cond.device), cond).float()  # the scheduler's arithmetic stays fp32
            x = self.scheduler.step(out, t, x).prev_sample
        return x
