"""Per-channel min-max normalization to [-1, 1], fitted on the demo store and saved in the state dict.

This is DP3's `LinearNormalizer` in `limits` mode (docs/protocol.md#normalizer): for each key, each channel
of the last dimension maps [min, max] to [-1, 1]; a channel whose range is below `range_eps` is
only shifted (to 0). Scale and offset are buffers, so a checkpoint restores them with the weights.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from mbabench.errors import MbabenchError

RANGE_EPS = 1e-4


class LinearNormalizer(nn.Module):
    """`normalize(key, x)` / `unnormalize(key, x)` over the last dim; `dims` fixes the channel count per key."""

    def __init__(self, dims: dict[str, int]):
        super().__init__()
        self.keys = tuple(dims)
        for key, d in dims.items():
            self.register_buffer(f"{key}_scale", torch.ones(d))
            self.register_buffer(f"{key}_offset", torch.zeros(d))
        self.register_buffer("fitted", torch.tensor(False))

    def fit(self, arrays: dict[str, np.ndarray]) -> "LinearNormalizer":
        """Fit every key from (..., C) arrays (DemoDataset.fit_arrays())."""
        for key in self.keys:
            if key not in arrays:
                raise MbabenchError(f"normalizer: no data for {key!r} (have {', '.join(arrays)})")
            x = np.asarray(arrays[key], dtype=np.float64).reshape(-1, arrays[key].shape[-1])
            if x.shape[1] != getattr(self, f"{key}_scale").numel():
                raise MbabenchError(f"normalizer: {key} has {x.shape[1]} channels, the policy expects {getattr(self, f'{key}_scale').numel()}")
            lo, hi = x.min(axis=0), x.max(axis=0)
            rng = hi - lo
            constant = rng < RANGE_EPS
            rng[constant] = 2.0
            scale = 2.0 / rng
            offset = -1.0 - scale * lo
            offset[constant] = -lo[constant]  # constant channel -> 0
            getattr(self, f"{key}_scale").copy_(torch.from_numpy(scale).float())
            getattr(self, f"{key}_offset").copy_(torch.from_numpy(offset).float())
        self.fitted.fill_(True)
        return self

    def keep_raw(self, key: str, channels) -> None:
        """Leave these channels of `key` unnormalised (scale 1, offset 0), e.g. a 6D rotation already in [-1, 1]."""
        idx = torch.as_tensor(list(channels), dtype=torch.long)
        getattr(self, f"{key}_scale")[idx] = 1.0
        getattr(self, f"{key}_offset")[idx] = 0.0

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        return x * getattr(self, f"{key}_scale") + getattr(self, f"{key}_offset")

    def unnormalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        return (x - getattr(self, f"{key}_offset")) / getattr(self, f"{key}_scale")
