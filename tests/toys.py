"""Tiny synthetic demo stores and a toy point-mass env, so policy, training and evaluation tests need
no simulator. Its fixtures are registered for every test by tests/conftest.py."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
import torch

from mbabench.demos.store import store_path, write_store

N_POINTS = 32


def toy_obs(pos: np.ndarray, goal: np.ndarray, rng: np.random.Generator | None = None, image_size: int = 84) -> dict:
    """A point cloud that shows the agent (first half) and the goal (second half), and a blank image."""
    rng = rng or np.random.default_rng(0)
    pts = np.concatenate([pos + 0.01 * rng.standard_normal((N_POINTS // 2, 3)), goal + 0.01 * rng.standard_normal((N_POINTS // 2, 3))])
    pc = np.concatenate([pts, np.full((N_POINTS, 3), 128.0)], axis=1).astype(np.float32)
    img = np.zeros((image_size, image_size, 3), dtype=np.uint8)
    img[..., 0] = np.uint8(np.clip(128 + 100 * goal[0], 0, 255))
    return {"point_cloud": pc, "image": img, "agent_pos": np.concatenate([pos, pos, goal]).astype(np.float32),
            "object_pose": np.concatenate([goal, [1, 0, 0, 0]]).astype(np.float32)}


class ToyReachEnv(gymnasium.Env):
    """Move a point to a random goal: 4-d action (3-d velocity + unused gripper), success within 0.05."""

    def __init__(self, episode_length: int = 24, **_):
        self.observation_space = gymnasium.spaces.Dict({
            "point_cloud": gymnasium.spaces.Box(-np.inf, np.inf, (N_POINTS, 6), np.float32),
            "image": gymnasium.spaces.Box(0, 255, (84, 84, 3), np.uint8),
            "agent_pos": gymnasium.spaces.Box(-np.inf, np.inf, (9,), np.float32),
            "object_pose": gymnasium.spaces.Box(-np.inf, np.inf, (7,), np.float32)})
        self.action_space = gymnasium.spaces.Box(-1, 1, (4,), np.float32)
        self.episode_length = episode_length

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = np.zeros(3)
        self.goal = self.np_random.uniform(-0.5, 0.5, 3) * np.array([1, 1, 0])
        self.t = 0
        return toy_obs(self.pos, self.goal, self.np_random), {}

    def video_frame(self, size: int = 64):
        """A grey frame seen by a camera 2 m above the plane, looking down (the suite contract)."""
        from mbabench.suites.base import VideoFrame

        K = np.array([[size / 2, 0, size / 2], [0, size / 2, size / 2], [0, 0, 1.0]])
        T = np.diag([1.0, -1.0, -1.0, 1.0])
        T[2, 3] = 2.0
        return VideoFrame(np.full((size, size, 3), 90, np.uint8), K, T)

    def step(self, action):
        self.pos = self.pos + 0.1 * np.clip(action[:3], -1, 1)
        self.t += 1
        dist = float(np.linalg.norm(self.pos - self.goal))
        info = {"success": dist < 0.05}
        return toy_obs(self.pos, self.goal, self.np_random), -dist, False, self.t >= self.episode_length, info


def expert_episode(goal: np.ndarray, length: int = 24, rng=None) -> dict:
    rng = rng or np.random.default_rng(0)
    pos = np.zeros(3)
    rows = {"point_cloud": [], "img": [], "state": [], "action": [], "object_pose": []}
    for _ in range(length):
        o = toy_obs(pos, goal, rng)
        a = np.concatenate([np.clip((goal - pos) / 0.1, -1, 1), [0.0]])
        rows["point_cloud"].append(o["point_cloud"])
        rows["img"].append(o["image"])
        rows["state"].append(o["agent_pos"])
        rows["action"].append(a)
        rows["object_pose"].append(np.concatenate([pos, [1, 0, 0, 0]]))  # the "object" moves with the agent
        pos = pos + 0.1 * a[:3]
    return {k: np.stack(v).astype(np.uint8 if k == "img" else np.float32) for k, v in rows.items()}


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture
def toy_demos(tmp_path):
    """A 6-episode toy store at <tmp>/data/metaworld/drawer-open.zarr; returns the data folder."""
    rng = np.random.default_rng(0)
    episodes = [expert_episode(rng.uniform(-0.5, 0.5, 3) * np.array([1, 1, 0]), rng=rng) for _ in range(6)]
    data = tmp_path / "data"
    write_store(store_path(data, "metaworld/drawer-open"), episodes, {"task": "metaworld/drawer-open"})
    return data


@pytest.fixture
def toy_env(monkeypatch):
    import mbabench.evaluate

    monkeypatch.setattr(mbabench.evaluate, "make_env", lambda spec, **kw: ToyReachEnv())
