"""What the trainers share: RNG states that survive a checkpoint, log truncation."""

import random

import numpy as np
import pandas as pd
import torch

from mbabench.checkpoint import rng_state, set_rng_state, truncate_log
from mbabench.io import torch_load, torch_save, write_parquet


def _draw(loader: torch.Generator, gen: np.random.Generator) -> tuple:
    return (torch.rand(3).tolist(), np.random.rand(3).tolist(), random.random(),
            torch.randperm(10, generator=loader).tolist(), gen.integers(1 << 30, size=3).tolist())


def test_every_rng_state_round_trips_through_a_weights_only_checkpoint(tmp_path):
    loader, gen = torch.Generator().manual_seed(1), np.random.default_rng(2)
    np.random.randn()  # leaves a cached gaussian in numpy's global state
    torch_save({"rng": rng_state(loader=loader, numpy_rng=gen)}, tmp_path / "c.pt")
    expected = _draw(loader, gen)
    loader2, gen2 = torch.Generator().manual_seed(99), np.random.default_rng(99)
    set_rng_state(torch_load(tmp_path / "c.pt")["rng"], loader=loader2, numpy_rng=gen2)
    assert _draw(loader2, gen2) == expected


def test_vrl3_checkpoints_of_the_old_layout_still_restore_its_generator():
    gen = np.random.default_rng(5)
    old = {"torch": torch.get_rng_state(), "numpy": gen.bit_generator.state}
    expected = gen.integers(1 << 30, size=4).tolist()
    gen2 = np.random.default_rng(0)
    set_rng_state(old, numpy_rng=gen2)
    assert gen2.integers(1 << 30, size=4).tolist() == expected


def test_truncate_log_drops_rows_past_the_checkpoint(tmp_path):
    path = tmp_path / "log.parquet"
    truncate_log(path, "epoch", last=3)  # no log yet: nothing to do
    assert not path.exists()
    write_parquet(pd.DataFrame({"epoch": [0, 1, 2, 3], "loss": [4.0, 3.0, 2.0, 1.0]}), path)
    truncate_log(path, "epoch", last=1)
    assert pd.read_parquet(path)["epoch"].tolist() == [0, 1]
