"""Motion Before Action (MBA): an object-motion diffusion head cascaded before any host's action head.

MBA models p(M, A | O) = p(M | O) p(A | M, O) (paper, Method). Given a host (DP, DP3, or any policy
implementing `MBAHost`, below; `DiffusionPolicy` does), this wrapper adds

* an **object head**: a diffusion head with the host's UNet and scheduler config, input 9-d
  (translation + 6D rotation), horizon = the action horizon (T_m = T_a, as the official code), and
  the host's stacked observation features as condition; trained with MSE on the ground-truth
  `object_motion` of the window. By default (`rotation_normalization=limits`) all 9 dims are min-max
  normalized to [-1, 1] like DP3's other keys (the official code leaves the 6D rotation raw;
  docs/protocol.md#mba leaves this [open]; one limits normalizer is the simpler, DP3-consistent choice);
* a **fusion** of the motion into the action head's condition:
  - `paper` (default): flatten (T, 9) -> MLP (T*9, 32, 32) -> concatenated to the observation
    features, so the action UNet's condition is obs_feature_dim + 32. This is what the paper's
    text specifies, and it keeps the host's observation condition intact (the host with MBA differs
    from the host only by an added 32-d input);
  - `official`: MLP over [obs features || flattened motion] -> obs_feature_dim -> obs_feature_dim
    whose output *replaces* the condition, as the released real-robot code does (docs/protocol.md#mba).
* **training as the official code**: the action head is conditioned on motion *sampled* from the
  object head under `no_grad` (so training matches inference); `teacher_forcing=True` conditions on
  the ground truth instead, skipping the sampling chain (cheaper; see the report for the measured cost).
  The chain is ~30% of a `cpu` DP3+MBA training step (10 DDIM steps at batch 64, docs/measurements.md);
  `train_sampling_steps` shortens it (a different model: the action head then trains on motion
  sampled with fewer steps than inference uses), default the inference count as the official code.
  Deviation: the official code steps two AdamW optimizers per batch (object loss, then action loss,
  each over all parameters). We back-propagate the sum `loss_object + loss_action` through one
  optimizer, so one training loop, LR schedule and checkpoint serve all four policies; the gradients
  reaching each head are the same, only the shared encoder gets both in one step instead of two.
* **inference**: a cascade with the observation encoded once: sample motion, then actions.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol, runtime_checkable

import torch
from torch import nn

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.policies.normalizer import LinearNormalizer

FUSIONS = ("paper", "official")
MOTION_WINDOWS = ("future", "observed")
ROTATION_NORMALIZATIONS = ("limits", "raw")
MOTION_DIM = 9  # translation (3) + 6D rotation (first two rows of the rotation matrix)


@dataclasses.dataclass(frozen=True)
class MBAConfig:
    fusion: str = "paper"
    """`paper`: MLP(T*9, 32, 32) concatenated to the obs condition; `official`: MLP([obs || motion]) replacing it"""
    motion_embed_dim: int = 32
    """width of the paper fusion MLP (the paper's (T_m*9, 32, 32))"""
    teacher_forcing: bool = False
    """condition the action head on ground-truth motion in training instead of sampled motion"""
    train_sampling_steps: int | None = None
    """DDIM steps of the object-motion chain sampled in training (not teacher forcing); None = the
    scheduler's `num_inference_steps`, as the official code (which calls its inference sampler)"""
    motion_window: str = "future"
    """`future` (the released code's rule): motion[k] = the object pose at frame k+1, the frame action[k]
    leads to, i.e. t ... t+T-1 from the newest observation t (the paper's M_{t:t+T_m}); `observed`
    (mbabench 0.1.0): the pose at the observation time of action[k] (demos/dataset.py)"""
    rotation_normalization: str = "limits"
    """`limits`: DP3's min-max normaliser on all 9 motion dims (ours); `raw`: the 6D rotation left as it
    is, translation min-maxed on the demos (the released MBA code leaves the rotation raw too, but
    scales translation with fixed workspace bounds). docs/protocol.md#mba leaves it open. With `limits` a
    rotation entry that barely varies in the demos is stretched to [-1, 1] (bin-picking's first entry:
    range 0.0015, x1319), and one below the normaliser's 1e-4 range counts as constant"""

    def __post_init__(self):
        if self.fusion not in FUSIONS:
            raise MbabenchError(f"mba.fusion must be one of {', '.join(FUSIONS)}, got {self.fusion!r}")
        if self.train_sampling_steps is not None and self.train_sampling_steps < 1:
            raise MbabenchError(f"mba.train_sampling_steps must be >= 1 or none, got {self.train_sampling_steps}")
        if self.rotation_normalization not in ROTATION_NORMALIZATIONS:
            raise MbabenchError(f"mba.rotation_normalization must be one of {', '.join(ROTATION_NORMALIZATIONS)}, "
                                f"got {self.rotation_normalization!r}")
        if self.motion_window not in MOTION_WINDOWS:
            raise MbabenchError(f"mba.motion_window must be one of {', '.join(MOTION_WINDOWS)}, got {self.motion_window!r}")


@runtime_checkable
class Head(Protocol):
    """A generative head over (B, horizon, dim) sequences in normalized units, conditioned on (B, cond_dim)."""

    def loss(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """The training loss (a scalar) of the clean targets `x` given `cond`; randomness from torch's global RNG."""

    def sample(self, cond: torch.Tensor, generator: torch.Generator | None = None, num_steps: int | None = None) -> torch.Tensor:
        """(B, horizon, dim) samples; `num_steps` (None = the head's default) trades accuracy for time."""


@runtime_checkable
class MBAHost(Protocol):
    """What MBA needs from the policy it wraps (docs/plugins.md). `DiffusionPolicy` (DP, DP3) implements it.

    MBA encodes the observation once with the host's encoder, builds its object head and (paper fusion)
    a wider action head with `make_head`, so the object head is the same kind of head as the host's
    (a diffusion head for DP3, a flow head for a flow policy), and turns the sampled normalized chunk into
    the executed actions with the host's `chunk`.
    """

    obs_keys: tuple[str, ...]
    horizon: int
    n_obs_steps: int
    n_action_steps: int
    action_dim: int
    obs_feature_dim: int
    """width of `encode`'s output: the condition of the action head"""
    normalizer: LinearNormalizer
    """holds the `action` statistics (`normalize` / `unnormalize`)"""
    action_head: Head
    """replaced by MBA (paper fusion) with `make_head(action_dim, obs_feature_dim + motion_embed_dim)`"""

    def fit_normalizer(self, arrays: dict) -> None: ...

    def encode(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """(B, To', ...) observations -> (B, obs_feature_dim); only the first n_obs_steps frames are used."""

    def make_head(self, dim: int, cond_dim: int) -> Head:
        """A new head over (B, horizon, dim) conditioned on (B, cond_dim), of the host's own kind and settings."""

    def chunk(self, naction: torch.Tensor) -> dict[str, torch.Tensor]:
        """Normalized (B, horizon, A) -> {"action": the executed (B, n_action_steps, A), "action_pred"} in env units."""


HOST_MEMBERS = ("obs_keys", "horizon", "n_obs_steps", "n_action_steps", "action_dim", "obs_feature_dim", "normalizer",
                "action_head", "fit_normalizer", "encode", "make_head", "chunk")


class MotionBeforeAction(nn.Module):
    """Wraps a host (`MBAHost`); same contract (see `mbabench.policies.policy`)."""

    def __init__(self, host: MBAHost, config: MBAConfig = MBAConfig()):
        missing = [m for m in HOST_MEMBERS if not hasattr(host, m)]
        if missing:
            raise MbabenchError(f"MBA cannot wrap {type(host).__name__}: it has no {', '.join(missing)} "
                                "(the MBAHost interface, docs/plugins.md)")
        super().__init__()
        self.host, self.config = host, config
        obs_dim = host.obs_feature_dim
        flat = host.horizon * MOTION_DIM
        self.object_head = host.make_head(MOTION_DIM, obs_dim)
        self.motion_normalizer = LinearNormalizer({C.OBJECT_MOTION: MOTION_DIM})
        if config.fusion == "paper":
            e = config.motion_embed_dim
            self.fusion = nn.Sequential(nn.Linear(flat, e), nn.ReLU(), nn.Linear(e, e))
            # The action head now sees [obs features || motion embedding]: rebuild it one width wider.
            host.action_head = host.make_head(host.action_dim, obs_dim + e)
        else:
            self.fusion = nn.Sequential(nn.Linear(obs_dim + flat, obs_dim), nn.ReLU(), nn.Linear(obs_dim, obs_dim))

    # -- the policy contract, delegated to the host where nothing changes --
    obs_keys = property(lambda self: self.host.obs_keys)
    horizon = property(lambda self: self.host.horizon)
    n_obs_steps = property(lambda self: self.host.n_obs_steps)
    n_action_steps = property(lambda self: self.host.n_action_steps)

    def fit_normalizer(self, arrays: dict) -> None:
        self.host.fit_normalizer(arrays)
        self.motion_normalizer.fit(arrays)
        if self.config.rotation_normalization == "raw":
            self.motion_normalizer.keep_raw(C.OBJECT_MOTION, range(3, MOTION_DIM))

    def action_condition(self, obs_feat: torch.Tensor, nmotion: torch.Tensor) -> torch.Tensor:
        """obs_feat (B, Do), normalized motion (B, T, 9) -> the action head's condition."""
        flat = nmotion.reshape(nmotion.shape[0], -1)
        if self.config.fusion == "paper":
            return torch.cat([obs_feat, self.fusion(flat)], dim=-1)
        return self.fusion(torch.cat([obs_feat, flat], dim=-1))

    def compute_loss(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        obs_feat = self.host.encode(batch)
        gt_motion = self.motion_normalizer.normalize(C.OBJECT_MOTION, batch[C.OBJECT_MOTION])
        loss_object = self.object_head.loss(gt_motion, obs_feat)
        if self.config.teacher_forcing:
            motion = gt_motion
        else:
            with torch.no_grad():  # as the official code: sample, no gradient through the chain
                motion = self.object_head.sample(obs_feat.detach(), num_steps=self.config.train_sampling_steps)
        naction = self.host.normalizer.normalize(C.ACTION, batch[C.ACTION])
        loss_action = self.host.action_head.loss(naction, self.action_condition(obs_feat, motion))
        return {"loss": loss_action + loss_object, "loss_action": loss_action, "loss_object": loss_object}

    @torch.no_grad()
    def sample_actions(self, obs_feat: torch.Tensor, nmotion: torch.Tensor, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """The second stage alone: actions given features and (normalized) motion; (B, Ta, A) chunk in env units."""
        return self.host.chunk(self.host.action_head.sample(self.action_condition(obs_feat, nmotion), generator))

    @torch.no_grad()
    def predict_action(self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        obs_feat = self.host.encode(obs)  # encoded once, used by both stages
        nmotion = self.object_head.sample(obs_feat, generator)
        out = self.sample_actions(obs_feat, nmotion, generator)
        out["object_motion"] = self.motion_normalizer.unnormalize(C.OBJECT_MOTION, nmotion)
        return out
