"""`train --no-resume` discards a run's files only once the new run has proved it trains.

The files are set aside (renamed `.discarded.NAME` in the run folder) instead of deleted; the new run's
first checkpoint deletes them, and any failure before it puts them back: a setting that passes every
check and still cannot train (memory, a plug-in's bug), a Ctrl-C, a kill. A kill leaves them set
aside; the next `train` of the folder puts them back before it looks at the run.

Only the trainer calls these, under the run's lock (`mbabench.run_lock`).
"""

from __future__ import annotations

import os
from pathlib import Path

PREFIX = ".discarded."


def set_aside(folder: Path, names) -> None:
    """Move `names` (those that exist) out of the run's way, restorable until `complete`."""
    for name in names:
        if (folder / name).exists():
            os.replace(folder / name, folder / f"{PREFIX}{name}")


def complete(folder: Path) -> None:
    """The new run has checkpointed: the set-aside files go."""
    for path in folder.glob(f"{PREFIX}*"):
        path.unlink(missing_ok=True)


def restore(folder: Path, names) -> bool:
    """Put back what a discard that never completed set aside, replacing the new run's files of `names`
    (its logs so far); True when there was something to put back."""
    kept = {p.name[len(PREFIX):]: p for p in folder.glob(f"{PREFIX}*")}
    if not kept:
        return False
    for name in names:
        if name in kept:
            os.replace(kept[name], folder / name)
        else:
            (folder / name).unlink(missing_ok=True)
    return True
