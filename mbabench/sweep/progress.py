"""How far each run of a plan has got, read from the files the run already writes.

A study of dozens of 20-40 minute runs is run in sittings, so its user needs to see, without
starting anything: which runs are done, which are running and at which epoch, which were
interrupted (they resume from their last checkpoint) or failed, and how long the rest will take.
`sweep --dry-run` prints this; the time estimate (`plan.estimate`) counts only the epochs left.

Read-only: sweep_state.json (through `state.read_state`, which applies its truth order),
config.json (the run's epoch count), train_log.parquet (epochs trained) and evals.parquet.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.io import read_json
from mbabench.results import RunKey, read_table
from mbabench.sweep.state import read_state


@dataclasses.dataclass(frozen=True)
class RunProgress:
    key: RunKey
    status: str  # done, running, interrupted (its owner died: it resumes from its checkpoint), failed or pending
    epochs_done: int = 0  # epochs in train_log.parquet
    num_epochs: int | None = None  # from config.json (None before the run first started)
    last_eval: tuple[int, float] | None = None  # (epoch, success rate) of its latest evaluation
    owner: str = ""  # "pid@host" while running
    error: str = ""  # the last failure, one line

    @property
    def fraction_done(self) -> float:
        """Share of the run's epochs already trained (1 when done): what the estimate leaves out."""
        if self.status == "done":
            return 1.0
        if not self.num_epochs:
            return 0.0
        return min(1.0, self.epochs_done / self.num_epochs)


def _num_epochs(folder: Path) -> int | None:
    path = folder / C.RUN_CONFIG
    if not path.exists():
        return None
    try:
        return int(read_json(path)["profile"]["training"]["num_epochs"])
    except (KeyError, TypeError, ValueError):
        raise MbabenchError(f"{path}: no profile.training.num_epochs") from None


def run_progress(key: RunKey, out: Path | str) -> RunProgress:
    folder = key.folder(out)
    state = read_state(folder)
    if state.status == "done":
        return RunProgress(key, "done")
    status = "interrupted" if state.stale else state.status
    if not folder.is_dir():
        return RunProgress(key, status)
    log = read_table(folder, C.RUN_TRAIN_LOG)
    evals = read_table(folder, C.RUN_EVALS)
    last = None
    if len(evals):
        row = evals.iloc[-1]
        last = (int(row["epoch"]), float(row["success_rate"]))
    owner = f"{state.pid}@{state.host}" if status == "running" and state.pid is not None else ""
    return RunProgress(key, status, epochs_done=int(log["epoch"].max()) + 1 if len(log) else 0,
                       num_epochs=_num_epochs(folder), last_eval=last, owner=owner, error=state.error)


def plan_progress(runs, out: Path | str) -> list[RunProgress]:
    """`run_progress` of every run, in the plan's order."""
    return [run_progress(k, out) for k in runs]
