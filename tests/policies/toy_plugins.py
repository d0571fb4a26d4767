"""Plug-ins for the registry tests: a good one with settings (an MBA host), and ones that break the rules."""

from __future__ import annotations

import dataclasses

import torch

from mbabench.errors import MbabenchError
from mbabench.policies import PolicySpec
from mbabench.policies.dp3 import build_dp3


@dataclasses.dataclass(frozen=True)
class ToyConfig:
    width: int = 4
    """unused by the policy; the tests set it with --set toy.width=..."""

    def __post_init__(self):
        if self.width < 1:
            raise MbabenchError(f"toy.width must be >= 1, got {self.width}")


def build_toy(a, s, profile, **kw):
    return build_dp3(a, s, profile.dp3, **kw)


TOY = PolicySpec("toy", build_toy, config=ToyConfig, profile_defaults={"smoke": ToyConfig(width=2)}, mba_host=True)


class WrongChunk(torch.nn.Module):
    """DP3 whose predict_action returns one step fewer than it promises."""

    def __init__(self, inner):
        super().__init__()
        self.inner = inner
        self.obs_keys, self.horizon = inner.obs_keys, inner.horizon
        self.n_obs_steps, self.n_action_steps = inner.n_obs_steps, inner.n_action_steps

    def fit_normalizer(self, arrays):
        self.inner.fit_normalizer(arrays)

    def compute_loss(self, batch):
        return self.inner.compute_loss(batch)

    def predict_action(self, obs, generator=None):
        out = self.inner.predict_action(obs, generator)
        return {**out, "action": out["action"][:, :-1]}


class NoActionLoss(WrongChunk):
    def compute_loss(self, batch):
        return {"loss": self.inner.compute_loss(batch)["loss"]}


class FixedPoints(WrongChunk):
    """An encoder over a fixed number of points (a flattening MLP, say): right only for DexArt's 1024."""

    def compute_loss(self, batch):
        if batch["point_cloud"].shape[2] != 1024:
            raise RuntimeError(f"built for 1024 points, got {batch['point_cloud'].shape[2]}")
        return self.inner.compute_loss(batch)

    def predict_action(self, obs, generator=None):
        return self.inner.predict_action(obs, generator)


class FailsInTraining(FixedPoints):
    """Passes the contract check's 2-window batch, then breaks on the first training batch (a plug-in's bug)."""

    def compute_loss(self, batch):
        if batch["point_cloud"].shape[0] > 2:
            raise RuntimeError("shape mismatch in my_layer")
        return self.inner.compute_loss(batch)


FAILS_IN_TRAINING = PolicySpec("failing", lambda a, s, p, **kw: FailsInTraining(build_toy(a, s, p, **kw)))
WRONG_CHUNK = PolicySpec("wrongchunk", lambda a, s, p, **kw: WrongChunk(build_toy(a, s, p, **kw)))
NO_ACTION_LOSS = PolicySpec("noactionloss", lambda a, s, p, **kw: NoActionLoss(build_toy(a, s, p, **kw)))
FIXED_POINTS = PolicySpec("fixedpoints", lambda a, s, p, **kw: FixedPoints(build_toy(a, s, p, **kw)))
CLASH = PolicySpec("dp3", build_toy)
TOY_AGAIN = PolicySpec("toy", build_toy)  # another package's policy of the same name
ALL = PolicySpec("all", build_toy)
NO_HOST = PolicySpec("nohost", build_toy)  # mba_host=False: no nohost_mba
CLASH_VARIANT = PolicySpec("toy_mba", build_toy)
CLASH_SECTION = PolicySpec("training", build_toy)
NOT_A_SPEC = {"name": "dict"}
