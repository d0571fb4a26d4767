"""The DexArt PPO expert's settings (`--set ppo.FIELD=VALUE`): the `paper`, `cpu` and `smoke` profiles,
each field's range, and the rules that tie fields together. Resolved by `mbabench.experts.settings`."""

from __future__ import annotations

import dataclasses
import math

from mbabench.errors import MbabenchError
from mbabench.overrides import COUNT, NON_NEGATIVE, NON_NEGATIVE_INT, POSITIVE, Range


@dataclasses.dataclass(frozen=True)
class PPOProfile:
    """PPO settings; the defaults are `paper`, DexArt's README command (docs/dexart.md#ppo-hyperparameters)."""

    total_timesteps: int = 100_000_000  # env steps to train for
    n_envs: int = 10  # parallel envs (SubprocVecEnv when > 1)
    n_steps: int = 2000  # rollout length per env per PPO iteration
    batch_size: int = 500  # minibatch size
    n_epochs: int = 10  # passes over each rollout
    learning_rate: float = 1e-4  # constant (DexArt's adaptive-lr bounds are equal, so it never moves)
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    net_arch: tuple[int, ...] = (256, 256)  # pi and vf MLPs on the state (DexArt: 320-d features -> [64, 64])
    checkpoint_every: int = 1  # PPO iterations between checkpoints
    torch_threads: int = 1  # MLPs this small gain nothing from more threads
    normalize: bool = False  # SB3 VecNormalize on observations and rewards (a deviation; `ppo` module docstring)
    # Behaviour-clone this many successful scripted-expert episodes into the fresh policy before PPO
    # (a deviation, `ppo_warmstart`); 0 trains from scratch as DexArt does.
    warm_start_episodes: int = 0
    warm_start_log_std: float = -2.5  # the actor's log-std after cloning: PPO's exploration noise
    warm_start_epochs: int = 100  # passes of behaviour cloning over the scripted steps
    warm_start_dagger_rounds: int = 0  # then rounds of DAgger relabelling by the scripted expert ...
    warm_start_dagger_episodes: int = 20  # ... of this many episodes each


PROFILES = {
    # DexArt: --n 100 --workers 10 --iter 5000 --bs 500 --lr 1e-4 -> 10 envs x 2000 steps, 1e8 steps.
    "paper": PPOProfile(),
    # Two-core machines: 2 envs, shorter rollouts, and a warm start from the scripted expert, which PPO
    # then fine-tunes at a small learning rate (at 3e-4 its first update undid the cloned policy).
    "cpu": PPOProfile(total_timesteps=2_000_000, n_envs=2, n_steps=1000, batch_size=500, n_epochs=10, learning_rate=3e-5,
                      normalize=True, warm_start_episodes=50, warm_start_dagger_rounds=3),
    # Tests: a few hundred steps in one process.
    "smoke": PPOProfile(total_timesteps=256, n_envs=1, n_steps=128, batch_size=64, n_epochs=1, learning_rate=3e-4,
                        net_arch=(32, 32)),
}

# Every numeric field (tests/experts/test_settings.py checks that none is missing).
RANGES: dict[type, dict[str, Range]] = {
    # env steps may pass 2**31 at a cluster's budget: a bound of their own, so COUNT's int32 cap does not apply
    PPOProfile: {"total_timesteps": Range(1, 2**53, integer=True), "n_envs": COUNT, "n_steps": COUNT,
                 "batch_size": Range(2, integer=True),  # SB3 normalises advantages within a minibatch
                 "n_epochs": COUNT, "learning_rate": POSITIVE, "gamma": Range(0, 1), "gae_lambda": Range(0, 1),
                 "clip_range": POSITIVE, "ent_coef": NON_NEGATIVE, "vf_coef": NON_NEGATIVE, "max_grad_norm": POSITIVE,
                 "net_arch": Range(1, integer=True, empty=True),  # () = a linear policy, as SB3 allows
                 "checkpoint_every": COUNT, "torch_threads": COUNT,
                 "warm_start_episodes": NON_NEGATIVE_INT, "warm_start_log_std": Range(-math.inf),
                 "warm_start_epochs": COUNT, "warm_start_dagger_rounds": NON_NEGATIVE_INT,
                 "warm_start_dagger_episodes": COUNT},
}

# What a resume may change: how long it trains and how often it checkpoints, not what it trains.
FREE_ON_RESUME = frozenset({"total_timesteps", "checkpoint_every", "torch_threads"})


def check_config(prof: PPOProfile) -> None:
    """The rule that ties fields together: a minibatch is drawn from one rollout of all envs."""
    rollout = prof.n_envs * prof.n_steps
    if prof.batch_size > rollout:
        raise MbabenchError(f"ppo.batch_size ({prof.batch_size}) must be <= ppo.n_envs x ppo.n_steps ({rollout}): "
                            "a minibatch is drawn from one rollout")
