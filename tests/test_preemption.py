"""The graceful stop: asked to stop (Slurm's warning signal), the trainer checkpoints at the end of the
epoch in progress and exits; the same command then finishes the run with the epochs it had not done."""

import os
import signal
import time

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


def test_a_sweep_worker_takes_sigterm_as_a_stop_request_and_a_second_one_ends_it(tmp_path):
    """scancel, a Ray cancel or the sweep stopping its workers send SIGTERM: the worker checkpoints at the
    end of its epoch instead of losing every epoch since the last checkpoint. One SIGTERM delivered twice
    at once is one request; a second one later ends it at once; with nobody to follow up with SIGKILL
    (an orphan), it ends itself after the grace."""
    import subprocess
    import sys

    code = ("import sys, time\nfrom mbabench import preemption\n"
            "preemption.REPEAT_S, preemption.SIGTERM_GRACE_S = 0.5, float(sys.argv[2])\n"
            "preemption.listen(sigterm=True)\nprint('listening', flush=True)\n"
            "while not preemption.requested(): time.sleep(0.01)\n"
            "print('stop requested', flush=True)\n"
            "time.sleep(1.0) if sys.argv[1] == 'epoch ends' else time.sleep(600)\n")

    def worker(mode: str, grace: float) -> subprocess.Popen:
        proc = subprocess.Popen([sys.executable, "-c", code, mode, str(grace)], stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "listening"
        return proc

    proc = worker("epoch ends", 60)  # the same SIGTERM twice at once: still one request, the epoch ends
    proc.send_signal(signal.SIGTERM)
    proc.send_signal(signal.SIGTERM)
    assert proc.stdout.readline().strip() == "stop requested"
    assert proc.wait(timeout=30) == 0
    proc = worker("stuck", 60)
    proc.send_signal(signal.SIGTERM)
    assert proc.stdout.readline().strip() == "stop requested"
    time.sleep(0.7)
    proc.send_signal(signal.SIGTERM)  # asked again, later: ends now
    assert proc.wait(timeout=30) == -signal.SIGTERM
    proc = worker("stuck", 1.0)  # an orphan: nobody sends SIGKILL, so it does
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == -signal.SIGKILL
