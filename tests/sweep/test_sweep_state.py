"""The on-disk run state and its resume rules (result.json wins; dead owners are stale)."""

import dataclasses
import os
import subprocess
import sys
import time

import pytest

from mbabench.results import RunResult
from mbabench.sweep import state as S


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _finish(folder):
    RunResult("metaworld/reach", "dp3", "smoke", 0, .5, .5, .5, 0, 1, 1, 1.0, "t", 1).write(folder)


def test_lifecycle_and_truth_order(tmp_path):
    assert S.read_state(tmp_path).status == "pending"
    S.mark_running(tmp_path, os.getpid())
    st = S.read_state(tmp_path)
    assert (st.status, st.attempts, st.host) == ("running", 1, S.hostname())
    st = S.mark_finished(tmp_path, "RuntimeError: boom")
    assert (st.status, st.error) == ("failed", "RuntimeError: boom")
    S.mark_running(tmp_path, os.getpid())
    _finish(tmp_path)
    assert S.read_state(tmp_path).status == "done"  # result.json wins even while the state says running
    assert S.mark_finished(tmp_path, None).status == "done"
    (tmp_path / "result.json").unlink()
    assert S.read_state(tmp_path).status == "pending"  # a deleted result is run again


def test_only_the_attempt_that_owns_a_run_records_its_end_or_its_heartbeat(tmp_path):
    """Sweep A is slow to notice its worker's end; sweep B has judged the worker dead and taken the run
    over. A's late report and heartbeat must leave B's claim alone (they used to overwrite it: B's
    trainer then ran unclaimed, and a third sweep started another beside it)."""
    a = S.mark_running(tmp_path, _dead_pid())
    b = S.mark_running(tmp_path, os.getpid())  # B's claim, made under the lock after A's worker died
    st = S.mark_finished(tmp_path, "RuntimeError: boom", a)
    assert (st.status, st.pid) == ("running", os.getpid())  # B's run, untouched
    before = S.read_state(tmp_path).heartbeat
    time.sleep(0.01)
    S.heartbeat(tmp_path, a)
    assert S.read_state(tmp_path).heartbeat == before
    S.heartbeat(tmp_path, b)
    assert S.read_state(tmp_path).heartbeat > before
    st = S.mark_finished(tmp_path, "RuntimeError: boom", b)
    assert (st.status, st.error, st.pid) == ("failed", "RuntimeError: boom", None)


def test_running_state_of_a_dead_process_is_stale(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    S.mark_running(tmp_path, proc.pid)
    st = S.read_state(tmp_path)
    assert (st.status, st.stale, st.attempts) == ("pending", True, 1)
    assert S.mark_running(tmp_path, os.getpid()).attempts == 2  # the resumed attempt is counted


def _age(folder, seconds):
    stamp = time.time() - seconds
    os.utime(folder / S.STATE_FILE, (stamp, stamp))


def test_a_claim_by_a_reused_pid_is_stale(tmp_path):
    """Once the owner's pid belongs to some other process, the run is resumable at once."""
    st = S.mark_running(tmp_path, os.getpid())
    assert S.read_state(tmp_path).status == "running" and st.boot_id and st.pid_start is not None and st.pid_ns
    S.write_state(tmp_path, dataclasses.replace(st, pid_start=st.pid_start - 1))  # same pid, another process
    assert S.read_state(tmp_path).stale
    S.write_state(tmp_path, st)
    assert S.read_state(tmp_path).status == "running"


@pytest.mark.parametrize("elsewhere", [{"boot_id": "a-previous-boot"}, {"pid_ns": "pid:[4026530000]"}])
def test_our_hostname_with_another_boot_or_pid_namespace_is_another_machine(tmp_path, elsewhere):
    """A claim from before a reboot, from a cloned node with our hostname, or from a container on this
    host: its pid means nothing here, so it is judged like another host's, by its heartbeat's age."""
    st = S.mark_running(tmp_path, _dead_pid())  # a pid that is free here
    S.write_state(tmp_path, dataclasses.replace(st, **elsewhere))
    assert S.read_state(tmp_path).status == "running"  # it wrote a moment ago: alive
    _age(tmp_path, 2 * S.STALE_AFTER_S)
    assert S.read_state(tmp_path).stale


def test_other_hosts_are_judged_by_how_long_ago_they_wrote_the_state(tmp_path):
    st = S.RunState(status="running", attempts=1, pid=1, host="another-node", heartbeat=time.time())
    S.write_state(tmp_path, st)
    assert S.read_state(tmp_path).status == "running"
    _age(tmp_path, 2 * S.STALE_AFTER_S)  # the owner stopped writing four minutes ago
    assert S.read_state(tmp_path).stale


def test_a_skewed_clock_on_the_owners_host_neither_kills_nor_keeps_its_run(tmp_path):
    """The age comes from the storage's clock, not from the heartbeat the owner stamps with its own."""
    behind = S.RunState(status="running", attempts=1, pid=1, host="node-b", heartbeat=time.time() - 600)
    S.write_state(tmp_path, behind)  # node-b's clock is 10 minutes slow, but it has just written
    assert S.read_state(tmp_path).status == "running"
    ahead = dataclasses.replace(behind, heartbeat=time.time() + 600)  # a fast clock, last written 4 min ago
    S.write_state(tmp_path, ahead)
    _age(tmp_path, 2 * S.STALE_AFTER_S)
    assert S.read_state(tmp_path).stale


def test_a_read_only_results_folder_falls_back_to_the_owners_heartbeat(tmp_path, monkeypatch):
    monkeypatch.setattr(S, "storage_age", lambda path: None)  # the probe cannot be touched
    S.write_state(tmp_path, S.RunState(status="running", attempts=1, pid=1, host="node-b", heartbeat=time.time()))
    assert S.read_state(tmp_path).status == "running"
    S.write_state(tmp_path, S.RunState(status="running", attempts=1, pid=1, host="node-b",
                                       heartbeat=time.time() - 2 * S.STALE_AFTER_S))
    assert S.read_state(tmp_path).stale


def test_last_error_line_finds_the_exception(tmp_path):
    log = tmp_path / "worker.log"
    log.write_text("=== attempt 1 ===\nTraceback (most recent call last):\n  File x\nValueError: bad shape\n")
    assert S.last_error_line(log) == "ValueError: bad shape"
    # the trainer's note under the traceback names the run, not the error; an error class without "Error" in its name
    log.write_text("Traceback (most recent call last):\n  File x\nShapeMismatch: 512 points, expected 1024\n"
                   "mbabench: training runs/metaworld/reach/mine/cpu/seed0 failed (policy mine: plug-in m:P from m 1.0); "
                   "no checkpoint was written yet\n")
    assert S.last_error_line(log) == "ShapeMismatch: 512 points, expected 1024"
    log.write_text("epoch 1\nerror: demos missing for metaworld/reach\n")
    assert S.last_error_line(log) == "error: demos missing for metaworld/reach"
    assert S.last_error_line(tmp_path / "absent.log") == ""
    assert S.attempt_error(-9, log) == "worker killed by SIGKILL"
    assert S.attempt_error(2, log) == "error: demos missing for metaworld/reach"
    assert S.attempt_error(0, log) is None


def test_a_filesystem_without_file_locks_is_a_one_line_error(tmp_path, monkeypatch):
    """Sweeps sharing a results folder rely on flock; where it fails (NFS `nolock`, Lustre `noflock`) say so."""
    import errno
    import fcntl

    import pytest

    from mbabench.errors import MbabenchError

    def no_locks(f, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_locks)
    with pytest.raises(MbabenchError, match="file locks do not work under .* .No locks available.") as e:
        with S.claim_lock(tmp_path):
            pass
    assert len(str(e.value).splitlines()) == 1


def test_a_dead_attempt_is_done_alive_or_failed(tmp_path, monkeypatch):
    """What a Ray or Slurm driver records for a task or job that died without reporting."""
    folder = tmp_path / "run"
    S.mark_running(folder, 4242, host="node17", token="t1")  # from another host, heart-beating now
    assert S.dead_attempt_outcome(folder, "t1", "node lost") == "alive"
    monkeypatch.setattr(S, "STALE_AFTER_S", 0.0)  # its heartbeat has stopped
    assert S.dead_attempt_outcome(folder, "t1", "node lost") == "failed"
    assert (S.read_state(folder).status, S.read_state(folder).error) == ("failed", "node lost")
    S.mark_running(folder, 4242, host="node17", token="t2")
    RunResult("metaworld/reach", "dp3", "smoke", 0, 0.5, 0.5, 0.5, 0, 1, 1, 1.0, "test", 1).write(folder)
    assert S.dead_attempt_outcome(folder, "t2", "node lost") == "done"  # it finished before the task was lost
