"""The policy contract shared by DP and DP3: normalize -> encode `n_obs_steps` frames -> diffusion head.

Every policy (including MBA-wrapped ones) offers the same small surface the trainer and evaluator use:

* `obs_keys`, `horizon`, `n_obs_steps`, `n_action_steps`;
* `fit_normalizer(arrays)` with `DemoDataset.fit_arrays()` (once, before training);
* `compute_loss(batch) -> dict` with at least `loss` (what is back-propagated) and `loss_action`;
* `predict_action(obs, generator=None) -> dict` with `action` (B, n_action_steps, A), the chunk to
  execute, and `action_pred` (B, horizon, A), both in env units.

`obs` / `batch` hold (B, To, ...) tensors keyed like `DemoDataset` items: `point_cloud` (B, To, N, 3),
`image` (B, To, 3, H, W) in [0, 1], `agent_pos` (B, To, S), and, in training batches, `action`
(B, T, A) and `object_motion` (B, T, 9).
"""

from __future__ import annotations

import torch
from torch import nn

from mbabench import constants as C
from mbabench.policies.diffusion_head import DiffusionHead, SchedulerConfig
from mbabench.policies.normalizer import LinearNormalizer
from mbabench.policies.unet1d import UNetConfig


class DiffusionPolicy(nn.Module):
    """An observation encoder (per frame) + an action diffusion head conditioned on the stacked features."""

    def __init__(self, encoder: nn.Module, obs_keys: tuple[str, ...], normalized_obs_keys: dict[str, int], action_dim: int,
                 horizon: int, n_obs_steps: int, n_action_steps: int, unet: UNetConfig, scheduler: SchedulerConfig,
                 normalizer_alias: dict[str, str] | None = None):
        super().__init__()
        self.encoder = encoder
        self.obs_keys = obs_keys
        self.normalized_obs_keys = tuple(normalized_obs_keys)
        # obs key -> the normalized key whose statistics it uses (DexArt's imagined points: the cloud's)
        self.normalizer_alias = dict(normalizer_alias or {})
        self.normalizer = LinearNormalizer({C.ACTION: action_dim, **normalized_obs_keys})
        self.horizon, self.n_obs_steps, self.n_action_steps = horizon, n_obs_steps, n_action_steps
        self.action_dim = action_dim
        self.unet_config, self.scheduler_config = unet, scheduler
        self.action_head = self.make_head(action_dim, self.obs_feature_dim)

    @property
    def obs_feature_dim(self) -> int:
        """Width of the stacked observation condition: n_obs_steps * per-frame feature (DP3: 2 * 128)."""
        return self.n_obs_steps * self.encoder.out_dim

    def make_head(self, dim: int, cond_dim: int) -> DiffusionHead:
        """A head with this policy's UNet and scheduler config (MBA builds its object head with it)."""
        return DiffusionHead(dim, self.horizon, cond_dim, self.unet_config, self.scheduler_config)

    def fit_normalizer(self, arrays: dict) -> None:
        self.normalizer.fit(arrays)

    def encode(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """obs (B, To', ...) with To' >= n_obs_steps -> (B, obs_feature_dim); only the first n_obs_steps frames are used."""
        frames = {}
        for key in self.obs_keys:
            x = obs[key][:, : self.n_obs_steps]
            norm_key = self.normalizer_alias.get(key, key)
            if norm_key in self.normalized_obs_keys:
                x = self.normalizer.normalize(norm_key, x)
            frames[key] = x.reshape(-1, *x.shape[2:])
        feat = self.encoder(frames)
        return feat.reshape(-1, self.obs_feature_dim)

    def compute_loss(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        cond = self.encode(batch)
        loss = self.action_head.loss(self.normalizer.normalize(C.ACTION, batch[C.ACTION]), cond)
        return {"loss": loss, "loss_action": loss}

    def chunk(self, naction: torch.Tensor) -> dict[str, torch.Tensor]:
        """Normalized (B, T, A) -> the executed slice t ... t+Ta-1 (indices To-1 ...) in env units (docs/protocol.md#data-layout-and-training-windows)."""
        action_pred = self.normalizer.unnormalize(C.ACTION, naction)
        start = self.n_obs_steps - 1
        return {"action": action_pred[:, start : start + self.n_action_steps], "action_pred": action_pred}

    @torch.no_grad()
    def predict_action(self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        return self.chunk(self.action_head.sample(self.encode(obs), generator))
