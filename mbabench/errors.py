"""The one project error type: the CLI prints its message on one line and exits non-zero."""


class MbabenchError(Exception):
    """A user-facing error (bad input, missing file, corrupt data). The message is one line."""
