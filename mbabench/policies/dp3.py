"""DP3 (3D Diffusion Policy): the point-cloud + state encoder on the shared diffusion policy.

Defaults are DP3's `dp3.yaml` (docs/protocol.md#dp3-policy): xyz PointNet to 64 + agent_pos MLP (64, 64),
2 obs frames -> 256-d condition, UNet (512, 1024, 2048), DDIM 100/10 with `sample` prediction.
`simple_dp3_unet()` is Simple-DP3's smaller denoiser (down dims (128, 256, 384), one block per level).

Per-task inputs (tasks.yaml): `imagined_points` appends DexArt's 96 imagined hand points
(`imagin_robot`, xyz) to the scene cloud before the PointNet, as DP3's DP3Encoder does for DexArt
(1024 + 96 points; docs/protocol.md#dexart-in-dp3s-fork); `point_cloud_norm` is `limits` (DP3's MetaWorld and Adroit:
min-max per channel) or `identity` (DP3's DexArt dataset leaves both clouds unnormalized).
"""

from __future__ import annotations

import dataclasses

from mbabench import constants as C
from mbabench.errors import MbabenchError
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


POINT_CLOUD_NORMS = ("limits", "identity")


def build_dp3(action_dim: int, agent_pos_dim: int, config: DP3Config = DP3Config(), *, imagined_points: bool = False,
              point_cloud_norm: str = "limits", policy_class: type[DiffusionPolicy] = DiffusionPolicy,
              head_config=None) -> DiffusionPolicy:
    """DP3; `policy_class` (a `DiffusionPolicy` subclass with its own `make_head`) and `head_config` (what it
    reads as `scheduler_config`; default `config.scheduler`) put another action head on DP3's encoder."""
    if point_cloud_norm not in POINT_CLOUD_NORMS:
        raise MbabenchError(f"point_cloud_norm must be one of {', '.join(POINT_CLOUD_NORMS)}, got {point_cloud_norm!r}")
    channels = 6 if config.use_pc_color else 3
    extra = C.IMAGINED_ROBOT if imagined_points else None
    encoder = DP3Encoder(agent_pos_dim, channels, config.encoder_output_dim, config.state_mlp, extra_points_key=extra)
    obs_keys = (C.POINT_CLOUD, C.AGENT_POS) + ((C.IMAGINED_ROBOT,) if imagined_points else ())
    normalized = {C.AGENT_POS: agent_pos_dim}
    if point_cloud_norm == "limits":
        normalized = {C.POINT_CLOUD: channels, **normalized}
    # The imagined points live in the scene cloud's frame, so they share its normalization.
    alias = {C.IMAGINED_ROBOT: C.POINT_CLOUD} if imagined_points and point_cloud_norm == "limits" else {}
    return policy_class(encoder, obs_keys, normalized, action_dim, config.horizon, config.n_obs_steps, config.n_action_steps,
                        config.unet, config.scheduler if head_config is None else head_config, normalizer_alias=alias)
