"""Training with videos and a tracker: the tensorboard event file mirrors the Parquet logs."""

import pandas as pd
import pytest

from mbabench import constants as C
from mbabench import results
from mbabench.errors import MbabenchError
from mbabench.train import train_run

FAST = {"training.num_epochs": "3", "eval.rollout_every": "2", "eval.episodes": "2", "eval.max_steps": "8",
        "eval.video_episodes": "1", "eval.video_size": "32"}


def test_tensorboard_mirrors_the_parquet_logs_and_gets_the_videos(toy_demos, toy_env, tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    folder = train_run("metaworld/drawer-open", "dp3_mba", 0, "smoke", out=tmp_path, demos=toy_demos, overrides=FAST,
                       progress=False, logger="tensorboard")
    log, evals = results.read_table(folder, C.RUN_TRAIN_LOG), results.read_table(folder, C.RUN_EVALS)
    acc = EventAccumulator(str(folder / "tensorboard"), size_guidance={"scalars": 0, "images": 0})
    acc.Reload()
    assert [(s.step, s.value) for s in acc.Scalars("train/loss")] == [(int(r.step), pytest.approx(r.loss)) for r in log.itertuples()]
    assert [s.step for s in acc.Scalars("eval/success_rate")] == evals["step"].tolist()
    assert [s.value for s in acc.Scalars("eval/motion_translation_error")] == pytest.approx(evals["motion_translation_error"].tolist())
    assert {"train/loss_object", "eval/val_action_mse", "eval/top5_so_far"} <= set(acc.Tags()["scalars"])
    assert len(acc.Images("eval/video_0")) == 2  # one per evaluation
    # the motion columns and log, and one video per evaluation
    assert evals["motion_translation_error"].notna().all() and (evals["motion_rotation_error_deg"] >= 0).all()
    motion = pd.read_parquet(folder / C.RUN_MOTION)
    assert set(motion["epoch"]) == {0, 2} and set(motion["episode"]) == {0, 1}
    assert sorted(p.name for p in (folder / C.RUN_VIDEOS).iterdir()) == ["epoch0000_episode00.mp4", "epoch0002_episode00.mp4"]


def test_base_policies_have_no_motion_and_a_bad_logger_fails_early(toy_demos, toy_env, tmp_path):
    with pytest.raises(MbabenchError, match="unknown logger"):
        train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path, demos=toy_demos, overrides=FAST,
                  progress=False, logger="mlflow")
    folder = train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path, demos=toy_demos,
                       overrides={**FAST, "eval.video_episodes": "0"}, progress=False)
    evals = results.read_table(folder, C.RUN_EVALS)
    assert evals["motion_translation_error"].isna().all()
    assert not (folder / C.RUN_MOTION).exists() and not (folder / C.RUN_VIDEOS).exists()
