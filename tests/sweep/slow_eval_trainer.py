"""The real trainer (`mbabench.train.train_run`) on a toy env whose evaluations can be made slow.

With `SLOW_EVAL_S` in the environment every evaluation sleeps that long after it finishes, which
holds a run in the moment between its first `train_log.parquet` row (epoch 0) and its first
`checkpoint.pt` (written after the epoch-0 evaluation): a test can kill the sweep there.
"""

from __future__ import annotations

import os
import time

import gymnasium
import numpy as np

TRAINER = "slow_eval_trainer:train_run"


class ToyEnv(gymnasium.Env):
    """MetaWorld's observation and action shapes, nothing to solve."""

    observation_space = gymnasium.spaces.Dict({
        "point_cloud": gymnasium.spaces.Box(-np.inf, np.inf, (32, 6), np.float32),
        "agent_pos": gymnasium.spaces.Box(-np.inf, np.inf, (9,), np.float32)})
    action_space = gymnasium.spaces.Box(-1, 1, (4,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def _obs(self):
        return {"point_cloud": self.np_random.standard_normal((32, 6)).astype(np.float32),
                "agent_pos": np.zeros(9, np.float32)}

    def step(self, action):
        self.t += 1
        return self._obs(), 0.0, False, self.t >= 8, {"success": False}


def train_run(**kwargs):
    import mbabench.evaluate as E
    from mbabench.train import train_run as real_train

    real_evaluate = E.evaluate

    def slow_evaluate(*a, **kw):
        out = real_evaluate(*a, **kw)
        time.sleep(float(os.environ.get("SLOW_EVAL_S", "0")))
        return out

    E.make_env = lambda spec, **kw: ToyEnv()
    E.evaluate = slow_evaluate
    return real_train(**kwargs)
