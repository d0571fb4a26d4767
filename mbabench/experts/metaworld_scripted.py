"""MetaWorld's own scripted experts (`metaworld.policies`), acting on the raw 39-d state.

DP3 generates MetaWorld demos with these policies, without action noise (docs/protocol.md#metaworld).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.tasks import TaskSpec


class ScriptedExpert:
    """Wraps `ENV_POLICY_MAP[env_id]()`; stateless, so `reset` has nothing to clear."""

    needs_render = False  # acts on full_state only: demo generation may probe episodes without cameras

    def __init__(self, env_id: str):
        from metaworld.policies import ENV_POLICY_MAP

        if env_id not in ENV_POLICY_MAP:
            raise MbabenchError(f"metaworld has no scripted policy for {env_id!r}")
        self.env_id = env_id
        self.policy = ENV_POLICY_MAP[env_id]()

    def reset(self) -> None:
        pass

    def act(self, obs: dict) -> np.ndarray:
        """(4,) float32 action from `obs['full_state']` (39,)."""
        if C.FULL_STATE not in obs:
            raise MbabenchError(f"{self.env_id}: the scripted expert needs obs[{C.FULL_STATE!r}]")
        state = np.asarray(obs[C.FULL_STATE], dtype=np.float64)
        return np.asarray(self.policy.get_action(state), dtype=np.float32)


def load_expert(spec: TaskSpec, checkpoint: Path | None = None) -> ScriptedExpert:
    if checkpoint is not None:
        raise MbabenchError(f"{spec.id}: the scripted expert takes no checkpoint (got {checkpoint})")
    return ScriptedExpert(spec.env_id)
