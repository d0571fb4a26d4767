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
    """DP3's point branch (docs/protocol.md#encoder): per-point MLP 3-64-128-256 with LayerNorm+ReLU, max-pool, Linear+LayerNorm to `out_dim`."""

    def __init__(self, in_channels: int = 3, out_dim: int = 64, widths: tuple[int, ...] = (64, 128, 256)):
        super().__init__()
        layers: list[nn.Module] = []
        c = in_channels
        for w in widths:
            layers += [nn.Linear(c, w), nn.LayerNorm(w), nn.ReLU()]
            c = w
        self.mlp = nn.Sequential(*layers)
        self.projection = nn.Sequential(nn.Linear(c, out_dim), nn.LayerNorm(out_dim))

    fast: bool = True
    """the fast path (below); False = the plain eager reference, `set_fast_path(module, False)`"""

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """points (B, N, C) -> (B, out_dim)."""
        if not self.fast:
            return self.projection(self.mlp(points).max(dim=1).values)
        if not (torch.is_grad_enabled() and any(p.requires_grad for p in self.parameters())):
            return self.projection(self._mlp_no_grad(points).max(dim=1).values)
        return self.projection(self._max_over_critical_points(points))

    compiled: bool = False
    """run `_mlp_no_grad` through torch.compile (`training.compile`, `compile_hot_path`)"""

    def _mlp_no_grad(self, x: torch.Tensor) -> torch.Tensor:
        """The per-point MLP without autograd bookkeeping: (..., C) -> (..., widths[-1])."""
        mods = list(self.mlp)
        layers = [(mods[i].weight, mods[i].bias, mods[i + 1].weight, mods[i + 1].bias) for i in range(0, len(mods), 3)]
        fn = _compiled_per_point_mlp() if self.compiled else _per_point_mlp
        return fn(x, layers, mods[1].eps)

    def _max_over_critical_points(self, points: torch.Tensor) -> torch.Tensor:
        """max over points of mlp(points) with gradients, back-propagating through the critical points only.

        The gradient of a max-pool reaches only the point that holds each channel's maximum (the
        PointNet "critical set": ~150 distinct points of 512 here). So the MLP runs on every point
        without autograd to find them, then again with autograd on those points alone; the output
        is the same maximum (the same per-row arithmetic), the parameter gradients are the same
        (up to summation order), and the backward pass touches ~30% of the rows.
        """
        b, n, c = points.shape
        with torch.no_grad():
            # (B, C_out): the point holding each channel's max (`max(dim).indices`: 2.5x faster than
            # `argmax` over the middle dim in bf16 here, and the index `max` itself would route to)
            idx = self._mlp_no_grad(points).max(dim=1).indices
        flat = (idx + torch.arange(b, device=points.device)[:, None] * n).flatten()
        rows, inverse = torch.unique(flat, return_inverse=True)
        h = self.mlp(points.reshape(b * n, c)[rows])  # (M, C_out), M distinct critical points
        return h.gather(0, inverse.view(b, -1))


def set_fast_path(module: nn.Module, enabled: bool) -> nn.Module:
    """Switch every fast-path submodule of `module` (PointNet, image encoder) to its fast path or to the
    plain eager reference; same parameters, same maths (tests/policies/test_fast_path.py)."""
    for m in module.modules():
        if isinstance(m, (PointNetEncoderXYZ, ImageEncoder)):
            m.fast = enabled
    return module


def _per_point_mlp(x: torch.Tensor, layers: list[tuple[torch.Tensor, ...]], eps: float) -> torch.Tensor:
    """Linear -> LayerNorm -> ReLU (in place) per layer; `layers` = [(weight, bias, ln_weight, ln_bias), ...]."""
    for w, b, g, beta in layers:
        x = F.layer_norm(F.linear(x, w, b), (w.shape[0],), g, beta, eps).relu_()
    return x


_COMPILED: list = []


def _compiled_per_point_mlp():
    """`_per_point_mlp` through torch.compile, built once per process: a module-level function of its
    tensors, so every PointNet (the trained model, its EMA copy) shares one compiled graph; dynamic
    shapes, so the training, evaluation and validation batch sizes do too."""
    if not _COMPILED:
        _COMPILED.append(torch.compile(_per_point_mlp, dynamic=True))
    return _COMPILED[0]


def compile_hot_path(module: nn.Module) -> nn.Module:
    """`training.compile`: every PointNet of `module` runs its no-grad per-point MLP compiled
    (Inductor fuses each LayerNorm + ReLU into one C++ loop). Opt-in: needs a C++ compiler on CPU
    and pays a one-off compile."""
    for m in module.modules():
        if isinstance(m, PointNetEncoderXYZ):
            m.compiled = True
    return module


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
        return torch.cat([self.points(points).float(), self.state(obs[C.AGENT_POS]).float()], dim=-1)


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
    DP crops 76 of 84 (docs/protocol.md#image-diffusion-policy-dp); every suite renders 84x84 (tasks.yaml `image_size`), and
    the size and crop are profile fields (`cpu`: resized to 48, cropped to 44; the paper's DP setting
    is [open], docs/protocol.md#open-choices). Official DP maps images to [-1, 1] before ImageNet normalisation; we
    normalise [0, 1] directly, a fixed affine change of the input that the first convolution absorbs
    and that both DP arms share.
    """

    fast: bool = True
    """channels-last images under bf16 autocast; False = the plain eager reference"""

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
        if self.fast and torch.is_autocast_enabled(img.device.type):
            # oneDNN's (and cuDNN's) bfloat16 convolutions are fastest on NHWC; the weights follow the
            # input's layout. In fp32 on CPU, NCHW was faster here, so only the bf16 path switches.
            img = img.contiguous(memory_format=torch.channels_last)
        return torch.cat([self.backbone(img).float(), obs[C.AGENT_POS]], dim=-1)
