"""A trained VRL3 checkpoint as a demo expert."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from mbabench.errors import MbabenchError
from mbabench.experts.vrl3.agent import VRL3Agent
from mbabench.experts.vrl3.config import CHECKPOINT, VRL3Profile
from mbabench.experts.vrl3.rollout import _pixels
from mbabench.io import torch_load
from mbabench import constants as C
from mbabench.tasks import TaskSpec


def _checkpoint_path(spec: TaskSpec, checkpoint: Path | None) -> Path:
    from mbabench.experts import find_checkpoint

    return find_checkpoint(spec, checkpoint, CHECKPOINT, "VRL3")


class VRL3Expert:
    """A trained VRL3 agent as a demo expert: deterministic tanh-mean actions from image + hand joints."""

    needs_render = True  # acts on the camera image: demo generation renders every attempt

    def __init__(self, agent: VRL3Agent):
        self.agent = agent
        self.agent.eval()

    def reset(self) -> None:
        pass  # frame stack 1: the agent is memoryless

    def act(self, obs: dict) -> np.ndarray:
        return self.agent.act(_pixels(obs), obs[C.AGENT_POS], std=None)


def load_expert(spec: TaskSpec, checkpoint: Path | None = None) -> VRL3Expert:
    path = _checkpoint_path(spec, checkpoint)
    ckpt = torch_load(path)
    if not isinstance(ckpt, dict) or "task" not in ckpt:  # e.g. a PPO policy's state dicts
        raise MbabenchError(f"{path} is not a VRL3 checkpoint (no task recorded in it)")
    if ckpt["task"] != spec.id:
        raise MbabenchError(f"{path} is a VRL3 checkpoint of {ckpt['task']}, not {spec.id}")
    fields = {f.name for f in dataclasses.fields(VRL3Profile)}
    prof = VRL3Profile(**{k: v for k, v in ckpt["profile"].items() if k in fields})
    agent = VRL3Agent(spec.action_dim, spec.agent_pos_dim, prof, "cpu")
    agent.load_state(ckpt["agent"], with_optimizers=False)
    return VRL3Expert(agent)
