"""The Ray executor: the same plan as Ray tasks, for users who outgrow one machine.

Each Ray task claims its run folder (state.py), runs the worker in a child process exactly like the
local executor does, heartbeats while it runs, and records done/failed; results land in the same
folder layout, so `mbabench report` does not care which executor produced them. The results folder
must be on storage every node sees (NFS, Lustre, ...). Ray is an optional extra: it is imported here
only, and its absence is a one-line error.
"""

from __future__ import annotations

import os
import time
import uuid
from pathlib import Path

from rich.console import Console
from rich.markup import escape

from mbabench.errors import MbabenchError
from mbabench.exit_status import EXIT_BUSY
from mbabench.results import RunKey
from mbabench.run_lock import held
from mbabench.sweep import state as S
from mbabench.sweep.local import Lingering, SweepOutcome, job_for, say, start_worker, worker_env
from mbabench.sweep.plan import Plan
from mbabench.sweep.worker import Job


def _import_ray():
    try:
        import ray
    except ImportError:
        raise MbabenchError("the Ray executor needs Ray: pip install 'mbabench[ray]' (or use --executor local)") from None
    return ray


# Environment variables a driver's shell sets for the runs (rendering, trackers, mbabench's own), sent
# to every node's workers: Ray starts them from `ray start`'s environment, not the driver's.
FORWARDED_ENV = ("MBABENCH_", "MUJOCO_", "PYOPENGL_", "WANDB_", "VK_ICD_FILENAMES")


def forwarded_env(environ=None) -> dict[str, str]:
    environ = os.environ if environ is None else environ
    return {k: v for k, v in environ.items() if k.startswith(FORWARDED_ENV)}


def run_attempt(job_json: str, token: str = "", gpu: bool = True, on_start=None, executor: str = "ray") -> tuple[str, str]:
    """Body of one Ray task (and of one Slurm job): claim the run, run one attempt in a child process,
    record it. -> (status, error).

    `token` names this attempt in the run's state (the driver releases it with that token if the task
    dies); `gpu=False` hides every GPU from the run (Ray leaves them visible to a task with num_gpus=0);
    `on_start(proc)` is told the trainer's process (the Slurm job forwards its warning signal to it);
    `executor` names the executor in the worker log.
    """
    job = Job.from_json(job_json)
    folder = RunKey(job.task, job.policy, job.profile, job.seed, job.demo_seed).folder(job.out)
    with S.claim_lock(folder):
        st = S.read_state(folder)
        if st.status in ("done", "running") or held(folder):  # held: trained by a process no claim names
            return ("running" if st.status != "done" else "done"), ""
        attempt = S.mark_running(folder, os.getpid(), token=token)
    # From here on every way out records this attempt's end: a pooled Ray worker outlives it, so a
    # "running" left behind under its pid would block the run on this node until the worker exits.
    error = None
    try:
        env = worker_env(None if gpu else "")
        log = folder / S.WORKER_LOG
        with open(log, "a") as f:
            f.write(f"=== attempt {st.attempts + 1} on {S.hostname()} ({executor}) at {time.strftime('%Y-%m-%d %H:%M:%S')} ===\n")
            f.flush()
            # the trainer dies with this Ray worker (a worker killed for memory must not leave it writing)
            proc = start_worker(job_json, f, env)
        if on_start is not None:
            on_start(proc)
        try:
            last_beat = time.monotonic()
            while proc.poll() is None:
                time.sleep(1.0)
                if time.monotonic() - last_beat >= S.HEARTBEAT_S:  # cross-host liveness for other drivers
                    S.heartbeat(folder, attempt)
                    last_beat = time.monotonic()
        except BaseException:  # the task was cancelled: stop the run and say so; it resumes next time
            # (a pre-empted Slurm job lands here once its trainer has checkpointed and exited: its own error)
            error = ("attempt cancelled: the sweep was stopped" if proc.poll() is None
                     else S.attempt_error(proc.returncode, log) or "")
            proc.terminate()
            try:
                proc.wait(timeout=30)
            except BaseException:
                proc.kill()
                proc.wait()
            raise
        error = S.attempt_error(proc.returncode, log)
    except BaseException as e:
        error = error or f"the attempt could not run: {type(e).__name__}: {e}"[:300]
        raise
    finally:
        st = S.mark_finished(folder, error, attempt)
    if proc.returncode == EXIT_BUSY and st.status != "done":  # a trainer started by hand holds the run
        return "running", st.error
    return st.status, st.error


def run_ray(plan: Plan, *, demos: Path, retries: int = 1, device: str = "auto", overrides: dict | None = None,
            address: str | None = None, cpus_per_run: float = 1.0, gpus_per_run: float | None = None,
            trainer: str | None = None, console: Console | None = None, logger: str = "none") -> SweepOutcome:
    """Submit every pending run as a Ray task (num_gpus=1 each when the cluster has GPUs); retry failures."""
    ray = _import_ray()
    console = console or Console()
    _connect(ray, address)
    if gpus_per_run is None:
        gpus_per_run = 1.0 if device != "cpu" and ray.cluster_resources().get("GPU", 0) > 0 else 0.0
    task = ray.remote(num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_retries=0)(run_attempt)
    console.print(f"ray: {ray.cluster_resources().get('CPU', 0):g} CPUs, {ray.cluster_resources().get('GPU', 0):g} GPUs; "
                  f"{cpus_per_run:g} CPU + {gpus_per_run:g} GPU per run", highlight=False)

    def jobs(key):
        return job_for(key, plan, demos, device, overrides, trainer, logger)

    return _RaySweep(ray, task, plan, jobs, retries, gpus_per_run > 0, console).run()


def _connect(ray, address: str | None) -> None:
    """Start a local Ray instance, or join the cluster at `address`, with the driver's environment;
    a one-line error where neither works."""
    if ray.is_initialized():
        return
    try:
        ray.init(address=address, include_dashboard=False, log_to_driver=False,
                 runtime_env={"env_vars": forwarded_env()})
    except (ConnectionError, RuntimeError, ValueError) as e:
        where = f"the Ray cluster at {address!r}" if address else "a local Ray instance"
        raise MbabenchError(f"cannot start or reach {where}: {str(e).splitlines()[0][:200]}") from None


class _RaySweep:
    """The driver's book of one Ray sweep: the tasks in flight, each run's attempts, and the tasks that
    died while their trainer still looked alive (heart-beating from a node Ray lost but the storage did
    not): retrying those at once would start a second trainer in the run's folder, so they wait."""

    def __init__(self, ray, task, plan: Plan, jobs, retries: int, gpu: bool, console: Console):
        self.ray, self.task, self.plan, self.jobs = ray, task, plan, jobs
        self.retries, self.gpu, self.console = retries, gpu, console
        self.outcome = SweepOutcome()
        self.attempts: dict = {}
        self.inflight: dict = {}  # Ray object ref -> (key, the attempt's token)
        self.lingering = Lingering(console)

    def run(self) -> SweepOutcome:
        """Submit the runs not done yet; collect each task's end until nothing is in flight or watched."""
        for key in self.plan.runs:
            if S.read_state(self.plan.folder(key)).status == "done":
                self.outcome.done.append(key)
            else:
                self.submit(key)
        try:
            while self.inflight or self.lingering:
                self.lingering.recheck(self.plan, self.record)
                if self.inflight:
                    self._collect_one()
                elif self.lingering:
                    time.sleep(self.lingering.due_in())
        except BaseException:
            for ref in self.inflight:
                self.ray.cancel(ref, force=False)
            raise
        return self.outcome

    def submit(self, key) -> None:
        self.attempts[key] = self.attempts.get(key, 0) + 1
        job = self.jobs(key)
        token = f"{S.hostname()}:{os.getpid()}:{uuid.uuid4().hex[:12]}"
        self.inflight[self.task.remote(job.to_json(), token, self.gpu)] = key, token

    def record(self, key, status: str, error: str) -> None:
        """An attempt's end: done, owned by another sweep, retried while attempts are left, or failed."""
        outcome, console = self.outcome, self.console
        if status == "done":
            outcome.ran.append(key)
            say(console, f"[green]done[/]    {key} ({len(outcome.done) + len(outcome.ran)}/{len(self.plan)})")
        elif status == "running":
            outcome.busy.append(key)  # another sweep owns it; rerun the command once that one ends
            say(console, f"[yellow]busy[/]    {key}: {escape(error or 'owned by another live sweep')}")
        elif self.attempts[key] <= self.retries:
            say(console, f"[yellow]retry[/]   {key}: {escape(error)}")
            self.submit(key)
        else:
            outcome.failed[key] = error
            say(console, f"[red]failed[/]  {key}: {escape(error)}")

    def _collect_one(self) -> None:
        """Wait for one task to end (at most until a watched run is due) and record how it ended."""
        timeout = self.lingering.due_in()
        ready, _ = self.ray.wait(list(self.inflight), num_returns=1, timeout=timeout)
        if not ready:
            return
        key, token = self.inflight.pop(ready[0])
        try:
            status, error = self.ray.get(ready[0])
        except Exception as e:  # the task itself died (node lost, worker OOM-killed)
            error = f"ray task died: {type(e).__name__}"
            status = S.dead_attempt_outcome(self.plan.folder(key), token, error)  # done if its run finished first
            error = "" if status == "done" else error
            if status == "alive":
                self.lingering.add(key, token, error, "its Ray task died, but its trainer is still heart-beating")
                return
        self.record(key, status, error)
