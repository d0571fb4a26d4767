"""A graceful stop on request: checkpoint at the end of the epoch in progress, then exit.

Slurm warns a job before it pre-empts it or its time limit ends (submitit asks for SIGUSR2 a set
time ahead, `--signal`). A sweep worker installs `listen()`; the trainer calls `requested()` after
each epoch and, when the signal has come, writes its checkpoint and raises `StopRequested`. The
checkpoint falls on an epoch boundary like every other one, so the resumed run is the run that was
never stopped (mbabench.train). Without the signal nothing changes.

A sweep worker treats SIGTERM the same way: it is how everything else stops a job (`scancel`, a Slurm
pre-emption without the warning, a Ray cancel, the sweep's own Ctrl-C, the parent-death signal when the
sweep is killed), and without this each one lost every epoch since the last scheduled checkpoint (up
to 200 in the paper profile). Whoever sends it still kills the process if it does not end in time
(Slurm's KillWait, the sweep's 10 s), and a second SIGTERM ends it at once.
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
    if signum == signal.SIGTERM and _requested:  # asked twice: end now, as SIGTERM would have
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.raise_signal(signal.SIGTERM)
    _requested = True


def listen(sigterm: bool = False) -> None:
    """From now on STOP_SIGNAL (and SIGTERM with `sigterm`) asks this process to stop at the next
    checkpoint instead of killing it."""
    signal.signal(STOP_SIGNAL, _on_signal)
    if sigterm:
        signal.signal(signal.SIGTERM, _on_signal)


def requested() -> bool:
    return _requested


def stop_message(next_epoch: int) -> str:
    return (f"stopped on request (pre-emption or time limit) after checkpointing before epoch {next_epoch}; "
            "it resumes from there when its job is requeued or the sweep is run again")
