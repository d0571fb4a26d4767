"""VRL3 hyperparameters (docs/vrl3.md#hyperparameters), set with `--set vrl3.FIELD=VALUE`: the `paper`,
`cpu` and `smoke` profiles, each field's range and the rules that tie fields together (resolved by
`mbabench.experts.settings`); file names, success rule."""

from __future__ import annotations

import dataclasses
import math

from mbabench.errors import MbabenchError
from mbabench.overrides import COUNT, NON_NEGATIVE, NON_NEGATIVE_INT, POSITIVE, Range

CHECKPOINT = "checkpoint.pt"
LOG = "vrl3_log.parquet"
# VRL3's evaluation success: raw sub-steps with the goal achieved must exceed this (docs/vrl3.md#the-adroit-v0-tasks).
SUCCESS_SUBSTEPS = {"hammer": 25, "door": 25, "pen": 20}
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclasses.dataclass(frozen=True)
class VRL3Profile:
    """VRL3 hyperparameters (docs/vrl3.md#hyperparameters); the defaults are `paper`, the released config."""

    frames: int = 4_100_000
    """stage-3 environment frames (raw steps = agent steps x action repeat); VRL3: 4.1 M for every task"""
    stage2_updates: int = 30_000
    """offline updates on the demos (only when demos are given)"""
    batch_size: int = 256
    replay_size: int = 1_000_000
    """transitions kept (FIFO by episode; VRL3 keeps 1 M)"""
    hidden_dim: int = 1024
    feature_dim: int = 50
    update_every_steps: int = 2
    """one update every this many agent steps"""
    nstep: int = 3
    discount: float = 0.99
    lr: float = 1e-4
    encoder_lr_scale: float = 1.0
    """encoder lr = lr x this (VRL3: 1 for door/hammer/pen)"""
    critic_target_tau: float = 0.01
    std: float = 0.01
    """stage-3 exploration sigma (constant: std0 = std1 = 0.01)"""
    stddev_clip: float = 0.3
    stage2_std: float = 0.1
    cql_weight: float = 1.0
    cql_temp: float = 1.0
    cql_n_random: int = 10
    stage2_bc_weight: float = 0.0
    """stage 2 only: + this x MSE(actor mean, demo action) in the actor loss (VRL3's `stage2_bc_weight`, 0 in its
    released config; docs/vrl3.md#stage-2-offline)"""
    safe_q_threshold: float = 200.0
    safe_q_factor: float = 0.5
    pretanh_threshold: float = 5.0
    pretanh_penalty: float = 1e-3
    aug_pad: int = 4
    eval_every_frames: int = 50_000
    eval_episodes: int = 25
    checkpoint_every_frames: int = 10_000
    min_replay_steps: int = 0
    """agent steps stored before the first update (VRL3: 0, no seed phase); small profiles warm up a little"""
    resume_refill_steps: int = 10_000
    """agent steps collected with the restored policy before a resumed run updates again: the replay
    buffer is not checkpointed (tens of GB), and without a refill the resumed agent would be trained
    on the demos and its first one or two fresh episodes (the refill's frames count toward `frames`)"""
    encoder_weights: str | None = None
    """stage 1 substitute: a local file of pretrained encoder weights; None trains the encoder from scratch"""
    snapshots: bool = False
    """keep the checkpoint of every evaluation as `snapshots/frame<N>.pt` (the first right after stage 2), for
    `eval-expert`; changes nothing in the training"""


PROFILES = {
    "paper": VRL3Profile(),
    # A CPU run: one task in a few hours on a shared laptop-class CPU. Same algorithm, smaller nets and batch.
    "cpu": VRL3Profile(frames=200_000, batch_size=32, replay_size=100_000, hidden_dim=256,
                       eval_every_frames=10_000, eval_episodes=5, checkpoint_every_frames=2_000, min_replay_steps=200,
                       resume_refill_steps=2_000),
    # Plumbing only: seconds.
    "smoke": VRL3Profile(frames=400, stage2_updates=2, batch_size=4, replay_size=2_000, hidden_dim=16,
                         eval_every_frames=200, eval_episodes=1, checkpoint_every_frames=100, min_replay_steps=10,
                         resume_refill_steps=30),
}


# Every numeric field (tests/experts/test_settings.py checks that none is missing).
RANGES: dict[type, dict[str, Range]] = {
    VRL3Profile: {"frames": Range(1, 2**53, integer=True), "stage2_updates": NON_NEGATIVE_INT, "batch_size": COUNT, "replay_size": COUNT,
                  "hidden_dim": COUNT, "feature_dim": COUNT, "update_every_steps": COUNT, "nstep": COUNT,
                  "discount": Range(0, 1), "lr": POSITIVE, "encoder_lr_scale": NON_NEGATIVE,
                  "critic_target_tau": Range(0, 1, low_open=True), "std": NON_NEGATIVE, "stddev_clip": NON_NEGATIVE,
                  "stage2_std": NON_NEGATIVE, "cql_weight": NON_NEGATIVE, "cql_temp": POSITIVE, "cql_n_random": COUNT,
                  "stage2_bc_weight": NON_NEGATIVE, "safe_q_threshold": Range(-math.inf), "safe_q_factor": NON_NEGATIVE,
                  "pretanh_threshold": POSITIVE, "pretanh_penalty": NON_NEGATIVE, "aug_pad": NON_NEGATIVE_INT,
                  "eval_every_frames": COUNT, "eval_episodes": COUNT, "checkpoint_every_frames": COUNT,
                  "min_replay_steps": NON_NEGATIVE_INT, "resume_refill_steps": NON_NEGATIVE_INT},
}

# What a resume may change: how long it trains, how often it evaluates, checkpoints and keeps snapshots,
# and how much it refills, not what it trains (evaluation episodes are deterministic and use no training RNG).
FREE_ON_RESUME = frozenset({"frames", "eval_every_frames", "eval_episodes", "checkpoint_every_frames",
                            "resume_refill_steps", "snapshots"})


def check_config(prof: VRL3Profile) -> None:
    """The rule that ties fields together: updates start once the buffer holds `min_replay_steps`."""
    if prof.min_replay_steps > prof.replay_size:
        raise MbabenchError(f"vrl3.min_replay_steps ({prof.min_replay_steps}) must be <= vrl3.replay_size "
                            f"({prof.replay_size}): the replay buffer would never hold enough steps to start updating")
