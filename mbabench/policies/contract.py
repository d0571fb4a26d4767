"""The policy contract checked on a tiny synthetic batch, so a plug-in that breaks it is refused at build
time in one line instead of failing hours into a sweep (or, worse, training on the wrong shapes).

The check builds a second instance of the policy and runs `fit_normalizer`, `compute_loss` (and its
backward pass) and `predict_action` on 2 windows of random data shaped as the task's (its point count,
84 x 84 images, 96 imagined hand points), with every random number generator forked, so the policy a
run trains and the run's RNG streams are exactly what they would be without it.
"""

from __future__ import annotations

import random

import numpy as np
import torch

from mbabench import constants as C
from mbabench.errors import MbabenchError

BATCH = 2
POINTS = 512  # when no task is given: MetaWorld's and Adroit's count (tasks.yaml num_points)
IMAGE_SIZE = 84  # what the suites render
_REQUIRED = ("obs_keys", "horizon", "n_obs_steps", "n_action_steps", "fit_normalizer", "compute_loss", "predict_action")


def _fail(where: str, why: str) -> MbabenchError:
    return MbabenchError(f"{where} does not honour the policy contract (docs/plugins.md): {why}")


def _obs(key: str, b: int, t: int, agent_pos_dim: int, pc_channels: int, points: int, g: torch.Generator) -> torch.Tensor:
    if key == C.POINT_CLOUD:
        return torch.randn(b, t, points, pc_channels, generator=g)
    if key == C.IMAGE:
        return torch.rand(b, t, 3, IMAGE_SIZE, IMAGE_SIZE, generator=g)
    if key == C.AGENT_POS:
        return torch.randn(b, t, agent_pos_dim, generator=g)
    if key == C.IMAGINED_ROBOT:
        return torch.randn(b, t, 96, 3, generator=g)
    raise KeyError(key)


def _check_shape(where: str, name: str, x, shape: tuple[int, ...]) -> None:
    if not isinstance(x, torch.Tensor) or tuple(x.shape) != shape:
        got = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
        raise _fail(where, f"{name} is {got}, expected {shape}")


def check_contract(build, where: str, action_dim: int, agent_pos_dim: int, object_motion: bool, pc_channels: int = 3,
                   points: int = POINTS) -> None:
    """Build a policy with `build()` and exercise the contract on a tiny batch of `points`-point clouds;
    raise naming `where` (and the method that broke it) if it fails."""
    with torch.random.fork_rng(devices=[]):
        np_state, py_state = np.random.get_state(), random.getstate()
        try:
            _exercise(build, where, action_dim, agent_pos_dim, object_motion, pc_channels, points)
        finally:
            np.random.set_state(np_state)
            random.setstate(py_state)


def _exercise(build, where, action_dim, agent_pos_dim, object_motion, pc_channels, points) -> None:
    try:
        policy = build()
    except MbabenchError:
        raise
    except Exception as e:
        raise _fail(where, f"building it raised {type(e).__name__}: {str(e).strip()[:160]}") from None
    missing = [m for m in _REQUIRED if not hasattr(policy, m)]
    if missing:
        raise _fail(where, f"it has no {', '.join(missing)}")
    T, To, Ta = policy.horizon, policy.n_obs_steps, policy.n_action_steps
    if not all(isinstance(v, int) and v >= 1 for v in (T, To, Ta)) or To - 1 + Ta > T:
        raise _fail(where, f"horizon {T!r}, n_obs_steps {To!r}, n_action_steps {Ta!r} must be positive ints with "
                           "n_obs_steps - 1 + n_action_steps <= horizon")
    unknown = [k for k in policy.obs_keys if k not in (C.POINT_CLOUD, C.IMAGE, C.AGENT_POS, C.IMAGINED_ROBOT)]
    if unknown:
        raise _fail(where, f"obs_keys {unknown} are not observations the demos hold")
    g = torch.Generator().manual_seed(0)
    batch = {k: _obs(k, BATCH, T, agent_pos_dim, pc_channels, points, g) for k in policy.obs_keys}
    batch[C.ACTION] = torch.randn(BATCH, T, action_dim, generator=g)
    if object_motion:
        batch[C.OBJECT_MOTION] = torch.randn(BATCH, T, 9, generator=g)
    arrays = {k: v.reshape(-1, v.shape[-1]).numpy() for k, v in batch.items() if k in (C.ACTION, C.AGENT_POS, C.POINT_CLOUD, C.OBJECT_MOTION)}
    method = "fit_normalizer"
    try:
        policy.fit_normalizer(arrays)
        policy.train()
        method = "compute_loss"
        losses = policy.compute_loss(batch)
        if not isinstance(losses, dict) or not {"loss", "loss_action"} <= set(losses):
            raise _fail(where, "compute_loss must return a dict with 'loss' and 'loss_action'")
        loss = losses["loss"]
        if not isinstance(loss, torch.Tensor) or loss.numel() != 1 or not loss.requires_grad:
            raise _fail(where, "compute_loss's 'loss' must be a scalar tensor that back-propagates")
        method = "the backward pass of compute_loss's 'loss'"
        loss.backward()
        policy.eval()
        method = "predict_action"
        out = policy.predict_action({k: batch[k][:, :To] for k in policy.obs_keys}, generator=torch.Generator().manual_seed(0))
    except MbabenchError:
        raise
    except Exception as e:
        text = str(e).strip().splitlines()[0][:160] if str(e).strip() else ""
        raise _fail(where, f"{method} raised {type(e).__name__} on a {BATCH}-window batch of {points}-point clouds: {text}") from None
    if not isinstance(out, dict):
        raise _fail(where, "predict_action must return a dict with 'action' and 'action_pred'")
    _check_shape(where, "predict_action's 'action'", out.get("action"), (BATCH, Ta, action_dim))
    _check_shape(where, "predict_action's 'action_pred'", out.get("action_pred"), (BATCH, T, action_dim))
