"""How far each run of a plan has got, read from the files the run already writes.

A study of dozens of 20-40 minute runs is run in sittings, so its user needs to see, without
starting anything: which runs are done, which are running and at which epoch, which were
interrupted (they resume from their last checkpoint) or failed, and how long the rest will take.
`sweep --dry-run` prints this; the time estimate (`plan.estimate`) counts only the epochs left.

Read-only: sweep_state.json (through `state.read_state`, which applies its truth order),
config.json (the run's epoch count), train_log.parquet (epochs trained) and evals.parquet.
`progress_tables` and `estimate_text` put it into words for the dry run.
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


def progress_tables(progress: list[RunProgress], out: Path | str) -> list:
    """The dry run's tables: per task the policies, seeds and counts of done / running / to-do runs, then each
    run started and not done (where it stands, what re-running does to it: what a user asks between sittings)."""
    from rich.table import Table

    todo = sum(p.status != "done" for p in progress)
    table = Table(title=f"{len(progress)} runs planned, {todo} to do, under {out}")
    demo_sets = any(p.key.demo_seed for p in progress)  # the column only when a run is on another demo set than 0
    for col in ("task", "policies", "seeds", *(("demo seeds",) if demo_sets else ()), "done", "running", "to do"):
        table.add_column(col)
    by_task: dict[str, list[RunProgress]] = {}
    for p in progress:
        by_task.setdefault(p.key.task, []).append(p)
    for task, rows in by_task.items():
        demo_col = (",".join(str(s) for s in sorted({p.key.demo_seed for p in rows})),) if demo_sets else ()
        table.add_row(task, ",".join(dict.fromkeys(p.key.policy for p in rows)),
                      ",".join(str(s) for s in dict.fromkeys(p.key.seed for p in rows)), *demo_col,
                      str(sum(p.status == "done" for p in rows)), str(sum(p.status == "running" for p in rows)),
                      str(sum(p.status != "done" for p in rows)))
    started = [p for p in progress if p.status in ("running", "interrupted", "failed")]
    if not started:
        return [table]
    runs = Table(title="started, not done")
    for col in ("run", "state", "epochs", "last evaluation"):
        runs.add_column(col)
    for p in started:
        state = {"running": f"running ({p.owner})", "interrupted": "interrupted: resumes from its checkpoint",
                 "failed": f"failed: {p.error}"}[p.status]
        epochs = f"{p.epochs_done}/{p.num_epochs}" if p.num_epochs else str(p.epochs_done)
        last = f"{p.last_eval[1]:.0%} at epoch {p.last_eval[0]}" if p.last_eval else "-"
        runs.add_row(str(p.key), state, epochs, last)
    return [table, runs]


def estimate_text(est, progress: list[RunProgress], workers: int | None) -> str:
    """The dry run's time estimate (`plan.Estimate`) in words; `workers` None: a cluster executor (ray, slurm)."""
    if est.wall_seconds is None:
        return f"time estimate: unknown ({est.basis}); run one task first to measure it"
    slots = f" on {workers} worker(s)" if workers else " (ray, slurm: divide by the runs the cluster holds at once)"
    # Other sweeps (another core, another machine on shared storage) may be running the plan's runs:
    # the time left at that many runs at a time is what their user asks for.
    in_flight = sum(p.status == "running" for p in progress)
    also = (f"; {est.wall_at(in_flight) / 3600:.2f} h at the {in_flight} runs in flight now"
            if in_flight > 1 and in_flight != workers else "")
    return (f"time estimate: {est.wall_seconds / 3600:.2f} h{slots}{also}, "
            f"{(est.seconds_per_run or 0) / 60:.1f} min per run ({est.basis})")
