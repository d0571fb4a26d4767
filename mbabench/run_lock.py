"""One trainer per run folder: `train` holds an exclusive lock on `RUN/.train.lock` while it trains.

Two trainers in one folder would append the same epochs to its logs and overwrite each other's
checkpoints. That happens when someone starts `mbabench train` by hand on a run a sweep is training,
or when a sweep on another node judges a live run dead (its heartbeat went stale during a storage
outage) and starts it again. The sweep's claims cannot see the first case and can be fooled in the
second; the lock sees both, and the second trainer stops before it has read or written anything.

The lock is an `flock`, which the kernel drops when its holder process dies in any way (SIGKILL, out
of memory), so a killed run is never left locked; on NFS the server holds it, for every host (until a
host that died comes back). A mount that locks within one node only (NFS `nolock`, Lustre
`localflock`) cannot be detected from here (docs/full-scale.md#interrupting-resuming-gpus).
"""

from __future__ import annotations

import errno
import fcntl
import os
import socket
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from mbabench.errors import RunBusy

TRAIN_LOCK = ".train.lock"


@contextmanager
def one_trainer(folder: Path | str) -> Iterator[None]:
    """Hold `folder`'s trainer lock for the block; `RunBusy` (exit 75) when another process holds it.
    The folders this call had to create are removed again if the block leaves nothing else in them."""
    folder = Path(folder)
    made = [p for p in (folder, *folder.parents) if not p.exists()]  # deepest first
    fd, locked = _lock(folder)
    path = folder / TRAIN_LOCK
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
        try:
            yield
        finally:
            if made and locked and [p.name for p in folder.iterdir()] == [TRAIN_LOCK]:
                path.unlink()  # still locked: a trainer that opens it now gets a new file, after this one
                for empty in made:
                    try:
                        empty.rmdir()
                    except OSError:  # another run's files arrived meanwhile
                        break
    finally:
        os.close(fd)


def _lock(folder: Path) -> tuple[int, bool]:
    """An fd of `folder`'s lock file, locked; (fd, False) where the file system has no locks (a warning
    says so). A lock on a file another holder unlinked meanwhile (its folder's clean-up) is retried on the new one."""
    path = folder / TRAIN_LOCK
    while True:
        folder.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except FileNotFoundError:  # the folder went between the mkdir and the open
            continue
        try:
            _flock_retrying(fd)
        except OSError as e:
            if e.errno in (errno.EAGAIN, errno.EACCES):
                holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "a process that did not say which"
                os.close(fd)
                raise RunBusy(f"{folder} is being trained by another process ({holder}); wait for it to end, or "
                              "stop it and re-run (the run resumes from its last checkpoint)") from None
            if e.errno in (errno.ENOLCK, errno.ENOSYS, errno.EOPNOTSUPP):  # a mount that refuses locks (Lustre without flock)
                print(f"warning: {folder}: this file system has no file locks ({os.strerror(e.errno)}), so a second "
                      "trainer of this run would not be stopped", file=sys.stderr, flush=True)
                return fd, False
            os.close(fd)
            raise
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd, True
        os.close(fd)  # locked a file that was unlinked after we opened it: lock the one there now


def _flock_retrying(fd: int, tries: int = 5, wait_s: float = 0.1) -> None:
    """flock, tried a few times: a sweep's `held` probe takes the lock for an instant, and a trainer that
    starts then must not take the probe for another trainer."""
    for attempt in range(tries):
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return
        except OSError as e:
            if e.errno not in (errno.EAGAIN, errno.EACCES) or attempt == tries - 1:
                raise
            time.sleep(wait_s)


def held(folder: Path | str) -> bool:
    """Does a live process train the run in `folder` (hold its lock)? The sweep asks before it judges a
    run whose heartbeat stopped dead: a storage stall delays heartbeats, not the lock. False where there
    is no lock file, or the file system has no locks."""
    try:
        fd = os.open(Path(folder) / TRAIN_LOCK, os.O_RDWR)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)  # shared: two probes never take each other for a trainer
    except OSError as e:
        return e.errno in (errno.EAGAIN, errno.EACCES)
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)
