"""`train --no-resume` discards a run's files only once the new run has proved it trains.

The files are set aside in `RUN/.discarded/` instead of deleted; the new run's first checkpoint deletes
them, and a new run that stops before it (a setting that passes every check and still cannot train, a
Ctrl-C, a kill) gets them put back. Every step is one rename that decides it, so a kill at any moment
leaves a state `recover` finishes, never a mix of the two runs:

  .discarding/  set aside, not yet committed: nothing new was written; everything moves back
  .discarded/   committed (with MANIFEST, the names it holds); the new run has not checkpointed
                unless `checkpoint.pt` is back in the run folder, in which case it completes
  .restoring/   putting back: the new run's files go, then the old ones move back
  .discarded.gone/  completed: deleted

Only the trainer calls these, under the run's lock (`mbabench.run_lock`).
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

from mbabench import constants as C
from mbabench.io import read_json, write_json

DISCARDING, DISCARDED, RESTORING, GONE = ".discarding", ".discarded", ".restoring", ".discarded.gone"
MANIFEST = "MANIFEST.json"


def set_aside(folder: Path, names) -> None:
    """Move `names` (files or folders, those that exist) out of the run's way, restorable until `complete`."""
    staging = folder / DISCARDING
    staging.mkdir()
    moved = []
    for name in names:
        if (folder / name).exists():
            os.replace(folder / name, staging / name)
            moved.append(name)
    write_json(staging / MANIFEST, {"names": moved})
    os.replace(staging, folder / DISCARDED)


def complete(folder: Path) -> None:
    """The new run has checkpointed: what was set aside goes."""
    if (folder / DISCARDED).exists():
        _remove_gone(folder)  # an earlier one that could not all go (a file held open on NFS) must not block this
        os.replace(folder / DISCARDED, folder / GONE)
    _remove_gone(folder)


def _remove_gone(folder: Path) -> None:
    gone = folder / GONE
    shutil.rmtree(gone, ignore_errors=True)
    if gone.exists():  # still there: out of the way under a name of its own, for later
        os.replace(gone, folder / f"{GONE}.{os.getpid()}.{time.monotonic_ns()}")


def recover(folder: Path, names) -> bool:
    """Finish whatever a stopped discard left (see the module docstring); True when the old run was put
    back, replacing the new run's `names`."""
    if (folder / DISCARDING).exists():  # stopped while setting aside: nothing new exists yet
        _move_back(folder / DISCARDING, folder)
        return True
    if (folder / GONE).exists():  # a completed discard whose deletion was stopped: only the deletion is left
        _remove_gone(folder)
    if (folder / DISCARDED).exists():
        if (folder / C.RUN_CHECKPOINT).exists():  # the new run checkpointed, then stopped before `complete`
            complete(folder)
            return False
        os.replace(folder / DISCARDED, folder / RESTORING)
    if not (folder / RESTORING).exists():
        return False
    if not (folder / RESTORING / MANIFEST).exists():  # stopped after the last file moved back
        shutil.rmtree(folder / RESTORING)
        return True
    kept = set(read_json(folder / RESTORING / MANIFEST)["names"])
    for name in names:
        if name not in kept:  # the new run's own file; an old one of that name is in the manifest
            path = folder / name
            shutil.rmtree(path) if path.is_dir() else path.unlink(missing_ok=True)
    _move_back(folder / RESTORING, folder)
    return True


def _move_back(staging: Path, folder: Path) -> None:
    for path in staging.iterdir():
        if path.name != MANIFEST:
            target = folder / path.name
            if target.is_dir():
                shutil.rmtree(target)
            os.replace(path, target)
    (staging / MANIFEST).unlink(missing_ok=True)
    staging.rmdir()
