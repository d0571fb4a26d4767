"""The local executor: up to K worker processes on this machine, retries, a live progress view.

Each run executes in its own process (`python -m mbabench.sweep <job>`), so a crash, an OOM kill or a
CUDA error takes down one run, never the sweep. Workers die with the sweep (Linux parent-death
signal): a killed sweep leaves "running" states whose owner is gone, which the next invocation of
the same command resumes from their checkpoints (mbabench.sweep.state).
"""

from __future__ import annotations

import collections
import ctypes
import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from rich.console import Console, Group
from rich.live import Live
from rich.markup import escape
from rich.table import Table
from rich.text import Text

from mbabench.exit_status import EXIT_BUSY
from mbabench.results import RunKey
from mbabench.run_lock import held
from mbabench.sweep import state as S
from mbabench.sweep.plan import Plan
from mbabench.sweep.worker import Job

PACKAGE_ROOT = Path(__file__).resolve().parents[2]


@dataclasses.dataclass
class SweepOutcome:
    done: list[RunKey] = dataclasses.field(default_factory=list)  # done at the end (including already done)
    ran: list[RunKey] = dataclasses.field(default_factory=list)  # completed by this invocation
    failed: dict[RunKey, str] = dataclasses.field(default_factory=dict)  # out of attempts: last error
    busy: list[RunKey] = dataclasses.field(default_factory=list)  # owned by another live sweep

    @property
    def ok(self) -> bool:
        return not self.failed and not self.busy


def say(console: Console, line: str) -> None:
    """One of a sweep's status lines (done, retry, failed, busy), never wrapped: in a log file (nohup,
    an sbatch log) it is read with grep, its worker log's path included."""
    console.print(line, highlight=False, soft_wrap=True)


class Lingering:
    """The runs of a Ray or Slurm driver whose task or job died while their trainer still heart-beats (a node cut
    off from the scheduler, not from the storage): retrying at once would start a second trainer in the run's
    folder, so each is looked at again once a live trainer would have heart-beaten."""

    def __init__(self, console: Console):
        self.console, self._entries = console, []  # (when to look again, key, token, error, message if still alive)

    def __bool__(self) -> bool:
        return bool(self._entries)

    def add(self, key: RunKey, token: str, error: str, still_alive: str) -> None:
        wait = S.STALE_AFTER_S + S.HEARTBEAT_S
        self._entries.append((time.monotonic() + wait, key, token, error, still_alive))
        say(self.console, f"[yellow]wait[/]    {key}: {escape(error)}; its trainer still heart-beats, looking again in {wait:.0f} s")

    def due_in(self) -> float | None:
        """Seconds until the next look (None: nothing to look at)."""
        return max(0.0, min(e[0] for e in self._entries) - time.monotonic()) if self._entries else None

    def recheck(self, plan: Plan, record) -> None:
        """`record(key, status, error)` each run whose wait is over: finished, failed (its claim released), or still
        heart-beating, then left to that trainer as another's ("running")."""
        for entry in [e for e in self._entries if e[0] <= time.monotonic()]:
            self._entries.remove(entry)
            _, key, token, error, still_alive = entry
            status = S.dead_attempt_outcome(plan.folder(key), token, error)
            record(key, *{"alive": ("running", still_alive), "done": ("done", "")}.get(status, (status, error)))


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Ask Linux to SIGTERM this worker when the sweep process dies (even by kill -9)."""
    try:
        PR_SET_PDEATHSIG = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass  # not Linux: orphaned workers finish their run; the next sweep waits for them (pid check)


def worker_env(cuda_visible: str | None = None) -> dict[str, str]:
    """A worker's environment: ours, importing this copy of mbabench; `cuda_visible` its GPUs ("" none).

    `python -m` would put the working directory first on sys.path, so a worker started where another copy
    of mbabench lies (a second checkout, an older tree) would import that one instead of the driver's code."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(PACKAGE_ROOT), env.get("PYTHONPATH")]))
    env["PYTHONSAFEPATH"] = "1"
    if cuda_visible is not None:
        env["CUDA_VISIBLE_DEVICES"] = cuda_visible
    return env


def start_worker(job: Job | str, log, env: dict[str, str]) -> subprocess.Popen:
    """`python -m mbabench.sweep JOB`, its output appended to the open `log`; it dies with this process (Linux)."""
    job_json = job if isinstance(job, str) else job.to_json()
    return subprocess.Popen([sys.executable, "-m", "mbabench.sweep", job_json], stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, env=env,
                            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)


def job_for(key: RunKey, plan: Plan, demos: Path, device: str, overrides: dict | None, trainer: str | None,
            logger: str = "none") -> Job:
    """The worker's job, its folders absolute: a Ray worker starts wherever `ray start` ran on its node,
    not in the driver's working directory (`--out results` would land elsewhere on every node). Symlinks
    are kept: `/shared` may be a link or an automount that resolves to another path on the login node."""
    return Job(task=key.task, policy=key.policy, seed=key.seed, profile=key.profile, out=str(Path(plan.out).absolute()),
               demos=str(Path(demos).absolute()), device=device, overrides=overrides, trainer=trainer, logger=logger,
               demo_seed=key.demo_seed)


def usable_cores() -> int:
    """Cores this process may run on (its affinity mask: a cgroup or `taskset` limit), not the machine's."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def gpu_ids() -> list[str]:
    """The GPUs this sweep may hand out, named as its children must name them: the entries of its own
    CUDA_VISIBLE_DEVICES (indices, UUIDs or MIG ids: a scheduler's allocation is kept), else 0..n-1."""
    n = _gpu_count()
    visible = os.environ.get("CUDA_VISIBLE_DEVICES")
    if visible is None:
        return [str(i) for i in range(n)]
    return [v.strip() for v in visible.split(",") if v.strip()][:n]  # CUDA stops at the first bad entry


def _gpu_count() -> int:
    """Visible CUDA devices, without importing torch (slow) when there is obviously none."""
    if os.environ.get("CUDA_VISIBLE_DEVICES", None) == "":
        return 0
    try:
        import torch

        return torch.cuda.device_count()
    except Exception:
        return 0


class _Running:
    def __init__(self, key: RunKey, proc: subprocess.Popen, log: Path, started: float, attempt: S.RunState):
        self.key, self.proc, self.log, self.started = key, proc, log, started
        self.attempt = attempt  # the claim mark_running wrote: only it may record this attempt's end


class LocalExecutor:
    """Run a plan with at most `workers` concurrent runs; each run gets 1 + `retries` attempts per invocation."""

    def __init__(self, plan: Plan, *, demos: Path, workers: int = 1, retries: int = 1, device: str = "auto",
                 overrides: dict | None = None, trainer: str | None = None, console: Console | None = None,
                 poll_s: float = 0.5, logger: str = "none", wait_for_others: bool = True):
        self.plan, self.demos, self.workers, self.retries = plan, Path(demos), max(1, workers), max(0, retries)
        self.device, self.overrides, self.trainer, self.logger = device, overrides, trainer, logger
        self.console = console or Console()
        self.poll_s = poll_s
        # Runs another live sweep owns: watch them until done (and take over one whose owner dies), or,
        # with False, leave them as `busy` once this sweep has nothing else to run (a study's next grid).
        self.wait_for_others = wait_for_others
        self.gpus = gpu_ids() if device in ("auto", "cuda") else []
        if device.startswith("cuda:") and self.workers > 1:
            self.console.print(f"[yellow]all {self.workers} workers train on {device} (--device cuda gives each its "
                               "own GPU)[/]", highlight=False)
        if len(self.gpus) > 0 and self.workers > len(self.gpus):
            self.console.print(f"[yellow]{self.workers} workers share {len(self.gpus)} GPU(s): some runs will share "
                               "a GPU (memory!)[/]", highlight=False)
        self.outcome = SweepOutcome()
        self._attempts: collections.Counter[RunKey] = collections.Counter()
        self._running: dict[RunKey, _Running] = {}
        self._durations: list[float] = []
        self._last_beat = 0.0
        self._free_slots = list(range(self.workers))
        self._slot_of: dict[RunKey, int] = {}
        self._queue: collections.deque[RunKey] = collections.deque()  # to start (in plan order)
        self._waiting: list[RunKey] = []  # owned by another live sweep or a trainer started by hand: watched until it lets go

    # ---------------------------------------------------------------- process management
    def _spawn(self, key: RunKey, slot: int) -> _Running | None:
        folder = self.plan.folder(key)
        with S.claim_lock(folder):
            st = S.read_state(folder)
            if st.status in ("done", "running") or held(folder):  # held: trained by a process no claim names
                return None
            log = folder / S.WORKER_LOG
            env = worker_env(self.gpus[slot % len(self.gpus)] if self.gpus else None)  # one GPU per concurrent run
            # K workers share the cores: without a cap each torch would start one thread per core and
            # they would thrash (Ray applies the same rule to its tasks). A user's own setting wins.
            env.setdefault("OMP_NUM_THREADS", str(max(1, usable_cores() // self.workers)))
            job = job_for(key, self.plan, self.demos, self.device, self.overrides, self.trainer, self.logger)
            with open(log, "a") as f:
                f.write(f"=== attempt {st.attempts + 1} on {S.hostname()} at {time.strftime('%Y-%m-%d %H:%M:%S')}"
                        f"{' (resuming an interrupted attempt)' if st.stale else ''} ===\n")
                f.flush()
                proc = start_worker(job, f, env)
            attempt = S.mark_running(folder, proc.pid)
        return _Running(key, proc, log, time.time(), attempt)

    def _reap(self, run: _Running, rc: int) -> None:
        folder = self.plan.folder(run.key)
        st = S.mark_finished(folder, S.attempt_error(rc, run.log), run.attempt)
        label = str(run.key)
        if st.status == "running" or (rc == EXIT_BUSY and st.status != "done"):
            # judged dead before we noticed its end, so another sweep runs it now; or the worker found a trainer
            # started by hand holding it: not a failed attempt, the run is watched until it is let go
            self._attempts[run.key] -= 1
            self._waiting.append(run.key)
            say(self.console, f"[yellow]busy[/]    {label}: " + ("taken over by another sweep" if st.status == "running"
                                                              else "trained by another process"))
        elif st.status == "done":
            self._durations.append(time.time() - run.started)
            self.outcome.ran.append(run.key)
            say(self.console, f"[green]done[/]    {label} ({time.time() - run.started:.0f} s)")
        elif self._attempts[run.key] <= self.retries:
            say(self.console, f"[yellow]retry[/]   {label}: {escape(st.error)}")
            self._queue.append(run.key)
        else:
            self.outcome.failed[run.key] = st.error
            say(self.console, f"[red]failed[/]  {label}: {escape(st.error)} (log: {run.log})")

    # ---------------------------------------------------------------- view
    def _eta(self) -> str:
        left = len(self._queue) + len(self._running) + len(self._waiting)
        if not left:
            return "0 s"
        if not self._durations:
            return "after the first run finishes"
        mean = sum(self._durations) / len(self._durations)
        seconds = mean * left / min(self.workers, left)
        return time.strftime("%H:%M:%S", time.gmtime(seconds)) if seconds < 86400 else f"{seconds / 86400:.1f} days"

    def _view(self) -> Group:
        total = len(self.plan)
        done = len(self.outcome.done) + len(self.outcome.ran)
        head = Text.from_markup(
            f"[bold]{done}/{total} done[/] · [cyan]{len(self._running)} running[/] · "
            f"[red]{len(self.outcome.failed)} failed[/] · {len(self._queue)} queued"
            f"{f' · {len(self._waiting)} trained elsewhere' if self._waiting else ''} · ETA {self._eta()}")
        table = Table(box=None, show_header=bool(self._running), pad_edge=False)
        table.add_column("running")
        table.add_column("attempt", justify="right")
        table.add_column("elapsed", justify="right")
        for run in self._running.values():
            table.add_row(str(run.key), str(self._attempts[run.key]), f"{time.time() - run.started:.0f} s")
        return Group(head, table)

    # ---------------------------------------------------------------- main loop
    def run(self) -> SweepOutcome:
        for key in self.plan.runs:
            st = S.read_state(self.plan.folder(key))
            if st.status == "done":
                self.outcome.done.append(key)
            elif st.status == "running":
                self._waiting.append(key)
            else:
                self._queue.append(key)
        try:
            with Live(self._view(), console=self.console, refresh_per_second=2, transient=False) as live:
                while self._queue or self._running or (self._waiting and self.wait_for_others):
                    self._step()
                    live.update(self._view())
                    time.sleep(self.poll_s)
                live.update(self._view())
            self.outcome.busy += self._waiting
            if not self.console.is_terminal:
                self.console.line()  # a piped Live leaves its last frame without a newline
        except BaseException:
            self._stop_all()
            raise
        return self.outcome

    def _step(self) -> None:
        for key, run in list(self._running.items()):
            rc = run.proc.poll()
            if rc is not None:
                del self._running[key]
                self._free_slots.append(self._slot_of.pop(key))
                self._reap(run, rc)
        for key in list(self._waiting):
            st = S.read_state(self.plan.folder(key))
            if st.status == "done":
                self._waiting.remove(key)
                # finished by someone else, perhaps not as this sweep asks: compared again (it was at the start)
                if differences := self.plan.settings_differences(key, self.overrides):
                    self.outcome.failed[key] = (f"finished by another sweep or trainer with other settings "
                                                f"({'; '.join(differences[:2])}): give another --out for these settings")
                    say(self.console, f"[red]failed[/]  {key}: {escape(self.outcome.failed[key])}")
                else:
                    self.outcome.done.append(key)
            elif st.status != "running" and not held(self.plan.folder(key)):  # a trainer started by hand: wait
                self._waiting.remove(key)
                self._queue.append(key)
        while self._queue and len(self._running) < self.workers:
            key = self._queue.popleft()
            slot = self._free_slots.pop(0)
            self._attempts[key] += 1
            run = self._spawn(key, slot)
            if run is None:  # taken or finished meanwhile: look again later
                self._attempts[key] -= 1
                self._free_slots.append(slot)
                self._waiting.append(key)
                continue
            self._slot_of[key] = slot
            self._running[key] = run
        now = time.time()
        if now - self._last_beat > S.HEARTBEAT_S:
            self._last_beat = now
            for key, run in self._running.items():
                S.heartbeat(self.plan.folder(key), run.attempt)

    def _stop_all(self) -> None:
        """Interrupted (Ctrl-C, an exception): stop the workers; their runs resume next time."""
        for run in self._running.values():
            if run.proc.poll() is None:
                run.proc.terminate()
        deadline = time.monotonic() + 10  # one grace for all (they checkpoint at their epoch's end, in parallel)
        for run in self._running.values():
            try:
                run.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                run.proc.kill()


def run_local(plan: Plan, **kwargs) -> SweepOutcome:
    return LocalExecutor(plan, **kwargs).run()
