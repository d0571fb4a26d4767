"""Experiment trackers: the tensorboard event file holds the Parquet logs' scalars and the videos."""

import numpy as np
import pytest

from mbabench.errors import MbabenchError
from mbabench.tracking import make_tracker


def _events(folder):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(folder / "tensorboard"), size_guidance={"scalars": 0, "images": 0})
    acc.Reload()
    return acc


def test_tensorboard_event_file_has_the_scalars_and_the_video(tmp_path):
    pytest.importorskip("tensorboard")
    from mbabench.video import write_mp4

    video = write_mp4([np.full((32, 32, 3), 20 * k, np.uint8) for k in range(6)], tmp_path / "v.mp4")
    with make_tracker("tensorboard", tmp_path) as t:
        t.log_scalars("train", {"epoch": 0, "loss": 0.5, "loss_object": float("nan")}, step=10)
        t.log_scalars("train", {"epoch": 1, "loss": 0.25, "loss_object": float("nan")}, step=20)
        t.log_scalars("eval", {"success_rate": 0.7, "protocol": "mbabench"}, step=20)
        t.log_video("eval/video_0", video, step=20)
    acc = _events(tmp_path)
    assert [(s.step, s.value) for s in acc.Scalars("train/loss")] == [(10, 0.5), (20, 0.25)]
    assert [s.value for s in acc.Scalars("eval/success_rate")] == [pytest.approx(0.7)]
    assert "train/loss_object" not in acc.Tags()["scalars"]  # NaNs (no object head) are not logged
    assert acc.Tags()["images"] == ["eval/video_0"]
    assert acc.Images("eval/video_0")[0].encoded_image_string[:6] == b"GIF89a"


def test_unknown_logger_is_a_one_line_error(tmp_path):
    with pytest.raises(MbabenchError, match="unknown logger 'mlflow'"):
        make_tracker("mlflow", tmp_path)
    quiet = tmp_path / "quiet"
    quiet.mkdir()
    make_tracker("none", quiet).log_scalars("train", {"loss": 1.0}, 0)  # the no-op logger
    assert list(quiet.iterdir()) == []  # writes nothing into the run folder


def test_wandb_runs_offline_without_an_account(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    for var in ("WANDB_API_KEY", "WANDB_MODE", "WANDB_BASE_URL"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("NETRC", str(tmp_path / "no-netrc"))
    monkeypatch.setenv("WANDB_CONFIG_DIR", str(tmp_path / "wandb-config"))
    with make_tracker("wandb", tmp_path, "metaworld/drawer-open/dp3/cpu/seed0", {"lr": 1e-4}) as t:
        assert t.run.settings.mode == "offline"
        t.log_scalars("train", {"loss": 0.5}, step=1)
    runs = list((tmp_path / "wandb").glob("offline-run-*/run-*.wandb"))
    assert len(runs) == 1 and runs[0].stat().st_size > 0
