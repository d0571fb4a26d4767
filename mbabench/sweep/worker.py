"""One sweep run in its own process: `python -m mbabench.sweep '<json job>'` (mbabench/sweep/__main__.py).

The worker calls the trainer with `resume=True`, so a run interrupted at any point continues from
its last checkpoint; a finished run returns at once. Exit codes, as the CLI's (`exit_status.exit_code_of`):
0 done, 2 `MbabenchError` (one line on stderr, `error: ...`), 1 a run that failed (`RunFailed`, one line
too) and anything else (a traceback on stderr), 75 a run another process trains (`RunBusy`), 130 a run
that checkpointed and stopped on request (SIGTERM, Slurm's warning: `preemption.StopRequested`). The
executor records the outcome.

The worker calls `mbabench.train.train_run`. Only the sweep's own tests set the job's `trainer`
("module:function", `train_run`'s signature) to substitute a small fake trainer that can be made
to crash or hang on purpose (tests/sweep/fake_trainer.py).
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import sys
import traceback
from pathlib import Path
from typing import Any, Callable

from mbabench import preemption
from mbabench.errors import MbabenchError
from mbabench.exit_status import EXIT_DONE, EXIT_FAILED, exit_code_of

@dataclasses.dataclass(frozen=True)
class Job:
    """Everything a worker needs to run one plan entry (JSON-serialisable: it crosses processes and hosts)."""

    task: str
    policy: str
    seed: int
    profile: str
    out: str
    demos: str
    device: str = "auto"
    overrides: dict[str, Any] | None = None
    trainer: str | None = None  # tests only: "module:function" instead of mbabench.train.train_run
    logger: str = "none"  # experiment tracker of the run (mbabench.tracking)
    demo_seed: int = 0  # the demo set the run trains on

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "Job":
        """The job a sweep driver wrote; anything else (a hand-typed or truncated argument) is a one-line error."""
        try:
            fields = json.loads(text)
            if not isinstance(fields, dict):
                raise TypeError(f"a JSON {type(fields).__name__}, not an object")
            return cls(**fields)
        except (ValueError, TypeError) as e:
            known = ", ".join(f.name for f in dataclasses.fields(cls))
            raise MbabenchError(f"not a sweep job ({e}); a job is a JSON object with the fields {known}, written "
                                f"by `mbabench sweep`") from None


def load_trainer(spec: str) -> Callable[..., Path]:
    module, _, name = spec.partition(":")
    try:
        return getattr(importlib.import_module(module), name or "train_run")
    except (ImportError, AttributeError) as e:
        raise MbabenchError(f"cannot load trainer {spec!r} ({type(e).__name__}: {e})") from None


def run_job(job: Job) -> Path:
    """Run (or resume) the job's training run in this process; returns the run folder."""
    if job.trainer is None:
        from mbabench.train import train_run as train
    else:
        train = load_trainer(job.trainer)
    return train(task=job.task, policy=job.policy, seed=job.seed, profile=job.profile, out=Path(job.out),
                 demos=Path(job.demos), overrides=job.overrides, resume=True, device=job.device, progress=False,
                 logger=job.logger, demo_seed=job.demo_seed)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    preemption.listen(sigterm=True)  # Slurm's warning, or any SIGTERM: checkpoint the run, then stop (mbabench.preemption)
    try:
        if len(argv) != 1:
            raise MbabenchError("usage: python -m mbabench.sweep '<job as JSON>' (started by `mbabench sweep`)")
        job = Job.from_json(argv[0])
        folder = run_job(job)
    except MbabenchError as e:
        print(f"error: {e}", file=sys.stderr, flush=True)
        return exit_code_of(e)  # as the CLI: busy, failed, stopped on request or bad input
    except Exception:
        traceback.print_exc()
        sys.stderr.flush()
        return EXIT_FAILED
    print(f"done: {folder}", flush=True)
    return EXIT_DONE
