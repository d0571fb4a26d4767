"""DP3 (3D Diffusion Policy): the point-cloud + state encoder on the shared diffusion policy.

Defaults are DP3's `dp3.yaml` (docs/protocol.md §2): xyz PointNet to 64 + agent_pos MLP (64, 64),
2 obs frames -> 256-d condition, UNet (512, 1024, 2048), DDIM 100/10 with `sample` prediction.
`simple_dp3_unet()` is Simple-DP3's smaller denoiser (down dims (128, 256, 384), one block per level).
"""

from __future__ import annotations

import dataclasses

from mbabench import constants as C
from mbabench.policies.diffusion_head import SchedulerConfig
from mbabench.policies.encoders import DP3Encoder
from mbabench.policies.policy import DiffusionPolicy
from mbabench.policies.unet1d import UNetConfig


def simple_dp3_unet() -> UNetConfig:
    return UNetConfig(down_dims=(128, 256, 384), blocks_per_level=1, mid_blocks=1)


@dataclasses.dataclass(frozen=True)
class DP3Config:
    horizon: int = 16
    n_obs_steps: int = 2
    n_action_steps: int = 8
    encoder_output_dim: int = 64
    """PointNet projection width (DP3: 64)"""
    state_mlp: tuple[int, ...] = (64, 64)
    """agent_pos MLP widths (DP3: (64, 64))"""
    use_pc_color: bool = False
    """DP3 keeps xyz only"""
    unet: UNetConfig = UNetConfig()
    scheduler: SchedulerConfig = SchedulerConfig(prediction_type="sample", num_inference_steps=10)


def build_dp3(action_dim: int, agent_pos_dim: int, config: DP3Config = DP3Config(), **_) -> DiffusionPolicy:
    channels = 6 if config.use_pc_color else 3
    encoder = DP3Encoder(agent_pos_dim, channels, config.encoder_output_dim, config.state_mlp)
    return DiffusionPolicy(encoder, (C.POINT_CLOUD, C.AGENT_POS), {C.POINT_CLOUD: channels, C.AGENT_POS: agent_pos_dim},
                           action_dim, config.horizon, config.n_obs_steps, config.n_action_steps, config.unet, config.scheduler)
