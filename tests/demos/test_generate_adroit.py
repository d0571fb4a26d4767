"""Adroit end to end through the CLI: train a smoke VRL3 expert, generate one demo, read it for training."""

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from mbabench import constants as C
from mbabench.cli import app
from mbabench.demos.dataset import DemoDataset
from mbabench.demos.store import store_path
from mbabench.errors import MbabenchError

torch.set_num_threads(1)


def test_train_expert_then_generate_demos(tmp_path):
    runner = CliRunner()
    experts, data = tmp_path / "experts", tmp_path / "data"
    res = runner.invoke(app, ["train-expert", "--task", "adroit/pen", "--profile", "smoke", "--out", str(experts),
                              "--device", "cpu"], standalone_mode=False, catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert (experts / "adroit" / "pen" / "checkpoint.pt").is_file()
    res = runner.invoke(app, ["generate-demos", "--tasks", "adroit/pen", "--episodes", "1", "--no-filter",
                              "--expert", str(experts), "--out", str(data)], standalone_mode=False, catch_exceptions=False)
    assert res.exit_code == 0, res.output
    path = store_path(data, "adroit/pen")
    ds = DemoDataset(path, obs_keys=(C.POINT_CLOUD, C.AGENT_POS, C.IMAGE), with_object_motion=True)
    item = ds[0]
    assert item[C.POINT_CLOUD].shape == (2, 512, 3) and item[C.AGENT_POS].shape == (2, 24)
    assert item[C.IMAGE].shape == (2, 3, 84, 84) and item[C.ACTION].shape == (16, 24)
    assert item[C.OBJECT_MOTION].shape == (16, 9)
    arrays = ds.store.arrays
    assert len(arrays["action"]) <= 50  # pen: 50 policy steps (fewer if the pen drops)
    assert np.all(np.abs(arrays["action"]) <= 1)


def test_generate_with_vrl3_but_no_checkpoint_names_the_training_command(tmp_path, monkeypatch):
    from mbabench.demos.generate import generate
    from mbabench.tasks import get_task

    monkeypatch.chdir(tmp_path)  # no data/experts here
    with pytest.raises(MbabenchError, match="mbabench train-expert --task adroit/door"):
        generate([get_task("adroit/door")], episodes=1, out=tmp_path, expert="vrl3")


def test_without_a_vrl3_checkpoint_adroit_falls_back_to_its_scripted_expert(tmp_path):
    from mbabench.experts import default_kind
    from mbabench.tasks import get_task

    assert default_kind(get_task("adroit/door"), tmp_path / "none") == "adroit_scripted"
    assert default_kind(get_task("metaworld/reach"), tmp_path / "none") == "scripted"
