"""VRL3's networks: the resnet6_32channel encoder, actor, twin critic, action noise, safe-Q and random shift (docs/vrl3.md#networks)."""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from mbabench.errors import MbabenchError
from mbabench.experts.vrl3.config import IMAGENET_MEAN, IMAGENET_STD
from mbabench.io import torch_load


def _weight_init(m: nn.Module) -> None:
    """DrQ-v2/VRL3 init for the heads: orthogonal Linear weights, zero bias."""
    if isinstance(m, nn.Linear):
        nn.init.orthogonal_(m.weight.data)
        if m.bias is not None:
            m.bias.data.fill_(0.0)


class ResNet6Encoder(nn.Module):
    """VRL3's resnet6_32channel with the fc head removed: (B, 3, 84, 84) uint8-range -> (B, 256).

    Stem 3x3 s2 (no padding, bias) -> 41x41, then four one-conv blocks (3x3, BN, ReLU, no skip)
    32 -> 32, 64 (s2), 128 (s2), 256 (s2) -> 6x6, global average pool (docs/vrl3.md#encoder).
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
        """Stage-1 weights from a local file: VRL3's classifier checkpoint (`state_dict` key), or a plain
        state dict (ours included). Matched by position (VRL3's conv1/bn1/layer1.. names differ from our
        Sequential's), so the tensor count and every shape are checked; the `fc` head and the
        normalisation buffers are not weights and are skipped."""
        state = torch_load(path)
        state = state.get("state_dict", state) if isinstance(state, dict) else state
        if not isinstance(state, dict):
            raise MbabenchError(f"{path}: expected a state dict of encoder weights")
        # VRL3's ResNet84 names its layers conv1/bn1/layer1..4; map them onto our Sequential in order.
        ours = [k for k in self.state_dict() if k.startswith("net.")]
        theirs = [k for k in (k.removeprefix("module.") for k in state) if not k.startswith("fc.") and k not in ("mean", "std")]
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
    """VRL3's safe-Q: targets above threshold + 1 become threshold + (y - threshold)^factor (docs/vrl3.md#critic-loss)."""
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
