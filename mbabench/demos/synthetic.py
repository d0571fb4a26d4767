"""A tiny demo store with a task's shapes and random content: for checks of the training machinery
(the GPU check's resume step, the test suite), never for results. Its metadata says `synthetic`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mbabench.demos.store import store_path, write_store
from mbabench.tasks import get_task


def write_synthetic_store(data: Path, task_id: str, episodes: int = 3, length: int = 24, seed: int = 0) -> Path:
    """`episodes` random episodes of `length` steps under `data` (the layout `generate-demos` writes), at
    demo seed `seed`'s store (and drawn from it)."""
    spec = get_task(task_id)
    rng = np.random.default_rng(seed)
    eps = []
    for _ in range(episodes):
        quat = np.tile([1.0, 0.0, 0.0, 0.0], (length, 1))
        eps.append({
            "point_cloud": rng.uniform(-1, 1, (length, spec.num_points, 6)).astype(np.float32),
            "img": rng.integers(0, 255, (length, spec.image_size, spec.image_size, 3), dtype=np.uint8),
            "state": rng.standard_normal((length, spec.agent_pos_dim)).astype(np.float32),
            "action": rng.uniform(-1, 1, (length, spec.action_dim)).astype(np.float32),
            "object_pose": np.concatenate([rng.standard_normal((length, 3)), quat], axis=1).astype(np.float32),
        })
    return write_store(store_path(data, task_id, seed), eps, {"task": task_id, "synthetic": True})
