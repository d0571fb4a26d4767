"""The graceful stop: asked to stop (Slurm's warning signal), the trainer checkpoints at the end of the
epoch in progress and exits; the same command then finishes the run with the epochs it had not done."""

import os
import signal

import pytest

import mbabench.train
from mbabench import constants as C
from mbabench import preemption, results
from mbabench.train import train_run

# Epoch 1 is neither evaluated nor a scheduled checkpoint: the stop must add one.
SLOW_CHECKPOINTS = {"training.num_epochs": "3", "training.checkpoint_every": "10", "eval.rollout_every": "2",
                    "eval.episodes": "1", "eval.max_steps": "8"}


def test_a_stop_request_checkpoints_the_epoch_in_progress_and_the_rerun_finishes(toy_demos, toy_env, tmp_path,
                                                                                 monkeypatch):
    real_append = results.append_train_log

    def ask_during_epoch_1(folder, rows):
        real_append(folder, rows)
        if rows[-1]["epoch"] == 1:
            monkeypatch.setattr(preemption, "_requested", True)

    monkeypatch.setattr(mbabench.train.results, "append_train_log", ask_during_epoch_1)
    with pytest.raises(preemption.StopRequested, match="before epoch 2"):
        train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path, demos=toy_demos,
                  overrides=SLOW_CHECKPOINTS, progress=False)
    folder = results.run_dir(tmp_path, "metaworld/drawer-open", "dp3", "smoke", 0)
    ckpt = mbabench.train.torch_load(folder / C.RUN_CHECKPOINT, map_location="cpu")
    assert ckpt["epoch"] == 2 and not results.is_done(folder)
    before = results.read_table(folder, C.RUN_TRAIN_LOG)
    monkeypatch.setattr(preemption, "_requested", False)
    monkeypatch.setattr(mbabench.train.results, "append_train_log", real_append)
    train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path, demos=toy_demos, overrides=SLOW_CHECKPOINTS,
              progress=False)
    assert results.is_done(folder)
    after = results.read_table(folder, C.RUN_TRAIN_LOG)
    assert list(after["epoch"]) == [0, 1, 2]
    # epochs 0-1 were not trained again: their rows (timings included) are the first sitting's
    assert after["epoch_time_s"].tolist()[:2] == before["epoch_time_s"].tolist()


def test_the_stop_signal_sets_the_request_instead_of_killing(monkeypatch):
    previous = signal.getsignal(preemption.STOP_SIGNAL)
    monkeypatch.setattr(preemption, "_requested", False)
    try:
        preemption.listen()
        os.kill(os.getpid(), preemption.STOP_SIGNAL)
        assert preemption.requested()
    finally:
        signal.signal(preemption.STOP_SIGNAL, previous)
