"""DP (image Diffusion Policy): a ResNet-18 GroupNorm image encoder on the shared diffusion policy.

DP's CNN image settings (docs/protocol.md#image-diffusion-policy-dp): ResNet-18 from scratch with
GroupNorm, random crop in training and center crop in eval, agent_pos concatenated (512 + S per frame), the same UNet and
DP3's training protocol, but `epsilon` prediction. The image size and crop for MetaWorld are open
(docs/protocol.md#open-choices; DP3 stored 128x128 renders); our suites render 84x84 for every task, so DP's 76-of-84 crop applies.
"""

from __future__ import annotations

import dataclasses

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.policies.diffusion_head import SchedulerConfig
from mbabench.policies.encoders import ImageEncoder
from mbabench.policies.policy import DiffusionPolicy
from mbabench.policies.unet1d import UNetConfig


@dataclasses.dataclass(frozen=True)
class DPConfig:
    horizon: int = 16
    n_obs_steps: int = 2
    n_action_steps: int = 8
    image_size: int = 84
    """images are resized to this before cropping (the suites render 84x84)"""
    crop_size: int = 76
    """random (train) / center (eval) crop; DP: 76 of 84"""
    unet: UNetConfig = UNetConfig()
    scheduler: SchedulerConfig = SchedulerConfig(prediction_type="epsilon", num_inference_steps=10)

    def __post_init__(self):
        if not 0 < self.crop_size <= self.image_size:
            raise MbabenchError(f"dp: crop_size ({self.crop_size}) must be in 1..image_size ({self.image_size})")


def build_dp(action_dim: int, agent_pos_dim: int, config: DPConfig = DPConfig(), **_point_inputs) -> DiffusionPolicy:
    """DP sees the image and agent_pos only; the point-cloud inputs of a task (`imagined_points`, ...) do not apply."""
    encoder = ImageEncoder(agent_pos_dim, config.image_size, config.crop_size)
    return DiffusionPolicy(encoder, (C.IMAGE, C.AGENT_POS), {C.AGENT_POS: agent_pos_dim},
                           action_dim, config.horizon, config.n_obs_steps, config.n_action_steps, config.unet, config.scheduler)
