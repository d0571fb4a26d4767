"""Killing a verb's process at a chosen moment, for the kill tests of the verbs that write long-lived files."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable


def kill_when(command: list[str], progress: Callable[[], int], reached: int | None, delay: float,
              what: str = "the command") -> None:
    """Start `command`, wait until `progress()` reaches `reached` (None: do not wait), then SIGKILL it
    `delay` s later."""
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while reached is not None and progress() < reached and proc.poll() is None:
        assert time.time() < deadline, f"{what} made no progress"
        time.sleep(0.05)
    time.sleep(delay)
    proc.kill()
    proc.wait()
