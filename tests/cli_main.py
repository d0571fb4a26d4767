"""`mbabench.cli.main` in this process, as a shell would run it: its exit status and its stderr."""

from __future__ import annotations

import sys


def run_main(monkeypatch, capsys, *args: str) -> tuple[int, str]:
    """(exit status, stderr) of `mbabench ARGS`; main() returns when the status is 0."""
    from mbabench import cli

    monkeypatch.setattr(sys, "argv", ["mbabench", *map(str, args)])
    capsys.readouterr()
    try:
        cli.main()
        code = 0
    except SystemExit as stop:
        code = stop.code if isinstance(stop.code, int) else 0 if stop.code is None else 1
    return code, capsys.readouterr().err


def assert_one_line_error(code: int, err: str, expected: str, status: int = 2) -> None:
    """Refused as the exit-status contract says: that status, no traceback, one line naming the problem."""
    assert code == status, err
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]  # simulators may warn on stderr too
    assert len(lines) == 1 and expected in lines[0], err
