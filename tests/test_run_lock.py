"""One trainer per run folder: a second `train` of a run another process is training stops at once
(exit 75, busy: one line naming the holder) and touches nothing; a holder killed with SIGKILL frees the run."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from cli_main import assert_one_line_error, run_main

from mbabench.errors import RunBusy
from mbabench.run_lock import TRAIN_LOCK, one_trainer

FAST = ["--set", "training.num_epochs=1", "--set", "eval.episodes=1", "--set", "eval.max_steps=8"]


def _holder(folder: Path) -> subprocess.Popen:
    """Another process that holds `folder`'s trainer lock until it is killed."""
    code = ("import sys, time; from mbabench.run_lock import one_trainer\n"
            "with one_trainer(sys.argv[1]):\n    print('held', flush=True); time.sleep(600)")
    proc = subprocess.Popen([sys.executable, "-c", code, str(folder)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def _files(folder: Path) -> dict[str, str]:
    """The run's files (the lock's own says who holds it)."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.rglob("*")
            if p.is_file() and p.name != TRAIN_LOCK}


def test_a_second_train_of_a_run_being_trained_stops_and_changes_nothing(tmp_path, toy_demos, toy_env, monkeypatch,
                                                                         capsys):
    args = ["train", "--task", "metaworld/drawer-open", "--policy", "dp3", "--profile", "smoke", "--out",
            str(tmp_path / "runs"), "--demos", str(toy_demos), *FAST]
    assert run_main(monkeypatch, capsys, *args)[0] == 0
    folder = next((tmp_path / "runs").rglob("result.json")).parent
    before = _files(folder)
    holder = _holder(folder)
    try:
        for extra in ([], ["--no-resume", "--overwrite"]):  # resuming, and discarding the finished run
            code, err = run_main(monkeypatch, capsys, *args, *extra)
            assert_one_line_error(code, err, f"is being trained by another process (pid {holder.pid} on", status=75)
            assert _files(folder) == before
    finally:
        holder.kill()
        holder.wait()
    code, err = run_main(monkeypatch, capsys, *args, "--no-resume", "--overwrite")  # SIGKILL freed the lock
    assert code == 0, err
    assert holder.returncode == -signal.SIGKILL


def test_the_lock_is_one_process_at_a_time_and_a_folder_it_made_for_nothing_goes(tmp_path):
    folder = tmp_path / "runs" / "metaworld" / "new"
    with pytest.raises(RuntimeError):
        with one_trainer(folder):
            raise RuntimeError("refused before anything was written")
    assert not (tmp_path / "runs").exists()
    with one_trainer(folder):
        (folder / "config.json").write_text("{}")
    assert sorted(p.name for p in folder.iterdir()) == [TRAIN_LOCK, "config.json"]  # kept once the run wrote
    holder = _holder(folder)
    try:
        with pytest.raises(RunBusy, match=f"pid {holder.pid}"):
            with one_trainer(folder):
                pass
    finally:
        holder.kill()
        holder.wait()


def test_a_trainer_removes_the_temp_files_a_killed_one_left_and_nothing_else(tmp_path, toy_demos, toy_env):
    from mbabench.train import train_run

    def train():
        return train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path / "runs", demos=toy_demos,
                         overrides={"training.num_epochs": "1", "eval.episodes": "1", "eval.max_steps": "8"},
                         progress=False)

    folder = train()
    cut = [folder / ".checkpoint.pt.k3j9x1.tmp", folder / ".evals.parquet.a8f2q0.parquet.tmp"]
    kept = [folder / ".notes.txt.z1.tmp", folder / "my.checkpoint.pt.tmp", folder / "videos" / ".eval_episode00.mp4.q.tmp"]
    for path in cut + kept:
        path.parent.mkdir(exist_ok=True)
        path.write_bytes(b"half a file")
    assert train() == folder  # done already: it only looks, and cleans up
    assert [p.exists() for p in cut + kept] == [False, False, True, True, True]


def test_a_file_system_without_locks_trains_with_a_warning(tmp_path, monkeypatch, capsys):
    import errno
    import fcntl

    def no_locks(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_locks)
    with one_trainer(tmp_path / "run"):
        (tmp_path / "run" / "config.json").write_text("{}")
    assert "has no file locks" in capsys.readouterr().err


def test_a_sweep_never_takes_over_a_run_whose_trainer_holds_the_lock(tmp_path):
    """A heartbeat that stopped (a storage stall, another host's clock) does not make a run stale while a
    process still holds its trainer lock; once that process is gone, it does."""
    import dataclasses

    from mbabench.sweep import state as S
    from mbabench.sweep.state import RunState, write_state

    folder = tmp_path / "run"
    folder.mkdir()
    long_ago = 1.0  # a heartbeat from 1970: dead by every clock
    write_state(folder, dataclasses.replace(RunState(), status="running", pid=4242, host="another-node",
                                            started_at=long_ago, heartbeat=long_ago))
    os.utime(folder / S.STATE_FILE, (long_ago, long_ago))  # and by the storage's clock, written long ago
    assert S.read_state(folder).stale  # no lock held: stale, as before
    holder = _holder(folder)
    try:
        state = S.read_state(folder)
        assert state.status == "running" and not state.stale
    finally:
        holder.kill()
        holder.wait()
    assert S.read_state(folder).stale
