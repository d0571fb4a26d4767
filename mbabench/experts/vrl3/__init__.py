"""VRL3 (Wang et al., NeurIPS 2022): the pixel actor-critic that generates DP3's Adroit demos (docs/vrl3.md).

DP3 downloads pickled VRL3 agents that need VRL3's source to unpickle; mbabench trains its own.
What is here, by the stages of docs/vrl3.md#three-stages:

* Stage 1 (ImageNet pretraining of the encoder) cannot run here. The encoder starts from scratch
  by default; `encoder_weights` (a local `.pth`/`.pt` with a `state_dict` of VRL3's resnet6_32channel
  classifier, or a plain state dict) loads pretrained weights, `module.` prefix stripped, the `fc`
  head ignored, as VRL3 does (docs/vrl3.md#encoder); matched by position, count and shapes checked.
* Stage 2 (offline RL on demos with a conservative Q loss, docs/vrl3.md#stage-2-offline) runs when demonstrations are given
  (`demos=`: an `.npz` of DAPG-style paths, see `load_demo_paths`). DAPG's 25 human demos per task
  are not available here, so by default stage 2 is skipped and stage 3 starts from an empty buffer:
  VRL3 then behaves like DrQ-v2 with sparse rewards, which is expected to learn much more slowly
  (docs/vrl3.md#human-demos) (VRL3's paper numbers assume the demos).
* Stage 3 (online RL, docs/vrl3.md#stage-3-online): twin-Q critic on n-step returns with the safe-Q target, deterministic
  actor with a fixed small exploration σ, random-shift augmentation, encoder trained through the
  critic only, Polyak target critic, episode-uniform replay.

Deviations, each also noted where it happens: the replay buffer lives in memory (VRL3: episode files
and 4 loader workers; same sampling rule), a resumed run restores networks, optimisers, counters and
RNGs but not the replay buffer (it is refilled online), and the `cpu`/`smoke` profiles shrink batch,
width and budget. Checkpoints are state dicts, never pickled agents, so loading one runs no code.

The package follows those seams: `config` (profiles, ranges; `--set vrl3.FIELD`), `networks`, `agent`, `replay`, `rollout` (env
I/O, VRL3's evaluation, demos), `training` (the loop) and `expert` (a checkpoint as a demo expert);
the names below are its public surface (`mbabench.experts` calls `load_expert` and `train`).
"""

from mbabench.experts.vrl3.agent import VRL3Agent
from mbabench.experts.vrl3.config import CHECKPOINT, LOG, PROFILES, RANGES, SUCCESS_SUBSTEPS, VRL3Profile
from mbabench.experts.vrl3.expert import VRL3Expert, load_expert
from mbabench.experts.vrl3.networks import Actor, Critic, RandomShift, ResNet6Encoder, safe_q_target, sample_action
from mbabench.experts.vrl3.replay import ReplayBuffer
from mbabench.experts.vrl3.rollout import (demo_episodes, evaluate, load_demo_paths, replay_demos, replay_store_demos,
                                           run_episode)
from mbabench.experts.vrl3.training import train

__all__ = ["CHECKPOINT", "LOG", "PROFILES", "RANGES", "SUCCESS_SUBSTEPS", "Actor", "Critic", "RandomShift",
           "ReplayBuffer", "ResNet6Encoder", "VRL3Agent", "VRL3Expert", "VRL3Profile", "demo_episodes", "evaluate",
           "load_demo_paths", "load_expert", "replay_demos", "replay_store_demos", "run_episode", "safe_q_target",
           "sample_action", "train"]
