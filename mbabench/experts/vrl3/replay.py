"""Episode-uniform n-step replay (docs/vrl3.md#replay-buffer), in memory."""

from __future__ import annotations

import numpy as np
import torch

from mbabench.errors import MbabenchError


class ReplayBuffer:
    """Episode-uniform n-step replay (docs/vrl3.md#replay-buffer), in memory, FIFO by episode.

    VRL3 writes episodes to files read by 4 loader workers; the sampling rule is the same: an episode
    uniformly, then a start index uniformly. Each episode holds L+1 observations and L transitions.
    """

    def __init__(self, capacity: int, nstep: int, discount: float, rng: np.random.Generator):
        self.capacity, self.nstep, self.discount, self.rng = capacity, nstep, discount, rng
        self.episodes: list[dict[str, np.ndarray]] = []
        self.size = 0

    def add_episode(self, ep: dict[str, np.ndarray]) -> None:
        n = len(ep["action"])
        if n < 1:
            return
        if len(ep["image"]) != n + 1:
            raise MbabenchError("replay episode needs one more observation than actions")
        self.episodes.append(ep)
        self.size += n
        while self.size > self.capacity and len(self.episodes) > 1:
            self.size -= len(self.episodes.pop(0)["action"])

    def __len__(self) -> int:
        return self.size

    def sample(self, batch_size: int, device: torch.device) -> dict[str, torch.Tensor]:
        """n-step batch: R = sum_i (prod_{j<i} gamma d_j) r_i, gamma_n = prod gamma d_i (truncated at episode end)."""
        cols = {k: [] for k in ("image", "sensor", "action", "reward", "discount", "next_image", "next_sensor")}
        for e in self.rng.integers(len(self.episodes), size=batch_size):
            ep = self.episodes[e]
            length = len(ep["action"])
            # VRL3 starts only full n-step windows (index in [1, len - n + 1] of its obs-inclusive episodes)
            t = int(self.rng.integers(0, max(length - self.nstep, 0) + 1))
            end = min(t + self.nstep, length)
            ret, disc = 0.0, 1.0
            for i in range(t, end):
                ret += disc * ep["reward"][i]
                disc *= self.discount * ep["discount"][i]
            cols["image"].append(ep["image"][t])
            cols["sensor"].append(ep["sensor"][t])
            cols["action"].append(ep["action"][t])
            cols["reward"].append([ret])
            cols["discount"].append([disc])
            cols["next_image"].append(ep["image"][end])
            cols["next_sensor"].append(ep["sensor"][end])
        return {k: torch.as_tensor(np.asarray(v), device=device).float() if k not in ("image", "next_image")
                else torch.as_tensor(np.asarray(v), device=device) for k, v in cols.items()}
