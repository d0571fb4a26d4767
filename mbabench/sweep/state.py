"""Per-run sweep state on disk: pending / running / done / failed, attempts, error, owner.

The state lives in the run's own folder (`sweep_state.json`, written atomically), so it travels with
the results and a cluster of machines sharing one results folder sees the same picture.

Truth order, which makes a kill -9 at any moment harmless:
  1. `result.json` exists            -> done (the trainer writes it last and atomically), whatever the state file says;
  2. state "running" and its owner is alive -> running (another sweep or worker has it: leave it alone);
  3. state "running" and its owner is gone, and no process holds the run's trainer lock
     (`mbabench.run_lock`)       -> stale: resumable, counted as an interrupted attempt;
  4. otherwise the recorded status (pending, or failed with its error text).
Owner liveness: on the same machine (hostname, boot and pid namespace all ours) the pid is checked,
with its start time (a new process that got the same pid does not keep a dead claim alive);
otherwise (Ray, another node, a container, a claim from before a reboot) the owner's heartbeat must
be younger than `STALE_AFTER_S`. That age is read off the storage's own clock (the state file's
mtime against a file created now beside it), so hosts whose clocks disagree still agree on it where
the storage stamps files itself (NFS, local disks); only a folder we cannot write to falls back to
comparing the owner's clock with ours.

Only the attempt that owns a run writes its end or its heartbeat (under the claim lock, checked
against the attempt `mark_running` returned): a sweep that was slow to notice its worker's end
never overwrites the claim of a sweep that has since taken the run over.
"""

from __future__ import annotations

import dataclasses
import fcntl
import os
import socket
import time
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.io import read_json, write_json
from mbabench.results import is_done
from mbabench.run_lock import held

STATE_FILE = "sweep_state.json"
LOCK_FILE = ".sweep.lock"  # flock held while an executor checks and claims a run
CLOCK_PROBE = ".sweep.clock."  # prefix of the file storage_age creates and removes
WORKER_LOG = "worker.log"  # the run's stdout/stderr when a sweep runs it
STATUSES = ("pending", "running", "done", "failed")
HEARTBEAT_S = 15.0
STALE_AFTER_S = 120.0


@dataclasses.dataclass
class RunState:
    status: str = "pending"
    attempts: int = 0  # attempts started (an interrupted one counts)
    error: str = ""  # last failure, one line
    pid: int | None = None
    host: str = ""
    started_at: float | None = None
    heartbeat: float | None = None
    finished_at: float | None = None
    boot_id: str = ""  # the owner host's boot (Linux), with pid_start: the pid is still that process
    pid_start: int | None = None
    token: str = ""  # which attempt owns it (the Ray driver's id of the task it submitted): see release()
    pid_ns: str = ""  # the owner's pid namespace: a container on this host is another machine for its pid
    stale: bool = False  # derived on load: was "running" but its owner is gone (not stored)

    def same_attempt(self, other: "RunState") -> bool:
        """Is `other` the record of the attempt this one is? (the owner, started at the same instant)"""
        return (self.host, self.pid, self.started_at, self.token) == (other.host, other.pid, other.started_at, other.token)


def hostname() -> str:
    return socket.gethostname()


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # exists, owned by someone else
    # A zombie (exited, not yet reaped by its parent) is gone for our purposes.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return True


def _boot_id() -> str:
    try:
        with open("/proc/sys/kernel/random/boot_id") as f:
            return f.read().strip()
    except OSError:
        return ""  # not Linux: the pid check alone


def _pid_ns() -> str:
    try:
        return os.readlink("/proc/self/ns/pid")
    except OSError:
        return ""


def _same_machine(state: RunState) -> bool:
    """Does the owner's pid mean something here? Same hostname, and the same boot and pid namespace
    where the owner recorded them (hostnames repeat across cloned nodes and host-network containers)."""
    return (state.pid is not None and state.host == hostname() and (not state.boot_id or state.boot_id == _boot_id())
            and (not state.pid_ns or state.pid_ns == _pid_ns()))


def _pid_start(pid: int) -> int | None:
    """The process's start time (clock ticks after boot, /proc/<pid>/stat field 22); None if unknown."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None


def storage_age(path: Path) -> float | None:
    """Seconds since `path` was last written, by the storage's clock: a file created now beside it
    against its mtime (NFS stamps both with the server's clock, whichever host wrote). A fresh file
    each time (not O_EXCL, whose NFS create parks a verifier in the times), so any user who may write
    the folder can read the clock. None when the folder is read-only or `path` is gone."""
    probe = path.parent / f"{CLOCK_PROBE}{uuid.uuid4().hex}"
    try:
        with open(probe, "w") as f:
            now = os.fstat(f.fileno()).st_mtime
        return now - path.stat().st_mtime
    except OSError:
        return None
    finally:
        try:
            probe.unlink()
        except OSError:
            pass


def owner_alive(state: RunState, now: float | None = None, age: float | None = None) -> bool:
    """Is the attempt `state` records still running? `age`: seconds since its owner last wrote the
    state (storage_age); without it, our clock against the heartbeat the owner stamped with its own."""
    if _same_machine(state):
        if state.pid_start is not None and _pid_start(state.pid) not in (None, state.pid_start):
            return False  # the pid now belongs to another process
        return _pid_alive(state.pid)
    if age is not None:
        return age < STALE_AFTER_S
    now = time.time() if now is None else now
    return state.heartbeat is not None and now - state.heartbeat < STALE_AFTER_S


def _recorded(folder: Path) -> RunState | None:
    """The state file as written (no truth order applied), None when there is none."""
    path = folder / STATE_FILE
    if not path.exists():
        return None
    raw = read_json(path)
    fields = {f.name for f in dataclasses.fields(RunState)} - {"stale"}
    state = RunState(**{k: v for k, v in raw.items() if k in fields})
    if state.status not in STATUSES:
        raise MbabenchError(f"{path}: unknown status {state.status!r}")
    return state


def read_state(folder: Path | str) -> RunState:
    """The run's current state, with the truth order of the module docstring applied."""
    folder = Path(folder)
    path = folder / STATE_FILE
    state = _recorded(folder) or RunState()
    if is_done(folder):
        state.status = "done"
    elif state.status == "running" and not owner_alive(state, age=None if _same_machine(state) else storage_age(path)) \
            and not held(folder):  # a trainer still holds the run's lock: its heartbeat is late, it is not dead
        state.status, state.stale = "pending", True
    elif state.status == "done":
        # A state file says done but result.json is gone (deleted by hand): run it again.
        state.status = "pending"
    return state


def reconcile(folder: Path | str) -> RunState:
    """Rewrite a state file that the folder contradicts, so that what a user reads matches it.

    A sweep killed after its worker wrote result.json but before recording it leaves "running"
    forever; a result.json deleted by hand leaves "done". `read_state` already derives the truth;
    this writes it back (every sweep calls it on each of its runs before starting any).
    """
    folder = Path(folder)
    path = folder / STATE_FILE
    state = read_state(folder)
    if not path.exists():
        return state
    recorded = _recorded(folder).status
    if state.status == "done" and recorded != "done":
        finished = (folder / C.RUN_RESULT).stat().st_mtime
        state = dataclasses.replace(state, error="", pid=None, finished_at=state.finished_at or finished)
        write_state(folder, state)
    elif state.status == "pending" and recorded == "done":
        write_state(folder, dataclasses.replace(state, finished_at=None))
    return state


def write_state(folder: Path | str, state: RunState) -> None:
    raw = dataclasses.asdict(state)
    raw.pop("stale")
    write_json(Path(folder) / STATE_FILE, raw)


@contextmanager
def claim_lock(folder: Path | str) -> Iterator[None]:
    """Serialise "is anyone running this? then it is mine" between sweeps sharing a results folder."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / LOCK_FILE, "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX)
        except OSError as e:  # a mount that refuses locks (Lustre `noflock`): sweeps cannot share this folder
            raise MbabenchError(f"file locks do not work under {folder} ({e.strerror or e}): put the results "
                                "folder on storage with working flock (docs/full-scale.md#on-a-ray-cluster)") from None
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def mark_running(folder: Path | str, pid: int, host: str | None = None, token: str = "") -> RunState:
    """Record a new attempt owned by `pid` on `host` (call just after the worker starts)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    state = read_state(folder)
    now = time.time()
    state = dataclasses.replace(state, status="running", attempts=state.attempts + 1, pid=pid,
                                host=host or hostname(), started_at=now, heartbeat=now, finished_at=None, token=token,
                                boot_id=_boot_id() if host is None else "", pid_start=_pid_start(pid) if host is None else None,
                                pid_ns=_pid_ns() if host is None else "", stale=False)
    write_state(folder, state)
    return state


def heartbeat(folder: Path | str, attempt: RunState) -> None:
    """Refresh the heartbeat of `attempt` (what mark_running returned), while it still owns the run."""
    folder = Path(folder)
    with claim_lock(folder):
        recorded = _recorded(folder)
        if recorded is not None and recorded.status == "running" and recorded.same_attempt(attempt):
            write_state(folder, dataclasses.replace(recorded, heartbeat=time.time()))


def _finish(folder: Path, error: str | None) -> RunState:
    state = read_state(folder)
    done = (folder / C.RUN_RESULT).exists()
    state = dataclasses.replace(state, status="done" if done else "failed",
                                error="" if done else (error or "the run ended without writing result.json"),
                                finished_at=time.time(), pid=None, stale=False)
    write_state(folder, state)
    return state


def mark_finished(folder: Path | str, error: str | None, attempt: RunState | None = None) -> RunState:
    """Record the end of `attempt` (what mark_running returned; None: whatever attempt is recorded):
    done when result.json exists, else failed with `error`. When another attempt owns the run by now
    (a sweep took it over from one it judged dead), nothing is written and its state comes back."""
    folder = Path(folder)
    with claim_lock(folder):
        recorded = _recorded(folder)
        if attempt is not None and recorded is not None and recorded.status == "running" \
                and not recorded.same_attempt(attempt):
            return read_state(folder)
        return _finish(folder, error)


def release(folder: Path | str, token: str, error: str) -> str:
    """Record the end of the attempt `token`, whose Ray task died without recording it, once its
    trainer is gone too. -> "released"; "alive" while that attempt still owns the run and its owner
    looks alive (a node cut off from Ray but not from the storage keeps training: look again once a
    live one would have heart-beaten); "not ours" when another attempt owns the run, or none does.
    A late report thus never overwrites another sweep's live run, nor frees a run still training."""
    folder = Path(folder)
    with claim_lock(folder):
        recorded = _recorded(folder)
        if recorded is None or recorded.status != "running" or recorded.token != token:
            return "not ours"
        if read_state(folder).status == "running":
            return "alive"
        _finish(folder, error)
        return "released"


def dead_attempt_outcome(folder: Path | str, token: str, error: str) -> str:
    """What a driver records for attempt `token`, whose task or job died without reporting: "done" when its run
    finished all the same (result.json written, the task lost after it), "alive" while its trainer still
    heart-beats (a node cut off from the scheduler, not from the storage: look again later), else "failed"
    (the attempt's claim released with `error`)."""
    if read_state(folder).status == "done":
        return "done"
    return "alive" if release(folder, token, error) == "alive" else "failed"


def attempt_error(returncode: int, log: Path | str) -> str | None:
    """What went wrong in an attempt, in one line (None when it succeeded)."""
    if returncode == 0:
        return None
    if returncode < 0:  # killed by a signal: the OOM killer, a scheduler, a user
        import signal

        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = f"signal {-returncode}"
        return f"worker killed by {name}"
    return last_error_line(log) or f"worker exited with code {returncode}"


def last_error_line(log: Path | str, limit: int = 300) -> str:
    """The last meaningful line of a worker log: the exception or `error:` message."""
    try:
        lines = [ln.strip() for ln in Path(log).read_text(errors="replace").splitlines() if ln.strip()]
    except FileNotFoundError:
        return ""
    lines = [ln for ln in lines if not ln.startswith(C.FAILURE_NOTE)]  # the trainer's note under a traceback names the run
    for ln in reversed(lines):
        if ln.startswith("error:") or "Error" in ln.split(":")[0] or "Exception" in ln.split(":")[0]:
            return ln[:limit]
    return lines[-1][:limit] if lines else ""
