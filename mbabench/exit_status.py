"""The exit status a script can trust (docs/exit-codes.md): 0 done, 1 the work failed, 2 bad input, 130 interrupted.

`run` calls the Typer app and maps every outcome to one of them, with at most one line on stderr: a library error
(`MbabenchError`; `RunFailed` is a failure, not bad input), a usage error of click (as typer vendors it), a Ctrl-C
(with what to do next: the verbs in `resumable` continue where they stopped).
"""

from __future__ import annotations

import sys

import typer
from rich.console import Console

from mbabench.errors import MbabenchError, RunFailed

EXIT_DONE, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
EXIT_EPILOG = ("Exit status: 0 done; 1 the work failed (sweep: a run failed or is held by another sweep); "
               "2 bad input; 130 interrupted (docs/exit-codes.md).")
err_console = Console(stderr=True)


def add_epilogs(*apps: typer.Typer) -> None:
    """Every verb's --help ends with the exit statuses (unless it states its own)."""
    for info in (c for a in apps for c in a.registered_commands):
        info.epilog = info.epilog or EXIT_EPILOG


def _interrupted(argv: list[str], resumable) -> None:
    """Ctrl-C: one line saying what to do next, and 130 (128 + SIGINT, as shells report it)."""
    verb = next((a for a in argv if not a.startswith("-")), "")
    hint = ("run the same command again to continue from its last checkpoint" if verb in resumable
            else "nothing was finished; run the same command again")
    err_console.print(f"[bold red]interrupted:[/] {hint}", highlight=False, soft_wrap=True)
    sys.exit(EXIT_INTERRUPTED)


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
    try:
        # standalone_mode=False: errors reach the handlers below, and typer *returns* the exit code of a
        # `typer.Exit` (sweep's failed runs) and of a Ctrl-C inside a verb (130) instead of exiting.
        code = app(standalone_mode=False)
    except MbabenchError as e:
        _error(str(e), EXIT_FAILED if isinstance(e, RunFailed) else EXIT_BAD_INPUT)
    except typer.Exit as e:
        code = e.exit_code
    except (typer.Abort, KeyboardInterrupt):
        _interrupted(sys.argv[1:], resumable)
    except Exception as e:
        if hasattr(e, "format_message") and hasattr(e, "exit_code"):  # a usage error
            _usage_error(e)
        raise
    if code == EXIT_INTERRUPTED:
        _interrupted(sys.argv[1:], resumable)
    if isinstance(code, int) and code != EXIT_DONE:
        sys.exit(code)
