"""A graceful stop on request: checkpoint at the end of the epoch in progress, then exit.

Slurm warns a job before it pre-empts it or its time limit ends (submitit asks for SIGUSR2 a set
time ahead, `--signal`). A sweep worker installs `listen()`; the trainer calls `requested()` after
each epoch and, when the signal has come, writes its checkpoint and raises `StopRequested`. The
checkpoint falls on an epoch boundary like every other one, so the resumed run is the run that was
never stopped (mbabench.train). Without the signal nothing changes.
"""

from __future__ import annotations

import signal

from mbabench.errors import MbabenchError

STOP_SIGNAL = signal.SIGUSR2
_requested = False


class StopRequested(MbabenchError):
    """The run checkpointed and stopped because it was asked to (pre-emption, time limit)."""


def _on_signal(signum, frame) -> None:  # noqa: ARG001 - signal handler signature
    global _requested
    _requested = True


def listen() -> None:
    """From now on STOP_SIGNAL asks this process to stop at the next checkpoint (instead of killing it)."""
    signal.signal(STOP_SIGNAL, _on_signal)


def requested() -> bool:
    return _requested


def stop_message(next_epoch: int) -> str:
    return (f"stopped on request (pre-emption or time limit) after checkpointing before epoch {next_epoch}; "
            "it resumes from there when its job is requeued or the sweep is run again")
