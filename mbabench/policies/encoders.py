"""Observation encoders: DP3's point-cloud + state encoder and DP's ResNet-18 (GroupNorm) image encoder.

Each encoder maps one observation frame to a feature vector; the policy encodes `n_obs_steps`
frames and concatenates them into the global condition of its diffusion head.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from mbabench import constants as C


class PointNetEncoderXYZ(nn.Module):
    """DP3's point branch (docs/protocol.md §2): per-point MLP 3-64-128-256 with LayerNorm+ReLU, max-pool, Linear+LayerNorm to `out_dim`."""

    def __init__(self, in_channels: int = 3, out_dim: int = 64, widths: tuple[int, ...] = (64, 128, 256)):
        super().__init__()
        layers: list[nn.Module] = []
        c = in_channels
        for w in widths:
            layers += [nn.Linear(c, w), nn.LayerNorm(w), nn.ReLU()]
            c = w
        self.mlp = nn.Sequential(*layers)
        self.projection = nn.Sequential(nn.Linear(c, out_dim), nn.LayerNorm(out_dim))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """points (B, N, C) -> (B, out_dim)."""
        return self.projection(self.mlp(points).max(dim=1).values)


def state_mlp(state_dim: int, widths: tuple[int, ...] = (64, 64)) -> nn.Sequential:
    """DP3's agent_pos MLP: Linear-ReLU between layers, no activation on the output."""
    layers: list[nn.Module] = []
    c = state_dim
    for i, w in enumerate(widths):
        layers.append(nn.Linear(c, w))
        if i < len(widths) - 1:
            layers.append(nn.ReLU())
        c = w
    return nn.Sequential(*layers)


class DP3Encoder(nn.Module):
    """One frame {point_cloud (B, N, 3), agent_pos (B, S)} -> (B, out_dim + state_widths[-1]) = 128 for DP3.

    With `extra_points_key` (DexArt: `imagin_robot`, (B, 96, 3)) those points are appended to the
    cloud before the PointNet, as DP3's DP3Encoder does with the imagined robot (1024 + 96 points).
    """

    def __init__(self, state_dim: int, pc_channels: int = 3, out_dim: int = 64, state_widths: tuple[int, ...] = (64, 64),
                 extra_points_key: str | None = None):
        super().__init__()
        self.points = PointNetEncoderXYZ(pc_channels, out_dim)
        self.state = state_mlp(state_dim, state_widths)
        self.out_dim = out_dim + state_widths[-1]
        self.extra_points_key = extra_points_key

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        points = obs[C.POINT_CLOUD]
        if self.extra_points_key is not None:
            points = torch.cat([points, obs[self.extra_points_key]], dim=1)
        return torch.cat([self.points(points), self.state(obs[C.AGENT_POS])], dim=-1)


def resnet18_groupnorm() -> nn.Module:
    """torchvision ResNet-18 from scratch, fc removed (512-d), every BatchNorm replaced by GroupNorm(C/16, C) as DP does."""
    import torchvision

    net = torchvision.models.resnet18(weights=None)
    net.fc = nn.Identity()

    def swap(module: nn.Module) -> None:
        for name, child in module.named_children():
            if isinstance(child, nn.BatchNorm2d):
                setattr(module, name, nn.GroupNorm(child.num_features // 16, child.num_features))
            else:
                swap(child)

    swap(net)
    return net


IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class ImageEncoder(nn.Module):
    """One frame {image (B, 3, H, W) in [0, 1], agent_pos (B, S)} -> (B, 512 + S), as DP's multi-image obs encoder.

    The image is resized to `image_size` (if it differs), then randomly cropped to `crop_size`
    (per sample) in training and center-cropped in eval, then ImageNet-normalized.
    DP crops 76 of 84 (docs/protocol.md §3); MetaWorld images are 128, so the crop is a
    profile field (the paper's DP setting here is [open], protocol.md §10).
    """

    def __init__(self, state_dim: int, image_size: int = 84, crop_size: int = 76):
        super().__init__()
        self.backbone = resnet18_groupnorm()
        self.image_size, self.crop_size = image_size, crop_size
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self.out_dim = 512 + state_dim

    def crop(self, img: torch.Tensor) -> torch.Tensor:
        """(B, 3, S, S) -> (B, 3, c, c): random per-sample offsets when training, the center otherwise."""
        b, _, h, w = img.shape
        c = self.crop_size
        if not self.training:
            top, left = (h - c) // 2, (w - c) // 2
            return img[:, :, top : top + c, left : left + c]
        tops = torch.randint(0, h - c + 1, (b,), device=img.device)
        lefts = torch.randint(0, w - c + 1, (b,), device=img.device)
        rows = (tops[:, None] + torch.arange(c, device=img.device)[None, :])  # (B, c)
        cols = (lefts[:, None] + torch.arange(c, device=img.device)[None, :])
        idx_r = rows[:, None, :, None].expand(b, 3, c, w)
        img = img.gather(2, idx_r)
        idx_c = cols[:, None, None, :].expand(b, 3, c, c)
        return img.gather(3, idx_c)

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        img = obs[C.IMAGE]
        if img.shape[-1] != self.image_size or img.shape[-2] != self.image_size:
            img = F.interpolate(img, size=(self.image_size, self.image_size), mode="bilinear", antialias=True, align_corners=False)
        img = (self.crop(img) - self.mean) / self.std
        return torch.cat([self.backbone(img), obs[C.AGENT_POS]], dim=-1)
