"""A Ctrl-C always ends a verb with 130 and the line saying what to do next, however the unwind goes: an
exception the interrupt itself caused (an import cut short), a cleanup that blocks, a second Ctrl-C.

Each case runs a toy verb under `exit_status.run` in its own process, with a 1 s grace instead of 30 s."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

TOY_VERB = """
import sys, time, typer
from mbabench import exit_status

exit_status.STOP_GRACE_S = 1.0
app = typer.Typer()

@app.command()
def work(unwind: str):
    try:
        print("started", flush=True)
        time.sleep(60)
    except KeyboardInterrupt:
        print("unwinding", flush=True)
        if unwind == "import-error":
            raise ImportError("initialization failed")  # what a C extension's import says when the interrupt cuts it
        if unwind == "blocks":
            time.sleep(60)
        raise

@app.command()
def other():  # a second verb, so that `work` is named on the command line as a real verb is
    pass

exit_status.run(app, resumable=("work",))
"""
HINT = "run the same command again to continue from its last checkpoint"


def _start(unwind: str) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", TOY_VERB, "work", unwind], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "started"
    return proc


def _finish(proc: subprocess.Popen, within_s: float) -> tuple[str, float]:
    t0 = time.monotonic()
    try:
        _, err = proc.communicate(timeout=within_s)
    finally:
        proc.kill()
    return err, time.monotonic() - t0


@pytest.mark.parametrize("unwind", ["clean", "import-error"])
def test_an_interrupt_is_130_and_one_line_whatever_the_unwind_raises(unwind):
    proc = _start(unwind)
    proc.send_signal(signal.SIGINT)
    err, _ = _finish(proc, within_s=20)
    assert proc.returncode == 130, err
    assert err.strip().splitlines() == [f"interrupted: {HINT}"]


def test_an_unwind_that_blocks_is_ended_after_the_grace_with_130_and_the_stack():
    proc = _start("blocks")
    proc.send_signal(signal.SIGINT)
    assert proc.stdout.readline().strip() == "unwinding"
    err, took = _finish(proc, within_s=20)
    assert proc.returncode == 130, err
    assert "still stopping after 1 s" in err and "time.sleep(60)" not in err  # the stack names the line, not its text
    blocked_at = TOY_VERB.splitlines().index("            time.sleep(60)") + 1  # the cleanup's sleep
    assert f'File "<string>", line {blocked_at} in work' in err, err
    assert err.strip().endswith(HINT)
    assert took < 15


def test_a_second_ctrl_c_ends_a_blocked_unwind_at_once():
    proc = _start("blocks")
    proc.send_signal(signal.SIGINT)
    assert proc.stdout.readline().strip() == "unwinding"
    proc.send_signal(signal.SIGINT)
    err, _ = _finish(proc, within_s=20)
    assert proc.returncode == 130, err
    assert err.strip().splitlines() == [f"interrupted (a second Ctrl-C, stopped at once): {HINT}"]
    assert "still stopping" not in err  # it did not wait for the grace
