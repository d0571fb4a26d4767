"""A graceful stop on request: checkpoint at the end of the epoch in progress, then exit.

Slurm warns a job before it pre-empts it or its time limit ends (submitit asks for SIGUSR2 a set
time ahead, `--signal`). A sweep worker installs `listen()`; the trainer calls `requested()` after
each epoch and, when the signal has come, writes its checkpoint and raises `StopRequested`. The
checkpoint falls on an epoch boundary like every other one, so the resumed run is the run that was
never stopped (mbabench.train). Without the signal nothing changes.

A sweep worker treats SIGTERM the same way: it is how everything else stops a job (`scancel`, a Slurm
pre-emption without the warning, a Ray cancel, the sweep stopping its workers, the parent-death signal
when the sweep is killed), and without this each one lost every epoch since the last scheduled
checkpoint (up to 200 in the paper profile). Whoever sends it usually kills the process if it does not
end in time (Slurm's KillWait, the sweep's 10 s); for the one who does not (the parent-death signal of
a sweep that is gone) the process kills itself `SIGTERM_GRACE_S` after the first SIGTERM. A second
SIGTERM at least `REPEAT_S` after the first ends it at once (a scheduler may deliver one SIGTERM twice
within milliseconds: that is not a second request).
"""

from __future__ import annotations

import os
import signal
import threading
import time

from mbabench.errors import MbabenchError

STOP_SIGNAL = signal.SIGUSR2
SIGTERM_GRACE_S = 120.0
REPEAT_S = 5.0
_requested = False
_first_sigterm: float | None = None


class StopRequested(MbabenchError):
    """The run checkpointed and stopped because it was asked to (pre-emption, time limit, SIGTERM)."""


def _end_now() -> None:
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    os.kill(os.getpid(), signal.SIGTERM)


def _kill_after_grace() -> None:  # a thread: no signal handlers here, so the sender's usual follow-up
    os.kill(os.getpid(), signal.SIGKILL)


def _on_signal(signum, frame) -> None:  # noqa: ARG001 - signal handler signature
    global _requested, _first_sigterm
    if signum == signal.SIGTERM:
        now = time.monotonic()
        if _first_sigterm is None:
            _first_sigterm = now
            watchdog = threading.Timer(SIGTERM_GRACE_S, _kill_after_grace)  # nobody may follow up with SIGKILL
            watchdog.daemon = True
            watchdog.start()
        elif now - _first_sigterm >= REPEAT_S:  # asked again: end now, as SIGTERM would have
            _end_now()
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
    return (f"stopped on request (pre-emption, time limit or SIGTERM) after checkpointing before epoch {next_epoch}; "
            "it resumes from there when its job is requeued or the sweep is run again")
