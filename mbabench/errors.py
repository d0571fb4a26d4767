"""The project's error types: the CLI prints the message on one line and exits non-zero (docs/exit-codes.md)."""


class MbabenchError(Exception):
    """A user-facing error (bad input, missing file, corrupt data): exit status 2. The message is one line."""


class RunFailed(MbabenchError):
    """Valid work that started and then failed (a training loss that turned non-finite): exit status 1, so a
    script can tell a run that broke from a command it should not have given."""


class RunBusy(RunFailed):
    """Valid work that another process is doing right now (a run another trainer holds): exit status 75, as for
    a sweep with a run held by another live sweep; re-running later resumes or finds it done."""
