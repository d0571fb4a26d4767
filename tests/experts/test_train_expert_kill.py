"""`train-expert` (DexArt PPO, smoke profile) killed with SIGKILL at seeded random moments (in start-up,
and after a drawn number of PPO iterations), then re-run: the checkpoint loads, the log has each
iteration once, and the run ends where an uninterrupted one does. (The weights are not compared: a
resumed PPO restarts its env episodes and RNG streams, which SB3 does not checkpoint.)"""

from __future__ import annotations

import random
import subprocess
import sys

import pandas as pd
import pytest
import torch
from killing import kill_when

from mbabench.tasks import get_task

pytest.importorskip("stable_baselines3")
pytest.importorskip("sapien")

from mbabench.experts import ppo  # noqa: E402

TASK = "dexart/laptop"
ITERATION = ppo.PROFILES["smoke"].n_steps  # env steps per PPO iteration (one env), a log row and a checkpoint each
TIMESTEPS = 5 * ITERATION


def _command(out) -> list[str]:
    return [sys.executable, "-m", "mbabench", "train-expert", "--task", TASK, "--profile", "smoke", "--timesteps",
            str(TIMESTEPS), "--out", str(out), "--device", "cpu"]


def _rows(log) -> int:
    try:
        return len(pd.read_parquet(log))
    except (OSError, ValueError):
        return 0


def _kill_when(out, rows: int | None, delay: float) -> None:
    """Start a training and SIGKILL it `delay` s after its log has `rows` rows (None: after start)."""
    log = out / "dexart" / "laptop" / ppo.LOG
    kill_when(_command(out), lambda: _rows(log), rows, delay, "training")


def test_a_killed_expert_training_resumes_without_a_duplicate_iteration(tmp_path):
    rng = random.Random(11)
    killed, clean = tmp_path / "killed", tmp_path / "clean"
    _kill_when(killed, None, rng.uniform(0.5, 4.0))
    rows = rng.randint(1, 4)
    _kill_when(killed, rows, rng.uniform(0.0, 0.2))  # between an iteration's log row and its checkpoint, or after
    folder = killed / "dexart" / "laptop"
    assert _rows(folder / ppo.LOG) >= rows
    subprocess.run(_command(killed), check=True, stdout=subprocess.DEVNULL, timeout=120)
    subprocess.run(_command(clean), check=True, stdout=subprocess.DEVNULL, timeout=120)

    expected = list(range(ITERATION, TIMESTEPS + 1, ITERATION))
    for out in (killed, clean):
        assert ppo.training_log(out / "dexart" / "laptop").timesteps.tolist() == expected
        state = torch.load(out / "dexart" / "laptop" / ppo.CHECKPOINT, weights_only=True)
        assert state["num_timesteps"] == TIMESTEPS
    assert ppo.load_expert(get_task(TASK), killed).state_dim == ppo.load_expert(get_task(TASK), clean).state_dim
