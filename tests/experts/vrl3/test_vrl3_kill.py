"""`train-expert` of a VRL3 expert (Adroit door, smoke profile) killed with SIGKILL mid-training, at a
seeded moment just after a log row (between a row and its checkpoint, or after both), then re-run: the
checkpoint loads, the log has each evaluation and each training row once, and the run ends at its frame
budget. (Weights are not compared with an uninterrupted run: a resume refills the replay buffer from new
episodes, by design.)"""

from __future__ import annotations

import random
import subprocess
import sys

import pandas as pd
from killing import kill_when

from mbabench.experts import load_expert
from mbabench.experts.vrl3 import CHECKPOINT, LOG
from mbabench.tasks import get_task

TASK = "adroit/door"
FRAMES = 400  # the smoke profile's budget: evaluations at frames 0, 200, 400, a checkpoint every 100


def _command(out) -> list[str]:
    return [sys.executable, "-m", "mbabench", "train-expert", "--task", TASK, "--profile", "smoke",
            "--set", f"vrl3.frames={FRAMES}", "--out", str(out), "--device", "cpu"]


def _rows(log) -> int:
    try:
        return len(pd.read_parquet(log))
    except (OSError, ValueError):
        return 0


def test_a_killed_vrl3_training_resumes_without_a_duplicate_row(tmp_path):
    rng = random.Random(5)
    folder = tmp_path / "adroit" / "door"
    rows = rng.randint(2, 3)  # after the first training row: stage 3 is under way
    kill_when(_command(tmp_path), lambda: _rows(folder / LOG), rows, rng.uniform(0.0, 0.3), "VRL3 training")
    assert _rows(folder / LOG) >= rows
    assert pd.read_parquet(folder / LOG)["frame"].max() < FRAMES  # killed mid-run, not after it finished
    subprocess.run(_command(tmp_path), check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=120)

    log = pd.read_parquet(folder / LOG)
    keys = list(zip(log["kind"], log["frame"]))
    assert len(keys) == len(set(keys)), f"a row logged twice: {keys}"
    assert [f for k, f in keys if k == "eval"] == [0, 200, 400]
    assert log["frame"].max() == FRAMES
    assert load_expert(get_task(TASK), folder / CHECKPOINT) is not None  # the resumed checkpoint loads
