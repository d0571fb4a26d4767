"""The exit status a script can trust (docs/exit-codes.md): 0 done, 1 the work failed, 2 bad input, 75 busy (another
process holds the work: run the same command later), 130 interrupted.

`run` calls the Typer app and maps every outcome to one of them, with at most one line on stderr: a library error
(`MbabenchError`; `RunFailed` is a failure, not bad input, and `RunBusy` work another process is doing), a usage
error of click (as typer vendors it), a Ctrl-C (with what to do next: the verbs in `resumable` continue where they
stopped).

A Ctrl-C is answered by `CtrlC`: the first one unwinds the verb (closing its envs and trackers); if that unwind
hangs, or a second Ctrl-C comes, the process ends at once, still with 130. Nothing is lost by ending it: every
file is written atomically, so a run stopped mid-write resumes from its last checkpoint.
"""

from __future__ import annotations

import errno
import faulthandler
import os
import signal
import sys
import threading

import typer
from rich.console import Console

from mbabench.errors import MbabenchError, RunBusy, RunFailed

EXIT_DONE, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
EXIT_BUSY = 75
"""sysexits' EX_TEMPFAIL: nothing failed, but some of the work is held by another live process (a sweep, a trainer);
a wrapper loop sleeps and runs the same command again, where on 1 it would stop and read the logs."""
STOP_GRACE_S = 30.0
"""How long a Ctrl-C'd verb may take to unwind before it is ended (`CtrlC`); a sweep stopping its workers needs ~10 s."""
EXIT_EPILOG = ("Exit status: 0 done; 1 the work failed (sweep: a run failed); 2 bad input; 75 busy (another process "
               "holds a run: try again later); 130 interrupted (docs/exit-codes.md).")
err_console = Console(stderr=True)


def add_epilogs(*apps: typer.Typer) -> None:
    """Every verb's --help ends with the exit statuses (unless it states its own)."""
    for info in (c for a in apps for c in a.registered_commands):
        info.epilog = info.epilog or EXIT_EPILOG


def _resume_hint(argv: list[str], resumable) -> str:
    verb = next((a for a in argv if not a.startswith("-")), "")
    return ("run the same command again to continue from its last checkpoint" if verb in resumable
            else "nothing was finished; run the same command again")


def _interrupted(hint: str) -> None:
    """Ctrl-C: one line saying what to do next, and 130 (128 + SIGINT, as shells report it)."""
    err_console.print(f"[bold red]interrupted:[/] {hint}", highlight=False, soft_wrap=True)
    sys.exit(EXIT_INTERRUPTED)


class CtrlC:
    """The SIGINT handler of a verb: the first Ctrl-C raises KeyboardInterrupt, as Python's own handler does, and
    starts a watchdog; a second Ctrl-C, or an unwind still going after `grace_s`, ends the process with 130.

    Why a watchdog: an unwind can block where the verb cannot help it (a C library's cleanup, an import cut short),
    and a script waiting on the status would then wait forever. The watchdog writes every thread's stack first,
    so such a hang can be reported.
    """

    def __init__(self, hint: str, grace_s: float):
        self.hint, self.grace_s, self.seen = hint, grace_s, False

    def install(self):
        """Become the SIGINT handler, returning the one it replaces (None off the main thread, where Python
        allows no handler to be set and the caller's stays)."""
        if threading.current_thread() is not threading.main_thread():
            return None
        return signal.signal(signal.SIGINT, self._on_sigint)

    def _on_sigint(self, signum, frame) -> None:
        if self.seen:
            self._exit_now("a second Ctrl-C")
        self.seen = True
        watchdog = threading.Timer(self.grace_s, self._stuck)
        watchdog.daemon = True
        watchdog.start()
        raise KeyboardInterrupt

    def _stuck(self) -> None:
        os.write(2, f"interrupted: still stopping after {self.grace_s:.0f} s; where it was stuck:\n".encode())
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        self._exit_now(f"stopping took over {self.grace_s:.0f} s")

    def _exit_now(self, why: str) -> None:
        # os.write and os._exit, not print and sys.exit: this may run in the signal handler or the watchdog thread
        # while the main thread is blocked, and must not wait on anything.
        os.write(2, f"interrupted ({why}, stopped at once): {self.hint}\n".encode())
        os._exit(EXIT_INTERRUPTED)


def exit_code_of(error: MbabenchError) -> int:
    """The status of a library error: busy, failed, stopped on request (checkpointed: interrupted), or (any other)
    bad input."""
    from mbabench.preemption import StopRequested

    if isinstance(error, StopRequested):
        return EXIT_INTERRUPTED
    if isinstance(error, RunBusy):
        return EXIT_BUSY
    return EXIT_FAILED if isinstance(error, RunFailed) else EXIT_BAD_INPUT


def _error(message: str, code: int) -> None:
    from rich.markup import escape  # a message like "pip install 'mbabench[ray]'" must not be read as rich markup

    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    sys.exit(code)


def _usage_error(e) -> None:
    """A bad option or argument: one line pointing at the verb's --help instead of click's three-line usage block;
    a bare `mbabench` or `mbabench bench` has printed its help already."""
    if not e.format_message():
        sys.exit(EXIT_BAD_INPUT)
    names, ctx = [], getattr(e, "ctx", None)
    c = ctx
    while c is not None and c.parent is not None:  # the verb's path below the program, however it was run
        names.append(c.info_name)
        c = c.parent
    what = "verbs" if ctx is None or hasattr(ctx.command, "commands") else "options"
    _error(f"{e.format_message()} (`{' '.join(['mbabench', *reversed(names)])} --help` lists the {what})", EXIT_BAD_INPUT)


def run(app: typer.Typer, resumable=()) -> None:
    """Run `app` on sys.argv and exit with the status of its outcome (returning only when it is 0)."""
    ctrl_c = CtrlC(_resume_hint(sys.argv[1:], resumable), STOP_GRACE_S)
    previous = ctrl_c.install()
    try:
        _run(app, ctrl_c)
    finally:
        if previous is not None:  # in-process callers (tests, notebooks) get their own Ctrl-C back
            signal.signal(signal.SIGINT, previous)


def _run(app: typer.Typer, ctrl_c: CtrlC) -> None:
    try:
        # standalone_mode=False: errors reach the handlers below, and typer *returns* the exit code of a
        # `typer.Exit` (sweep's failed runs) and of a Ctrl-C inside a verb (130) instead of exiting.
        code = app(standalone_mode=False)
    except (typer.Abort, KeyboardInterrupt) as e:
        if isinstance(e.__cause__, EOFError) and not ctrl_c.seen:  # click makes any EOFError an Abort: a cut file
            _error(f"a file ended before its data did (empty or cut short): {e.__cause__ or 'EOFError'}", EXIT_BAD_INPUT)
        _interrupted(ctrl_c.hint)
    except Exception as e:
        if ctrl_c.seen:  # raised by the interrupt itself: an extension module whose import it cut short says ImportError
            _interrupted(ctrl_c.hint)
        if isinstance(e, MbabenchError):
            _error(str(e), exit_code_of(e))
        if isinstance(e, OSError) and e.errno == errno.ENAMETOOLONG:  # a path the user gave, wherever it is met
            _error(f"file name too long: {e.filename}", EXIT_BAD_INPUT)
        if isinstance(e, typer.Exit):
            code = e.exit_code
        elif hasattr(e, "format_message") and hasattr(e, "exit_code"):  # a usage error
            _usage_error(e)
        else:
            raise
    if code == EXIT_INTERRUPTED:
        _interrupted(ctrl_c.hint)
    if isinstance(code, int) and code != EXIT_DONE:
        sys.exit(code)
