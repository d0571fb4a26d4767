"""The Slurm executor through submitit's local executor (a job controller per run on this machine, the
same USR2 warning and requeue as on a cluster), running the fake trainer in real worker processes."""

import contextlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import fake_trainer
import pytest
from rich.console import Console

from mbabench.errors import MbabenchError
from mbabench.sweep import state as S
from mbabench.sweep.plan import make_plan

submitit = pytest.importorskip("submitit")
QUIET = Console(file=open(os.devnull, "w"))


@pytest.fixture(autouse=True)
def _workers_import_the_fake(monkeypatch):
    fake_trainer.importable_in_workers(monkeypatch)
    monkeypatch.setattr("mbabench.sweep.slurm_executor.POLL_S", 0.1)


def _slurm(plan, cluster="local", **kw):
    from mbabench.sweep.slurm_executor import SlurmOptions, run_slurm

    kw.setdefault("retries", 0)
    return run_slurm(plan, demos=Path("unused"), trainer=fake_trainer.TRAINER, device="cpu", console=QUIET,
                     options=SlurmOptions(cluster=cluster), **kw)


def _epochs(folder: Path) -> list[int]:
    path = folder / "fake_epochs"
    return [int(e) for e in path.read_text().split()] if path.exists() else []


def _when(condition, timeout: float, what: str) -> None:
    deadline = time.time() + timeout
    while not condition():
        assert time.time() < deadline, what
        time.sleep(0.05)


@pytest.mark.parametrize("cluster, tasks", [("local", "metaworld/reach,metaworld/push"), ("debug", "metaworld/reach")])
def test_a_slurm_sweep_runs_every_run_once_into_the_usual_layout(tmp_path, cluster, tasks):
    plan = make_plan(tasks=tasks, policies="dp3", seeds="0", out=tmp_path / "r")
    outcome = _slurm(plan, cluster=cluster, overrides={"epochs": 2})
    assert outcome.ok and sorted(map(str, outcome.ran)) == sorted(map(str, plan.runs))
    for key in plan.runs:
        st = S.read_state(plan.folder(key))
        assert (st.status, st.attempts) == ("done", 1)
        assert _epochs(plan.folder(key)) == [0, 1]
    again = _slurm(plan, cluster=cluster, overrides={"epochs": 2})
    assert again.ran == [] and again.done == list(plan.runs)  # nothing is submitted twice


def test_the_preemption_signal_checkpoints_then_the_requeued_job_resumes(tmp_path):
    """USR2 to the job (what Slurm sends before pre-empting it): the trainer stops at an epoch boundary
    after checkpointing, submitit requeues the job, and no epoch is ever trained twice."""
    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out=tmp_path / "r")
    folder = plan.folder(plan.runs[0])

    def preempt():
        _when(lambda: len(_epochs(folder)) >= 2, 60, "the run never got going")
        os.kill(S.read_state(folder).pid, signal.SIGUSR2)  # the job's process, which claimed the run

    thread = threading.Thread(target=preempt, daemon=True)
    thread.start()
    outcome = _slurm(plan, overrides={"epochs": 8, "sleep": 0.3})
    thread.join()
    assert outcome.ok and outcome.ran == list(plan.runs)
    epochs = _epochs(folder)
    assert epochs == list(range(8))  # checkpointed at the boundary: nothing lost, nothing repeated
    assert S.read_state(folder).attempts == 2 and (folder / "fake_attempts").read_text() == "2"
    log = (folder / S.WORKER_LOG).read_text()
    assert "stopped on request" in log and log.count("(slurm) at") == 2


DRIVER = textwrap.dedent("""
    import json, os, sys
    from pathlib import Path
    from rich.console import Console
    from mbabench.sweep.plan import make_plan
    from mbabench.sweep.slurm_executor import SlurmOptions, run_slurm
    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out=Path(sys.argv[1]))
    outcome = run_slurm(plan, demos=Path("unused"), retries=0, trainer="fake_trainer:train_run", device="cpu",
                        overrides=json.loads(sys.argv[2]), console=Console(file=open(os.devnull, "w")),
                        options=SlurmOptions(cluster="local"))
    sys.exit(0 if outcome.ok else 1)
""")


def test_a_killed_sweep_and_its_jobs_resume_from_the_checkpoint_when_run_again(tmp_path):
    script = tmp_path / "driver.py"
    script.write_text(DRIVER)
    out = tmp_path / "results"
    overrides = json.dumps({"epochs": 6, "sleep": 0.4})
    driver = subprocess.Popen([sys.executable, str(script), str(out), overrides], start_new_session=True)
    _when(lambda: any(len(_epochs(f)) >= 2 for f in out.rglob("seed0")), 60, "the sweep never got going")
    folder = next(f for f in out.rglob("seed0") if len(_epochs(f)) >= 2)
    job_pid = S.read_state(folder).pid
    os.killpg(driver.pid, signal.SIGKILL)  # the login node's sweep, the job and its trainer, all at once
    driver.wait()
    _when(lambda: not S._pid_alive(job_pid), 20, "the job outlived the kill")
    assert not (folder / "result.json").exists() and S.read_state(folder).stale
    subprocess.run([sys.executable, str(script), str(out), overrides], check=True, timeout=120)
    epochs = _epochs(folder)
    assert sorted(set(epochs)) == list(range(6)) and (folder / "result.json").exists()
    # Resumed, not restarted: epoch 0 once; at most the epoch in flight at the kill is trained twice.
    assert epochs.count(0) == 1 and len(epochs) <= 7
    assert S.read_state(folder).attempts == 2


@pytest.mark.parametrize("args, message", [
    (["--slurm-arg", "qos"], "--slurm-arg wants key=value"),
    (["--gpus-per-run", "0.5"], "a whole GPU or none"),
    (["--slurm-cluster", "moon"], "unknown --slurm-cluster 'moon'"),
    (["--slurm-time", "0"], "--slurm-time must be at least 3 minutes"),
    (["--slurm-time", "2"], "Slurm warns each job 120 s before its end"),
    (["--slurm-arg", "time=5"], "--slurm-arg time=... is set by mbabench itself: give --slurm-time"),
    (["--slurm-arg", "--job-name=x"], "--slurm-arg job-name=... is set by mbabench itself"),
    (["--slurm-arg", "gres=gpu:a100:1"], "--slurm-arg gres=... is set by mbabench itself: give --gpus-per-run and --slurm-gpu-type"),
    (["--slurm-warning", "300", "--slurm-time", "5"], "--slurm-time must be at least 6 minutes (Slurm warns each job 300 s"),
    (["--slurm-warning", "150", "--slurm-time", "3"], "--slurm-time must be at least 4 minutes"),
    (["--slurm-warning", "5"], "--slurm-warning must be at least 10 s"),
    (["--slurm-warning", "900", "--slurm-time", "60"], "--slurm-warning 900 is too long for --slurm-time 60: submitit "
                                                         "would take the time limit's warning for a pre-emption"),
    (["--slurm-requeues", "-1"], "--slurm-requeues must be non-negative"),
    (["--slurm-gpu-type", "a100;rm"], "--slurm-gpu-type wants a GPU type"),
    (["--slurm-gpu-type", "a100", "--gpus-per-run", "0"], "--gpus-per-run 0 gives the runs no GPU"),
    (["--slurm-gpu-type", "a100", "--device", "cpu"], "--device cpu gives the runs no GPU"),
])
def test_bad_slurm_options_are_one_line_errors(monkeypatch, capsys, tmp_path, args, message):
    from mbabench import cli

    monkeypatch.setattr(sys, "argv", ["mbabench", "sweep", "--tasks", "metaworld/reach", "--executor", "slurm",
                                      "--out", str(tmp_path), "--dry-run", *args])
    with pytest.raises(SystemExit) as e:
        cli.main()
    assert e.value.code == 2 and message in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_missing_submitit_is_a_one_line_install_hint(monkeypatch):
    import builtins

    from mbabench.sweep import slurm_executor

    real_import = builtins.__import__
    monkeypatch.setattr(builtins, "__import__",
                        lambda name, *a, **k: (_ for _ in ()).throw(ImportError(name)) if name == "submitit"
                        else real_import(name, *a, **k))
    with pytest.raises(MbabenchError, match=r"pip install 'mbabench\[slurm\]'"):
        slurm_executor._import_submitit()


def test_a_slurm_dry_run_submits_nothing(monkeypatch, capsys, tmp_path):
    from mbabench import cli

    monkeypatch.setattr(sys, "argv", ["mbabench", "sweep", "--tasks", "metaworld/reach", "--policies", "dp3", "--seeds",
                                      "0", "--executor", "slurm", "--slurm-partition", "gpu", "--slurm-arg", "qos=high",
                                      "--out", str(tmp_path / "r"), "--dry-run"])
    cli.main()
    assert "1 runs planned, 1 to do" in capsys.readouterr().out
    assert not (tmp_path / "r").exists()


def test_the_job_script_asks_for_what_the_options_say(tmp_path, monkeypatch):
    from mbabench.sweep.slurm_executor import SlurmOptions, make_executor

    from mbabench.sweep import run_sweep

    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out=tmp_path / "r")
    with pytest.raises(MbabenchError, match="cannot submit to Slurm here .*--slurm-cluster local"):
        run_sweep(plan, executor="slurm", demos=tmp_path / "no-demos", console=QUIET)  # before generating demos
    assert not (tmp_path / "no-demos").exists()
    with pytest.raises(MbabenchError, match="cannot submit to Slurm here .*--slurm-cluster local"):
        make_executor(tmp_path, SlurmOptions(), 1, 0)
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "srun").write_text("#!/bin/sh\n")
    (bin_dir / "srun").chmod(0o755)
    monkeypatch.setenv("PATH", str(bin_dir))  # submitit only checks that srun exists
    options = SlurmOptions(partition="gpu", account="proj", time_min=600, array_parallelism=8,
                           extra={"qos": "high", "constraint": "a100"})
    script = make_executor(tmp_path, options, 4, 1)._executor._make_submission_file_text("python -m x", "abc")
    for line in ("--partition=gpu", "--account=proj", "--time=600", "--cpus-per-task=4", "--gpus-per-node=1",
                 "--signal=USR2@120", "--qos=high", "--constraint=a100", "--job-name=mbabench"):
        assert f"#SBATCH {line}" in script, line
    typed = SlurmOptions(gpu_type="h100_80gb", signal_delay_s=300, requeues=7)
    executor = make_executor(tmp_path, typed, 4, 1)._executor
    script = executor._make_submission_file_text("python -m x", "abc")
    assert "#SBATCH --gpus-per-node=h100_80gb:1" in script and "#SBATCH --signal=USR2@300" in script
    assert executor.max_num_timeout == 7  # a job at its time limit is requeued 7 times, not submitit's 3
    script = make_executor(tmp_path, typed, 4, 0)._executor._make_submission_file_text("python -m x", "abc")
    assert "--gpus-per-node" not in script or "#SBATCH --gpus-per-node=0" in script  # no GPU: no type either


def _refusing_sbatch(monkeypatch, refuse_after: int) -> None:
    """sbatch fails for every array after the first `refuse_after`."""
    import contextlib

    from mbabench.sweep import slurm_executor

    real = slurm_executor.make_executor

    def flaky(*args, **kwargs):
        executor, arrays = real(*args, **kwargs), []
        real_batch = executor.batch

        @contextlib.contextmanager
        def batch():
            arrays.append(1)
            if len(arrays) > refuse_after:
                raise RuntimeError("sbatch: error: Socket timed out on send/recv operation")
            with real_batch():
                yield

        executor.batch = batch
        return executor

    monkeypatch.setattr(slurm_executor, "make_executor", flaky)


def test_a_refused_first_submission_is_one_line(tmp_path, monkeypatch):
    _refusing_sbatch(monkeypatch, 0)
    plan = make_plan(tasks="metaworld/reach,metaworld/push", policies="dp3", seeds="0", out=tmp_path / "r")
    with pytest.raises(MbabenchError, match=r"^Slurm refused 2 job\(s\) \(RuntimeError: sbatch: error: Socket timed out"):
        _slurm(plan)


def test_a_refused_resubmission_fails_that_run_and_leaves_the_other_jobs_running(tmp_path, monkeypatch):
    """A retry's sbatch timing out, days into a sweep, used to cancel every job in flight."""
    _refusing_sbatch(monkeypatch, 1)
    plan = make_plan(tasks="metaworld/reach,metaworld/push", policies="dp3", seeds="0", out=tmp_path / "r")
    reach, push = plan.runs
    plan.folder(push).mkdir(parents=True)
    (plan.folder(push) / "fake_attempts").write_text("1")  # push's next attempt succeeds, reach's first fails
    outcome = _slurm(plan, retries=1, overrides={"fail_times": 1, "epochs": 3, "sleep": 0.3})
    assert outcome.ran == [push] and list(outcome.failed) == [reach]
    assert outcome.failed[reach] == ("Slurm refused 1 job(s) (RuntimeError: sbatch: error: Socket timed out on "
                                     "send/recv operation)")
    assert _epochs(plan.folder(push)) == [0, 1, 2]


def test_a_cluster_sweep_generates_missing_demos_on_the_drivers_cores_only(tmp_path, monkeypatch):
    """`--workers 64` caps the array's jobs; it must not start 64 simulators on the login node."""
    import mbabench.sweep as sweep
    from mbabench.sweep.slurm_executor import SlurmOptions

    asked = {}
    monkeypatch.setattr(sweep, "ensure_demos", lambda plan, demos, **kw: asked.update(kw))
    monkeypatch.setattr("mbabench.sweep.local.usable_cores", lambda: 2)
    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out=tmp_path / "r")
    outcome = sweep.run_sweep(plan, executor="slurm", workers=64, demos=tmp_path / "data", trainer=fake_trainer.TRAINER,
                              device="cpu", console=QUIET, retries=0, overrides={"epochs": 1},
                              slurm=SlurmOptions(cluster="local", array_parallelism=64))
    assert outcome.ok and asked["workers"] == 2


def test_ctrl_c_cancels_the_jobs_in_flight_with_one_scancel(monkeypatch):
    """One scancel per job takes longer than the Ctrl-C grace for hundreds of jobs: one call for all."""
    import types

    from mbabench.sweep import slurm_executor

    calls = []
    monkeypatch.setattr(slurm_executor.subprocess, "run", lambda args, **kw: calls.append(args))
    jobs = [types.SimpleNamespace(job_id=i) for i in ("4242_0", "4242_7", "4250", "4242_3")]  # an array, a retry
    slurm_executor.cancel(jobs, "slurm")
    assert calls == [["scancel", "4242", "4250"]]


class _Job:
    """A submitit job as the driver sees it: an id, a state from sacct, never done."""

    def __init__(self, job_id: str, state: str = "UNKNOWN"):
        self.job_id, self.state, self.finished = job_id, state, False

    def done(self) -> bool:
        return self.finished

    def result(self):
        raise AssertionError("the driver read the result of a job that never finished")


def test_the_queue_is_asked_about_a_job_in_flight_too_long_and_one_it_lost_is_over():
    """Whatever sacct says (UNKNOWN without accounting, PREEMPTED without a requeue, a stale RUNNING), a job
    squeue no longer lists and that wrote no result is over; one it lists is left alone."""
    from mbabench.sweep.slurm_executor import QueueWatch

    now, queued, asked = [0.0], {"7_0", "7_1", "8"}, []

    def squeue():
        asked.append(now[0])
        return set(queued)

    watch = QueueWatch(after_s=600, ask_every_s=300, squeue=squeue, clock=lambda: now[0])
    pending, preempted, running = _Job("7_0"), _Job("7_1", "PREEMPTED"), _Job("8", "RUNNING")
    jobs = [pending, preempted, running]
    assert watch.lost(jobs) == [] and asked == []
    now[0] = 599.0
    assert watch.lost(jobs) == [] and asked == []  # not yet due: no squeue call at all
    now[0] = 600.0
    assert watch.lost(jobs) == [] and asked == [600.0]  # due, and all still queued (pending with sacct silent)
    queued.clear()
    now[0] = 700.0
    assert watch.lost(jobs) == [] and asked == [600.0]  # one squeue per 300 s
    preempted.finished = True  # wrote its result just before it left the queue
    now[0] = 900.0
    assert watch.lost(jobs) == [pending, running] and asked == [600.0, 900.0]  # a stale RUNNING counts too
    watch.squeue = lambda: None  # squeue failing: nothing is declared lost
    now[0] = 1200.0
    assert watch.lost(jobs) == []
    late = _Job("9")  # submitted later (a retry): its own wait
    watch.squeue = squeue
    now[0] = 1500.0
    assert watch.lost([late]) == [] and asked == [600.0, 900.0]  # 0 s in flight: not due
    now[0] = 2100.0
    assert watch.lost([late]) == [late] and asked == [600.0, 900.0, 2100.0]


@pytest.mark.timeout(30)  # the bug was a hang
def test_a_job_preempted_without_a_requeue_is_retried_and_then_failed_instead_of_waited_on(tmp_path, monkeypatch):
    """submitit counts PREEMPTED as unfinished: the driver used to wait on such a job for ever."""
    from mbabench.sweep import slurm_executor

    executor = _FakeExecutor()
    submitted = executor.submitted
    monkeypatch.setattr(slurm_executor, "make_executor", lambda *a, **k: executor)
    real_watch = slurm_executor.QueueWatch
    monkeypatch.setattr(slurm_executor, "QueueWatch", lambda: real_watch(after_s=0, ask_every_s=0, squeue=set))
    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out=tmp_path / "r")
    outcome = _slurm(plan, cluster="slurm", retries=1)
    assert [j.job_id for j in submitted] == ["1_0", "2_0"]  # the retry, then no more
    (key,) = plan.runs
    assert outcome.failed == {key: "slurm job 2_0 left the queue without a result (sacct: PREEMPTED; pre-empted without "
                                   "a requeue, or lost from Slurm's accounting)"}


class _FakeExecutor:
    """submitit's executor as the driver uses it, submitting nothing: each job is PREEMPTED and never done."""

    def __init__(self):
        self.submitted = []

    def update_parameters(self, **kwargs):
        pass

    @contextlib.contextmanager
    def batch(self):
        yield

    def submit(self, fn, *args):
        self.submitted.append(_Job(f"{len(self.submitted) + 1}_0", "PREEMPTED"))
        return self.submitted[-1]


class _FinishedJob(_Job):
    def __init__(self, job_id):
        super().__init__(job_id, "COMPLETED")
        self.finished = True

    def result(self):
        return "done", ""


@pytest.mark.timeout(30)
@pytest.mark.parametrize("case", ["held", "held with other settings", "held on a GPU", "gone"])
def test_a_driver_started_again_follows_the_jobs_slurm_still_holds(tmp_path, monkeypatch, case):
    """The login node's sweep died; its jobs are still queued. Run again, it follows them instead of submitting
    each run a second time (a second allocation, only to find the run taken), unless they run other settings."""
    from mbabench.sweep import slurm_executor
    from mbabench.sweep.local import job_for

    executor = _FakeExecutor()
    monkeypatch.setattr(slurm_executor, "make_executor", lambda *a, **k: executor)
    monkeypatch.setattr(slurm_executor, "queued_job_ids", lambda: set() if case == "gone" else {"77_3"})
    monkeypatch.setattr(slurm_executor, "job_handle", lambda out, job_id: _FinishedJob(job_id))
    real_watch = slurm_executor.QueueWatch
    monkeypatch.setattr(slurm_executor, "QueueWatch", lambda: real_watch(after_s=0, ask_every_s=0, squeue=set))
    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out=tmp_path / "r")
    (key,) = plan.runs
    overrides = {"epochs": 9} if case == "held with other settings" else None
    earlier = job_for(key, plan, Path("unused"), "cpu", overrides, fake_trainer.TRAINER).to_json()
    resources = {"cpus": 1, "gpus": 1 if case == "held on a GPU" else 0, "gpu_type": None}  # this sweep's: --device cpu
    slurm_executor.remember_job(plan.folder(key), "77_3", "slurm:earlier", {"job": earlier, "resources": resources})
    if case in ("held with other settings", "held on a GPU"):
        with pytest.raises(MbabenchError, match=r"^1 run\(s\) have a Slurm job of an earlier sweep with other settings .*"
                                                r"\(`scancel 77`\)"):
            _slurm(plan, cluster="slurm", retries=0)
        assert executor.submitted == []
        return
    outcome = _slurm(plan, cluster="slurm", retries=0)
    if case == "held":
        assert executor.submitted == [] and outcome.ran == [key]  # followed to its end, nothing submitted
        assert not (plan.folder(key) / slurm_executor.JOB_FILE).exists()
    else:  # the queue no longer holds it: submitted anew, and the new job remembered until it ends
        assert [j.job_id for j in executor.submitted] == ["1_0"] and list(outcome.failed) == [key]


class _DiedJob(_Job):
    """A job that ended without a result (node lost, SIGKILL): submitit's result() raises."""

    def __init__(self, job_id):
        super().__init__(job_id, "FAILED")
        self.finished = True

    def result(self):
        raise RuntimeError("Job 7 (task: 0) with path ... has not produced any output (state: NODE_FAIL)")


@pytest.mark.timeout(30)
def test_a_job_that_died_while_its_trainer_heart_beats_is_looked_at_again_then_retried(tmp_path, monkeypatch):
    """Seen dead while the run's claim is fresh (the driver noticed within two minutes), the job was reported
    busy and never retried. Now it is looked at again once the claim is stale, then retried."""
    from mbabench.sweep import slurm_executor

    monkeypatch.setattr(S, "STALE_AFTER_S", 0.4)
    monkeypatch.setattr(S, "HEARTBEAT_S", 0.1)
    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out=tmp_path / "r")
    (key,) = plan.runs
    executor = _FakeExecutor()

    def submit(fn, job_json, token, gpu):  # the first job claims the run from another node, then dies
        if not executor.submitted:
            S.mark_running(plan.folder(key), 4242, host="node17", token=token)
            executor.submitted.append(_DiedJob("1_0"))
        else:
            executor.submitted.append(_FinishedJob("2_0"))
        return executor.submitted[-1]

    executor.submit = submit
    monkeypatch.setattr(slurm_executor, "make_executor", lambda *a, **k: executor)
    outcome = _slurm(plan, cluster="local", retries=1)
    assert [j.job_id for j in executor.submitted] == ["1_0", "2_0"] and outcome.ran == [key] and not outcome.busy


def test_a_job_lost_after_its_run_finished_counts_the_run_done(tmp_path, monkeypatch):
    """result.json written, then the job died before submitit's own result: the run is done, not failed."""
    from mbabench.results import RunResult
    from mbabench.sweep import slurm_executor

    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out=tmp_path / "r")
    (key,) = plan.runs
    executor = _FakeExecutor()

    def submit(fn, job_json, token, gpu):
        RunResult(key.task, key.policy, key.profile, 0, 0.5, 0.5, 0.5, 0, 1, 1, 1.0, "test", 1).write(plan.folder(key))
        executor.submitted.append(_DiedJob("1_0"))
        return executor.submitted[-1]

    executor.submit = submit
    monkeypatch.setattr(slurm_executor, "make_executor", lambda *a, **k: executor)
    outcome = _slurm(plan, cluster="local", retries=0)
    assert outcome.ran == [key] and not outcome.failed
