"""A stand-in for `mbabench.train.train_run` with the same signature and run-folder contract.

The sweep tests run it in real worker processes (Job.trainer = "fake_trainer:train_run") so that
crashes, hangs and kills happen on purpose and fast. Behaviour comes from `overrides`:
  epochs (3)       evaluations to log, one per "epoch", each followed by an atomic checkpoint
  sleep (0.0)      seconds per epoch (lets a test kill the sweep mid-run)
  fail_times (0)   the first N attempts raise RuntimeError (counted in <run>/fake_attempts)
  user_error ("")  raise MbabenchError(user_error) on every attempt
  busy_times (0)   the first N attempts raise RunBusy, as when a trainer started by hand holds the run
Every epoch actually trained is appended to <run>/fake_epochs, so a test can prove a resumed run
continued from its checkpoint instead of starting over; <run>/fake_env.json holds the worker's
CUDA_VISIBLE_DEVICES (null when unset) and its working directory.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from mbabench import preemption
from mbabench.errors import MbabenchError, RunBusy
from mbabench.io import write_json
from mbabench.results import RunResult, append_evals, is_done, run_dir, running_top_k, top_k_mean


def train_run(task, policy, seed, profile="smoke", out=Path("runs"), demos=Path("data"), overrides=None,
              resume=True, device="auto", progress=True, logger="none", demo_seed=0) -> Path:
    o = dict(overrides or {})
    folder = run_dir(out, task, policy, profile, seed, demo_seed)
    folder.mkdir(parents=True, exist_ok=True)
    if is_done(folder):
        return folder
    counter = folder / "fake_attempts"
    attempt = int(counter.read_text()) + 1 if counter.exists() else 1
    counter.write_text(str(attempt))
    write_json(folder / "fake_env.json", {"CUDA_VISIBLE_DEVICES": os.environ.get("CUDA_VISIBLE_DEVICES"), "cwd": os.getcwd()})
    if o.get("user_error"):
        raise MbabenchError(o["user_error"])
    if 0 < attempt <= int(o.get("busy_times", 0)):
        raise RunBusy(f"{folder} is being trained by another process (injected, attempt {attempt})")
    if attempt <= int(o.get("fail_times", 0)):
        raise RuntimeError(f"injected failure on attempt {attempt}")
    ckpt = folder / "checkpoint.json"
    start = json.loads(ckpt.read_text())["epoch"] + 1 if (resume and ckpt.exists()) else 0
    epochs = int(o.get("epochs", 3))
    rates = [0.1 * ((e * 7 + seed) % 10) for e in range(epochs)]
    for epoch in range(start, epochs):
        time.sleep(float(o.get("sleep", 0.0)))
        append_evals(folder, [dict(epoch=epoch, step=epoch * 10, success_rate=rates[epoch], n_episodes=20,
                                   mean_return=0.0, top5_so_far=running_top_k(rates[: epoch + 1])[-1],
                                   eval_time_s=0.0, protocol="fake", val_action_mse=float("nan"))])
        with open(folder / "fake_epochs", "a") as f:
            f.write(f"{epoch}\n")
        write_json(ckpt, {"epoch": epoch})
        if preemption.requested() and epoch + 1 < epochs:  # as mbabench.train: checkpointed, now stop
            raise preemption.StopRequested(preemption.stop_message(epoch + 1))
    best = max(range(epochs), key=lambda e: rates[e])
    RunResult(task, policy, profile, seed, top_k_mean(rates), rates[-1], rates[best], best, epochs, epochs,
              1.0, "test", 1, demo_seed=demo_seed).write(folder)
    return folder


TRAINER = "fake_trainer:train_run"  # Job.trainer for worker processes


def importable_in_workers(monkeypatch) -> None:
    """Let worker processes import this module (they inherit PYTHONPATH)."""
    import os

    here = str(Path(__file__).resolve().parent)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [here, os.environ.get("PYTHONPATH")])))
