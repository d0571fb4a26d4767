"""The Slurm executor: the same plan as Slurm jobs submitted through submitit, from a login node.

The pending runs go out as one job array (at most `array_parallelism` running at once); each job
runs `ray_executor.run_attempt`, the claim / child process / heartbeat / record body the Ray tasks
use, so the run folders, their claims and state files are the same whichever executor ran them and
the results folder must again be on storage every node sees. Slurm's warning before a pre-emption
or the time limit (SIGUSR2, `signal_delay_s` ahead) reaches `SlurmAttempt.checkpoint`: it passes the
signal on to the trainer, which checkpoints at the end of its epoch and exits (mbabench.preemption),
then submitit requeues the job, which resumes the run from that checkpoint. A job killed outright
leaves a stale claim: the next `mbabench sweep` with the same arguments resumes it. submitit is an
optional extra, imported here only; its local and debug executors stand in for a cluster in tests.

submitit follows a job through `sacct` and counts PREEMPTED, UNKNOWN, REQUEUED and the like as not finished.
A job pre-empted without a requeue stays PREEMPTED, on a cluster without accounting every job is UNKNOWN, and
an accounting record can stay RUNNING after its job is gone, so a job that died without writing its result
would keep the driver waiting for ever. `QueueWatch` asks `squeue` about the jobs in flight for longer than
`LOST_AFTER_S`; one the queue no longer holds, with no result, is over, and is recorded (and retried) like a
job that died.

Each run folder remembers the job submitted for it (`JOB_FILE`), so a driver started again after the last
one died (a login node rebooted, a tmux session lost) follows the jobs still queued or running instead of
submitting each run a second time, which would hold a second allocation just to find the run taken.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import subprocess
import time
import uuid
from pathlib import Path

from rich.console import Console
from rich.markup import escape

from mbabench.errors import MbabenchError
from mbabench.io import read_json, write_json
from mbabench.preemption import STOP_SIGNAL
from mbabench.sweep import state as S
from mbabench.sweep.local import Lingering, SweepOutcome, job_for, say
from mbabench.sweep.plan import Plan
from mbabench.sweep.ray_executor import run_attempt

CLUSTERS = ("slurm", "local", "debug")  # submitit's: a real cluster, or its stand-ins on this machine
LOG_FOLDER = ".submitit"  # under the results folder: submitit's pickles, <job id>_0_log.out / .err
POLL_S = 5.0
LOST_AFTER_S = 600.0  # in flight this long: ask squeue whether the job is still queued
JOB_FILE = ".slurm_job.json"  # in a run folder: the Slurm job (id, attempt token) a driver has in flight for it
ASK_EVERY_S = 300.0  # at most one squeue call per this long (a login node's controller is shared)


def _import_submitit():
    try:
        import submitit
    except ImportError:
        raise MbabenchError("the Slurm executor needs submitit: pip install 'mbabench[slurm]' (or use --executor local)") from None
    return submitit


@dataclasses.dataclass(frozen=True)
class SlurmOptions:
    """What every job asks Slurm for, besides the CPUs and GPUs per run."""

    partition: str | None = None
    account: str | None = None
    time_min: int = 24 * 60  # per job; a run longer than this checkpoints and is requeued
    array_parallelism: int | None = None  # jobs of the array running at once (None: Slurm's limit)
    signal_delay_s: int = 120  # how long before the end Slurm warns the job (an eval epoch must fit)
    extra: dict[str, str] = dataclasses.field(default_factory=dict)  # any other sbatch option, key=value
    cluster: str = "slurm"
    gpu_type: str | None = None  # a GPU model the job asks for (`--gpus-per-node=a100:1`)
    requeues: int = 3  # times a job that reaches its time limit is requeued (submitit's max_num_timeout)


def parse_slurm_args(items: list[str] | None) -> dict[str, str]:
    """`--slurm-arg qos=high --slurm-arg constraint=a100` -> sbatch options (key without dashes)."""
    out = {}
    for item in items or []:
        key, eq, value = item.partition("=")
        key = key.strip().lstrip("-").replace("-", "_")  # submitit writes `exclusive_user` as --exclusive-user
        if not eq or not key:
            raise MbabenchError(f"--slurm-arg wants key=value (an sbatch option, e.g. qos=high), got {item!r}")
        if key in OWN_SBATCH_OPTIONS:  # submitit would let it win over the job settings the sweep relies on
            raise MbabenchError(f"--slurm-arg {key.replace('_', '-')}=... is set by mbabench itself: "
                                f"{OWN_SBATCH_OPTIONS[key]}")
        out[key] = value.strip()
    return out


# sbatch options the executor sets, and what sets them instead of --slurm-arg.
OWN_SBATCH_OPTIONS = {
    "time": "give --slurm-time", "partition": "give --slurm-partition", "account": "give --slurm-account",
    "cpus_per_task": "give --cpus-per-run", "gpus_per_node": "give --gpus-per-run and --slurm-gpu-type",
    "gres": "give --gpus-per-run and --slurm-gpu-type",
    "signal": "give --slurm-warning (the warning before the time limit, which checkpoints the run)",
    "array": "one job array per sweep",
    "output": "the job logs under the results folder", "error": "the job logs under the results folder",
    "job_name": "the job name", "ntasks_per_node": "one task per job",
}


GPU_TYPE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")  # what Slurm's gres names look like: a100, h100_80gb, rtx8000


def check_slurm_options(options: SlurmOptions, gpus_per_run: float | None, device: str = "auto") -> None:
    if options.cluster not in CLUSTERS:
        raise MbabenchError(f"unknown --slurm-cluster {options.cluster!r}; valid: {', '.join(CLUSTERS)}")
    if options.signal_delay_s < 10:
        raise MbabenchError(f"--slurm-warning must be at least 10 s (the run checkpoints at the end of its epoch), "
                            f"got {options.signal_delay_s}")
    if options.requeues < 0:
        raise MbabenchError(f"--slurm-requeues must be non-negative, got {options.requeues}")
    if options.gpu_type is not None and not GPU_TYPE.fullmatch(options.gpu_type):
        raise MbabenchError(f"--slurm-gpu-type wants a GPU type as the cluster names it (e.g. a100), got "
                            f"{options.gpu_type!r}")
    if options.gpu_type is not None and (gpus_per_run == 0 or (gpus_per_run is None and device == "cpu")):
        why = "--gpus-per-run 0" if gpus_per_run == 0 else "--device cpu"
        raise MbabenchError(f"--slurm-gpu-type asks for a GPU model, but {why} gives the runs no GPU")
    if options.time_min * 60 < options.signal_delay_s + 60:  # the warning must leave the job time to train
        raise MbabenchError(f"--slurm-time must be at least {math.ceil(options.signal_delay_s / 60) + 1} minutes (Slurm warns each "
                            f"job {options.signal_delay_s} s before its end, to checkpoint), got {options.time_min}")
    # submitit counts a warning as the time limit's (lowering the requeues left) only once the job has run
    # min(80% of its time, its time - 10 min); an earlier one is taken for a pre-emption and requeued without end
    longest = int(max(0.2 * options.time_min * 60, 600)) - 60
    if options.signal_delay_s > longest:
        raise MbabenchError(f"--slurm-warning {options.signal_delay_s} is too long for --slurm-time {options.time_min}: "
                            f"submitit would take the time limit's warning for a pre-emption and requeue the job without "
                            f"end; at most {longest} s here (or a longer --slurm-time)")
    if options.array_parallelism is not None and options.array_parallelism < 1:
        raise MbabenchError(f"--workers must be at least 1, got {options.array_parallelism}")
    if gpus_per_run is not None and gpus_per_run not in (0, 1):
        raise MbabenchError(f"the Slurm executor gives each run a whole GPU or none: --gpus-per-run 0 or 1, got {gpus_per_run:g}")


def slurm_options(executor: str, *, partition: str | None, account: str | None, time_min: int, args: list[str] | None,
                  cluster: str, workers: int, gpus_per_run: float | None, gpu_type: str | None = None,
                  warning_s: int = 120, requeues: int = 3, device: str = "auto") -> SlurmOptions | None:
    """The `sweep --slurm-*` options as the executor's job settings, checked (None for another executor)."""
    if executor != "slurm":
        return None
    options = SlurmOptions(partition=partition, account=account, time_min=time_min, extra=parse_slurm_args(args),
                           cluster=cluster, array_parallelism=workers if workers > 1 else None, gpu_type=gpu_type,
                           signal_delay_s=warning_s, requeues=requeues)
    check_slurm_options(options, gpus_per_run, device)
    return options


def check_can_submit(options: SlurmOptions | None) -> None:
    """Refuse at once, before demos are generated for it, a Slurm sweep that could not submit."""
    import shutil

    _import_submitit()
    if (options or SlurmOptions()).cluster == "slurm" and shutil.which("srun") is None:
        raise MbabenchError("cannot submit to Slurm here (no `srun` on PATH): run the sweep on the cluster's login "
                            "node, or try it on this machine with --slurm-cluster local")


class SlurmAttempt:
    """One run's job: `run_attempt`, plus the answer to Slurm's warning signal (module docstring).

    submitit treats any callable with a `checkpoint` method as checkpointable and calls it, with the
    job's arguments, from its handler of the warning signal; what it returns is the requeued job.
    """

    def __init__(self, grace_s: float = 110.0):
        self.grace_s = grace_s
        self._proc = None

    def __call__(self, job_json: str, token: str, gpu: bool) -> tuple[str, str]:
        return run_attempt(job_json, token, gpu, on_start=self._started, executor="slurm")

    def _started(self, proc) -> None:
        self._proc = proc

    def checkpoint(self, job_json: str, token: str, gpu: bool):
        """Ask the trainer to checkpoint and stop, wait for it, then hand submitit the requeued job."""
        proc = self._proc
        if proc is not None and proc.poll() is None:
            os.kill(proc.pid, STOP_SIGNAL)
            deadline = time.monotonic() + self.grace_s
            while proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.2)
        import submitit

        return submitit.helpers.DelayedSubmission(SlurmAttempt(self.grace_s), job_json, token, gpu)


def queued_job_ids() -> set[str] | None:
    """The ids of this user's jobs Slurm still holds (pending, running, requeued; array tasks one by one,
    as submitit names them: 4242_7), or None when squeue cannot answer (the controller busy or down)."""
    import getpass

    try:
        # --all: jobs in hidden partitions, or ones the user's group cannot see, are listed too
        out = subprocess.run(["squeue", "--noheader", "--all", "--array", "--user", getpass.getuser(), "--format", "%i"],
                             capture_output=True, text=True, timeout=60, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return {line.strip() for line in out.stdout.splitlines() if line.strip()} if out.returncode == 0 else None


class QueueWatch:
    """Finds the jobs in flight that have left the queue while submitit still waits on them (module docstring):
    in flight for `after_s`, not listed by `squeue`, and with no result written meanwhile. Whatever `sacct`
    says of them: a job Slurm still holds is listed, pending, running or requeued."""

    def __init__(self, after_s: float = LOST_AFTER_S, ask_every_s: float = ASK_EVERY_S, squeue=queued_job_ids,
                 clock=time.monotonic):
        self.after_s, self.ask_every_s, self.squeue, self.clock = after_s, ask_every_s, squeue, clock
        self._since: dict[str, float] = {}  # job id -> when it was first seen in flight
        self._asked = -math.inf

    def lost(self, jobs) -> list:
        now = self.clock()
        for job in jobs:
            self._since.setdefault(str(job.job_id), now)
        due = [j for j in jobs if now - self._since[str(j.job_id)] >= self.after_s]
        if not due or now - self._asked < self.ask_every_s:
            return []
        self._asked = now
        queued = self.squeue()
        if queued is None:
            return []
        # done() after squeue: a job that wrote its result and left the queue in between is finished, not lost
        return [j for j in due if str(j.job_id) not in queued and not j.done()]


def remember_job(folder: Path, job_id: str, token: str, job: dict) -> None:
    """What a later driver needs to follow the job: its id, the attempt's token, and what it runs
    (`job`: the worker's job and the resources it asked for, as `run_slurm`'s `expected` gives them)."""
    Path(folder).mkdir(parents=True, exist_ok=True)
    write_json(Path(folder) / JOB_FILE, {"job_id": str(job_id), "token": token, **job})


def forget_job(folder: Path) -> None:
    (Path(folder) / JOB_FILE).unlink(missing_ok=True)


def job_handle(out: Path, job_id: str):
    """submitit's handle on a job an earlier driver submitted (its result and logs are under `out`'s LOG_FOLDER)."""
    from submitit.slurm.slurm import SlurmJob

    return SlurmJob(folder=Path(out).expanduser().absolute() / LOG_FOLDER, job_id=job_id)


def still_queued(plan: Plan, keys, expected) -> dict:
    """{job: (run key, token)} of the runs among `keys` whose remembered job Slurm still holds; {} when squeue cannot
    answer (the runs are then submitted again: a duplicate finds its run owned and ends at once, as before).

    A held job that runs another job than this sweep would (`expected(key)`: other `--set` values, another device,
    other CPUs, GPUs or GPU model) is refused: followed, it would train the old settings into this sweep's results."""
    remembered = {}
    for key in keys:
        path = plan.folder(key) / JOB_FILE
        try:
            record = read_json(path) if path.exists() else None
        except MbabenchError:  # cut short by a crash: treat it as no job
            record = None
        if isinstance(record, dict) and all(isinstance(record.get(f), str) for f in ("job_id", "token")):
            remembered[key] = record
    queued = queued_job_ids() if remembered else None
    if not queued:
        return {}
    held = {key: r for key, r in remembered.items() if r["job_id"] in queued}
    other = [(key, r["job_id"]) for key, r in held.items()
             if (want := expected(key)) != {f: r.get(f) for f in want}]
    if other:
        ids = sorted({job_id.split("_")[0] for _, job_id in other})
        raise MbabenchError(f"{len(other)} run(s) have a Slurm job of an earlier sweep with other settings still queued or "
                            f"running (e.g. job {other[0][1]} for {other[0][0]}): wait for them or cancel them "
                            f"(`scancel {' '.join(ids)}`), then run this sweep again")
    return {job_handle(plan.out, r["job_id"]): (key, r["token"]) for key, r in held.items()}


def make_executor(folder: Path, options: SlurmOptions, cpus: int, gpus: int):
    """submitit's executor for `options.cluster`, with the per-job resources set."""
    submitit = _import_submitit()
    own = {"slurm_max_num_timeout": options.requeues} if options.cluster == "slurm" else {}
    try:
        executor = submitit.AutoExecutor(folder=str(Path(folder) / LOG_FOLDER), cluster=options.cluster, **own)
    except RuntimeError as e:  # submitit looks for `srun`: not a Slurm login node
        raise MbabenchError(f"cannot submit to Slurm here ({str(e).splitlines()[0][:120]}): run the sweep on the "
                            "cluster's login node, or try it on this machine with --slurm-cluster local") from None
    params = {"name": "mbabench", "timeout_min": options.time_min, "cpus_per_task": cpus, "tasks_per_node": 1}
    if options.cluster == "slurm":
        extra = dict(options.extra)
        if options.gpu_type and gpus:  # Slurm's typed count, where a cluster has several GPU models; submitit's
            extra["gpus_per_node"] = f"{options.gpu_type}:{gpus}"  # own parameter takes only a number
        params |= {"gpus_per_node": gpus, "slurm_signal_delay_s": options.signal_delay_s,
                   "slurm_additional_parameters": extra}
        if options.partition:
            params["slurm_partition"] = options.partition
        if options.account:
            params["slurm_account"] = options.account
        if options.array_parallelism:
            params["slurm_array_parallelism"] = options.array_parallelism
    executor.update_parameters(**params)
    return executor


def run_slurm(plan: Plan, *, demos: Path, retries: int = 1, device: str = "auto", overrides: dict | None = None,
              cpus_per_run: float = 1.0, gpus_per_run: float | None = None, trainer: str | None = None,
              console: Console | None = None, logger: str = "none", options: SlurmOptions | None = None) -> SweepOutcome:
    """Submit every pending run as a job of one array; resubmit failures up to `retries` times."""
    options = options or SlurmOptions()
    check_slurm_options(options, gpus_per_run, device)
    console = console or Console()
    gpus = int(gpus_per_run if gpus_per_run is not None else (0 if device == "cpu" else 1))
    cpus = max(1, math.ceil(cpus_per_run))
    executor = make_executor(plan.out, options, cpus, gpus)
    grace = max(10.0, options.signal_delay_s - 10.0)
    outcome = SweepOutcome()
    attempts: dict = {}
    inflight: dict = {}  # submitit job -> (run key, attempt token)

    def job_json(key) -> str:
        return job_for(key, plan, demos, device, overrides, trainer, logger).to_json()

    def expected(key) -> dict:  # what a job of this sweep runs, for `still_queued` to compare a held job with
        return {"job": job_json(key), "resources": {"cpus": cpus, "gpus": gpus, "gpu_type": options.gpu_type}}

    def submit(keys) -> None:
        for key in keys:
            attempts[key] = attempts.get(key, 0) + 1
        jobs = [(key, f"slurm:{uuid.uuid4().hex[:12]}") for key in keys]
        if options.cluster == "slurm" and not options.array_parallelism:  # no cap (submitit's own default is 256)
            executor.update_parameters(slurm_array_parallelism=len(keys))
        try:
            with executor.batch():  # one job array on Slurm
                handles = [executor.submit(SlurmAttempt(grace), job_json(key), token, gpus > 0) for key, token in jobs]
        except Exception as e:  # sbatch refused: a bad partition or account, a submit limit, a timed-out controller
            text = (str(e).strip().splitlines() or [""])[-1][:200]
            raise MbabenchError(f"Slurm refused {len(keys)} job(s) ({type(e).__name__}: {text})") from None
        inflight.update(zip(handles, jobs))
        if options.cluster == "slurm":
            for handle, (key, token) in zip(handles, jobs):
                remember_job(plan.folder(key), handle.job_id, token, expected(key))

    def record(key, status, error) -> None:
        if status == "done":
            outcome.ran.append(key)
            say(console, f"[green]done[/]    {key} ({len(outcome.done) + len(outcome.ran)}/{len(plan)})")
        elif status == "running":
            outcome.busy.append(key)
            say(console, f"[yellow]busy[/]    {key}: {escape(error or 'owned by another live sweep')}")
        elif attempts[key] <= retries:
            say(console, f"[yellow]retry[/]   {key}: {escape(error)}")
            try:
                submit([key])
            except MbabenchError as e:  # one refused resubmission fails that run, not the sweep's other jobs
                outcome.failed[key] = str(e)
                say(console, f"[red]failed[/]  {key}: {escape(str(e))}")
        else:
            outcome.failed[key] = error
            say(console, f"[red]failed[/]  {key}: {escape(error)}")

    lingering = Lingering(console)  # jobs gone while their trainer heart-beats

    def ended(job, key, token, status, error) -> None:
        """A job's end; one gone without a result whose trainer still heart-beats is looked at again later."""
        if status != "alive":
            return record(key, status, error)
        lingering.add(key, token, error, f"its Slurm job {job.job_id} is gone, but its trainer still heart-beats")
    todo = []
    for key in plan.runs:
        (outcome.done if S.read_state(plan.folder(key)).status == "done" else todo).append(key)
    watch = QueueWatch() if options.cluster == "slurm" else None  # submitit's stand-ins have no queue to ask
    try:  # from the first submission on, a Ctrl-C cancels what was submitted
        followed = still_queued(plan, todo, expected) if options.cluster == "slurm" else {}
        if followed:  # an earlier driver's jobs: followed as this one's own, never submitted twice
            inflight.update(followed)
            attempts.update({key: 1 for key, _ in followed.values()})
            todo = [k for k in todo if k not in attempts]
            console.print(f"slurm: {len(followed)} job(s) an earlier sweep submitted are still queued or running: "
                          "followed, not submitted again", highlight=False)
        if todo:
            submit(todo)
            console.print(f"slurm ({options.cluster}): {len(todo)} job(s) submitted, {cpus} CPU + "
                          f"{gpus} GPU each; logs in {Path(plan.out) / LOG_FOLDER}", highlight=False)
        while inflight or lingering:
            lingering.recheck(plan, record)
            finished = [j for j in inflight if j.done()]
            lost = [] if finished or watch is None else watch.lost(list(inflight))
            if not finished and not lost:
                time.sleep(POLL_S)
                continue
            for job in finished:
                key, token = inflight.pop(job)
                forget_job(plan.folder(key))
                ended(job, key, token, *_job_outcome(job, plan.folder(key), token))
            for job in lost:
                key, token = inflight.pop(job)
                forget_job(plan.folder(key))
                error = (f"slurm job {job.job_id} left the queue without a result (sacct: {job.state}; pre-empted "
                         "without a requeue, or lost from Slurm's accounting)")
                ended(job, key, token, *_dead_job_outcome(plan.folder(key), token, error))
    except KeyboardInterrupt:  # Ctrl-C on the login node: the jobs stop too; their runs resume next time
        cancel(list(inflight), options.cluster)
        raise
    # Any other error here (the storage failing the driver, say) ends the driver only: its jobs keep
    # training and record their ends in the run folders, as when the login node's sweep is killed.
    return outcome


def cancel(jobs, cluster: str) -> None:
    """Cancel the jobs in flight: on Slurm with one `scancel` of their arrays and single jobs (one call
    per job, as submitit's own cancel, takes longer than the Ctrl-C grace for a few hundred jobs)."""
    if cluster != "slurm":
        for job in jobs:
            job.cancel(check=False)
        return
    ids = sorted({str(job.job_id).split("_")[0] for job in jobs})
    if ids:
        try:
            subprocess.run(["scancel", *ids], check=False, capture_output=True, timeout=60)
        except (OSError, subprocess.TimeoutExpired):  # keep the Ctrl-C's own exit; `squeue -n mbabench` shows what is left
            pass


def _job_outcome(job, folder: Path, token: str) -> tuple[str, str]:
    """(status, error) of a finished job: its own report, or, when the job died, the claim it left."""
    try:
        return job.result()
    except Exception as e:  # killed, out of memory, node lost: the job never reported
        error = f"slurm job {job.job_id} died: {type(e).__name__}: {(str(e).strip().splitlines() or [''])[-1][:160]}"
        return _dead_job_outcome(folder, token, error)


def _dead_job_outcome(folder: Path, token: str, error: str) -> tuple[str, str]:
    """(status, error) of a job that ended without reporting (`state.dead_attempt_outcome`); "alive" keeps the
    job's error, which the claim is released with once the trainer is found gone too."""
    status = S.dead_attempt_outcome(folder, token, error)
    return status, "" if status == "done" else error

