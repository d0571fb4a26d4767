"""The conditional 1-D temporal UNet of Diffusion Policy / DP3, with FiLM conditioning.

Architecture (docs/protocol.md#denoiser): a sinusoidal diffusion-step embedding (dim `step_embed_dim`)
-> Linear(d, 4d) -> Mish -> Linear(4d, d), concatenated with the global (observation) condition;
every residual block is Conv1d-GroupNorm-Mish twice, with FiLM (Mish -> Linear -> per-channel scale
and bias) applied after the first conv block and a 1x1 residual conv when the width changes. Each
level has `blocks_per_level` residual blocks (DP3: 2; Simple-DP3: 1) and a stride-2 downsample
(except the last level), `mid_blocks` mid blocks (DP3: 2; Simple-DP3: 1), transposed-conv upsampling
and skip connections, so the horizon goes 16 -> 8 -> 4 -> 8 -> 16 with three levels.
"""

from __future__ import annotations

import dataclasses
import math

import torch
from torch import nn

from mbabench.errors import MbabenchError


@dataclasses.dataclass(frozen=True)
class UNetConfig:
    """The denoiser's shape; the defaults are DP3's (and DP's) `ConditionalUnet1D`."""

    down_dims: tuple[int, ...] = (512, 1024, 2048)
    """channel width of each UNet level"""
    kernel_size: int = 5
    n_groups: int = 8
    """GroupNorm groups in every conv block"""
    step_embed_dim: int = 128
    """diffusion-step embedding width (DP3's diffusion_step_embed_dim)"""
    blocks_per_level: int = 2
    """residual blocks per down/up level: 2 for DP3, 1 for Simple-DP3"""
    mid_blocks: int = 2
    """mid residual blocks: 2 for DP3, 1 for Simple-DP3"""

    def __post_init__(self):
        if not self.down_dims or any(d % self.n_groups for d in self.down_dims):
            raise MbabenchError(f"unet: every down_dims entry must be a multiple of n_groups={self.n_groups}, got {self.down_dims}")
        if self.kernel_size % 2 == 0:
            raise MbabenchError(f"unet: kernel_size must be odd, got {self.kernel_size}")
        if self.blocks_per_level < 1 or self.mid_blocks < 1:
            raise MbabenchError("unet: blocks_per_level and mid_blocks must be >= 1")

    def check_horizon(self, horizon: int) -> None:
        factor = 2 ** (len(self.down_dims) - 1)
        if horizon % factor:
            raise MbabenchError(f"horizon {horizon} must be divisible by {factor} (2^(len(down_dims)-1)) for the UNet")


class SinusoidalStepEmbedding(nn.Module):
    """(B,) diffusion steps -> (B, dim) sin/cos features (the Transformer positional code)."""

    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(torch.arange(half, device=t.device) * -(math.log(10000) / (half - 1)))
        angles = t.float()[:, None] * freqs[None, :]
        return torch.cat((angles.sin(), angles.cos()), dim=-1)


class Conv1dBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish, length preserving."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, n_groups: int):
        super().__init__(nn.Conv1d(c_in, c_out, kernel_size, padding=kernel_size // 2), nn.GroupNorm(n_groups, c_out), nn.Mish())


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks with FiLM (scale and bias from the condition) between them."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.blocks = nn.ModuleList([Conv1dBlock(c_in, c_out, kernel_size, n_groups), Conv1dBlock(c_out, c_out, kernel_size, n_groups)])
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.residual_conv = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()
        self.c_out = c_out

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """x (B, C_in, T), cond (B, cond_dim) -> (B, C_out, T)."""
        out = self.blocks[0](x)
        scale, bias = self.cond_encoder(cond).unsqueeze(-1).chunk(2, dim=1)
        out = self.blocks[1](scale * out + bias)
        return out + self.residual_conv(x)


class ConditionalUnet1D(nn.Module):
    """Denoiser eps/x0(x_k, k | global_cond) over action-like sequences (B, T, input_dim)."""

    def __init__(self, input_dim: int, global_cond_dim: int, config: UNetConfig = UNetConfig()):
        super().__init__()
        c = config
        d = c.step_embed_dim
        self.step_encoder = nn.Sequential(SinusoidalStepEmbedding(d), nn.Linear(d, 4 * d), nn.Mish(), nn.Linear(4 * d, d))
        cond_dim = d + global_cond_dim
        dims = (input_dim, *c.down_dims)
        levels = list(zip(dims[:-1], dims[1:]))

        def block(a: int, b: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(a, b, cond_dim, c.kernel_size, c.n_groups)

        self.down = nn.ModuleList()
        for i, (a, b) in enumerate(levels):
            last = i == len(levels) - 1
            res = nn.ModuleList([block(a, b)] + [block(b, b) for _ in range(c.blocks_per_level - 1)])
            self.down.append(nn.ModuleList([res, nn.Identity() if last else nn.Conv1d(b, b, 3, stride=2, padding=1)]))
        mid = c.down_dims[-1]
        self.mid = nn.ModuleList([block(mid, mid) for _ in range(c.mid_blocks)])
        self.up = nn.ModuleList()
        for a, b in reversed(levels[1:]):
            res = nn.ModuleList([block(2 * b, a)] + [block(a, a) for _ in range(c.blocks_per_level - 1)])
            self.up.append(nn.ModuleList([res, nn.ConvTranspose1d(a, a, 4, stride=2, padding=1)]))
        start = c.down_dims[0]
        self.final = nn.Sequential(Conv1dBlock(start, start, c.kernel_size, c.n_groups), nn.Conv1d(start, input_dim, 1))
        self.input_dim, self.global_cond_dim, self.config = input_dim, global_cond_dim, config

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor, global_cond: torch.Tensor) -> torch.Tensor:
        """sample (B, T, input_dim), timestep (B,) or scalar, global_cond (B, global_cond_dim) -> (B, T, input_dim)."""
        if not torch.is_tensor(timestep):
            timestep = torch.tensor([timestep], device=sample.device)
        timestep = timestep.reshape(-1).expand(sample.shape[0])
        cond = torch.cat([self.step_encoder(timestep), global_cond], dim=-1)
        x = sample.transpose(1, 2)
        skips = []
        for res, downsample in self.down:
            for b in res:
                x = b(x, cond)
            skips.append(x)
            x = downsample(x)
        for b in self.mid:
            x = b(x, cond)
        for res, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            for b in res:
                x = b(x, cond)
            x = upsample(x)
        return self.final(x).transpose(1, 2)
