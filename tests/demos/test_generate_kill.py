"""`generate-demos` killed with SIGKILL at seeded random moments (in start-up or the first episode, and
after a drawn number of kept episodes), then re-run to the end: no corrupt store, no episode twice, and the store is the
one an uninterrupted run writes, array for array (same machine, same kind of process)."""

from __future__ import annotations

import json
import random
import subprocess
import sys

import numpy as np
from killing import kill_when

from mbabench.demos.partial import PROGRESS, partial_path
from mbabench.demos.store import DemoStore, is_complete, store_path

TASK = "metaworld/reach"
EPISODES = 3


def _command(out) -> list[str]:
    return [sys.executable, "-m", "mbabench", "generate-demos", "--tasks", TASK, "--episodes", str(EPISODES),
            "--out", str(out)]


def _kept(progress) -> int:
    try:
        return len(json.loads(progress.read_text())["kept"])
    except (OSError, ValueError, KeyError):
        return 0


def _kill_when(out, kept: int | None, delay: float) -> None:
    """Start a generation and SIGKILL it `delay` s after it has kept `kept` episodes (None: after start)."""
    progress = partial_path(store_path(out, TASK)) / PROGRESS
    kill_when(_command(out), lambda: _kept(progress), kept, delay, "generation")
    assert not store_path(out, TASK).exists() or is_complete(store_path(out, TASK))  # never a half store


def test_a_killed_generation_resumes_to_the_uninterrupted_store(tmp_path):
    rng = random.Random(7)
    killed, clean = tmp_path / "killed", tmp_path / "clean"
    _kill_when(killed, None, rng.uniform(0.5, 3.0))  # anywhere in start-up or the first episodes
    kept = rng.randint(1, EPISODES - 1)
    _kill_when(killed, kept, rng.uniform(0.0, 0.3))  # between episodes, or inside the next one
    assert _kept(partial_path(store_path(killed, TASK)) / PROGRESS) >= kept
    subprocess.run(_command(killed), check=True, stdout=subprocess.DEVNULL, timeout=120)
    subprocess.run(_command(clean), check=True, stdout=subprocess.DEVNULL, timeout=120)

    resumed, reference = DemoStore(store_path(killed, TASK)), DemoStore(store_path(clean, TASK))
    seeds = resumed.attrs["episode_seeds"]
    assert len(seeds) == len(set(seeds)) == EPISODES  # no episode twice
    assert resumed.attrs == reference.attrs  # seeds, expert statistics, versions
    assert list(resumed.episode_ends) == list(reference.episode_ends)
    assert resumed.available == reference.available
    for key in reference.available:
        np.testing.assert_array_equal(resumed.arrays[key], reference.arrays[key], err_msg=key)
    assert not partial_path(store_path(killed, TASK)).exists()  # the episodes so far go once the store is whole
