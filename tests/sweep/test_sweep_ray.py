"""The Ray executor on the smoke profile with the real trainer, on a local 2-CPU Ray instance."""

import os
import shutil
import tempfile
import time

import pytest
from rich.console import Console
from synthetic_demos import write_store_like

from mbabench.results import RunResult, read_table
from mbabench.sweep import state as S
from mbabench.sweep.plan import make_plan

QUIET = Console(file=open(os.devnull, "w"))


@pytest.fixture
def local_ray(monkeypatch):
    ray = pytest.importorskip("ray")  # only this fixture needs Ray; the other tests here run without it
    monkeypatch.setenv("RAY_AUTH_MODE", "disabled")
    temp = tempfile.mkdtemp(prefix="mbr", dir="/tmp")  # short: Ray's socket paths must fit in 107 bytes
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _temp_dir=temp)
    yield
    ray.shutdown()
    shutil.rmtree(temp, ignore_errors=True)


@pytest.mark.slow
def test_ray_runs_the_smoke_plan_into_the_same_layout(tmp_path, local_ray):
    from mbabench.sweep.ray_executor import run_ray

    data = tmp_path / "data"
    write_store_like(data, "metaworld/reach")
    # The smoke profile, shortened further (1 epoch, 1 evaluation episode of 8 steps) to keep the test fast.
    overrides = {"training.num_epochs": "1", "eval.episodes": "1", "eval.max_steps": "8"}
    plan = make_plan(tasks="metaworld/reach", policies="dp3_mba", seeds="0", profile="smoke",
                     out=tmp_path / "results", overrides=overrides)
    outcome = run_ray(plan, demos=data, retries=0, device="cpu", overrides=overrides, console=QUIET)
    assert outcome.ok and sorted(outcome.ran, key=str) == sorted(plan.runs, key=str)
    for key in plan.runs:
        folder = plan.folder(key)
        assert RunResult.read(folder).policy == key.policy
        assert len(read_table(folder, "evals.parquet")) >= 1
        st = S.read_state(folder)
        assert (st.status, st.attempts) == ("done", 1)
    again = run_ray(plan, demos=data, retries=0, device="cpu", overrides=overrides, console=QUIET)
    assert again.ran == [] and again.done == list(plan.runs)  # nothing is rerun


def test_missing_ray_is_a_one_line_install_hint(monkeypatch):
    import builtins

    from mbabench.errors import MbabenchError
    from mbabench.sweep import ray_executor

    real_import = builtins.__import__

    def no_ray(name, *a, **k):
        if name == "ray":
            raise ImportError("No module named 'ray'")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(MbabenchError, match=r"pip install 'mbabench\[ray\]'"):
        ray_executor._import_ray()


# ------------------------------------------------ one Ray task's body, run in this process (no cluster)
def _job(tmp_path, monkeypatch, overrides=None):
    import fake_trainer

    from mbabench.sweep.local import job_for

    fake_trainer.importable_in_workers(monkeypatch)
    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out=tmp_path / "results")
    return plan, job_for(plan.runs[0], plan, tmp_path / "data", "auto", overrides, fake_trainer.TRAINER)


def test_a_task_without_gpus_hides_them_from_its_run(tmp_path, monkeypatch):
    """Ray leaves every GPU visible to a num_gpus=0 task: `--gpus-per-run 0` would put all runs on cuda:0."""
    import json

    from mbabench.sweep.ray_executor import run_attempt

    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "0,1")  # what Ray gave the task
    for gpu, seen in ((True, "0,1"), (False, "")):
        plan, job = _job(tmp_path / str(gpu), monkeypatch)
        assert run_attempt(job.to_json(), "t1", gpu=gpu) == ("done", "")
        assert json.loads((plan.folder(plan.runs[0]) / "fake_env.json").read_text())["CUDA_VISIBLE_DEVICES"] == seen


def test_a_task_whose_run_another_trainer_holds_reports_it_busy_not_failed(tmp_path, monkeypatch):
    from mbabench.sweep.ray_executor import run_attempt

    plan, job = _job(tmp_path, monkeypatch, {"busy_times": 1})
    status, error = run_attempt(job.to_json(), "t1")
    assert status == "running" and "is being trained by another process" in error  # the driver's "busy"
    assert run_attempt(job.to_json(), "t2") == ("done", "")


def test_a_cancelled_task_stops_its_run_and_records_it(tmp_path, monkeypatch):
    """Ray reuses its worker processes: a cancelled attempt left "running" under a live pid would block
    the run until that worker exits. It is recorded, and the next sweep resumes it."""
    from mbabench.sweep import local, ray_executor

    plan, job = _job(tmp_path, monkeypatch, {"epochs": 50, "sleep": 0.2})
    folder = plan.folder(plan.runs[0])
    children = []
    real_popen = local.subprocess.Popen  # the worker is started by local.start_worker
    monkeypatch.setattr(local.subprocess, "Popen", lambda *a, **k: children.append(real_popen(*a, **k)) or children[-1])
    ticks = iter(range(3))

    def sleep(seconds):  # three polls, then Ray's cancellation arrives
        if next(ticks, None) is None:
            raise KeyboardInterrupt

    import types

    monkeypatch.setattr(ray_executor, "time", types.SimpleNamespace(sleep=sleep, strftime=time.strftime, monotonic=time.monotonic))  # this module only
    try:
        with pytest.raises(KeyboardInterrupt):
            ray_executor.run_attempt(job.to_json(), "t1")
        assert children[0].poll() is not None  # the trainer was stopped
    finally:
        for child in children:
            child.kill()
            child.wait()
    st = S.read_state(folder)
    assert (st.status, st.error) == ("failed", "attempt cancelled: the sweep was stopped")


def test_a_dead_tasks_report_releases_only_the_attempt_it_owned(tmp_path):
    """The driver records a task that died, but never over another sweep's live attempt of the run."""
    S.mark_running(tmp_path, 1, host="node-b", token="theirs")  # a live attempt on another node
    assert S.release(tmp_path, "ours", "ray task died: RayTaskError") == "not ours"
    assert S.read_state(tmp_path).status == "running"
    # its own task died, but its trainer still heart-beats (a node Ray lost, the storage did not): not yet
    assert S.release(tmp_path, "theirs", "ray task died: RayTaskError") == "alive"
    assert S.read_state(tmp_path).status == "running"
    stamp = time.time() - 2 * S.STALE_AFTER_S  # the heartbeats stopped
    os.utime(tmp_path / S.STATE_FILE, (stamp, stamp))
    assert S.release(tmp_path, "theirs", "ray task died: RayTaskError") == "released"
    assert (S.read_state(tmp_path).status, S.read_state(tmp_path).error) == ("failed", "ray task died: RayTaskError")


def test_jobs_carry_absolute_folders_and_the_drivers_environment(tmp_path, monkeypatch):
    """Ray workers start in `ray start`'s directory and environment, not the driver's."""
    from mbabench.sweep.local import job_for
    from mbabench.sweep.ray_executor import forwarded_env

    monkeypatch.chdir(tmp_path)
    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out="results")
    job = job_for(plan.runs[0], plan, "data", "auto", None, None)
    assert (job.out, job.demos) == (str(tmp_path / "results"), str(tmp_path / "data"))
    (tmp_path / "storage").mkdir()
    (tmp_path / "shared").symlink_to(tmp_path / "storage")  # /shared, a link on the login node only
    linked = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out="shared/results")
    job = job_for(linked.runs[0], linked, "shared/data", "auto", None, None)
    assert (job.out, job.demos) == (str(tmp_path / "shared" / "results"), str(tmp_path / "shared" / "data"))
    env = {"WANDB_API_KEY": "k", "MUJOCO_GL": "egl", "VK_ICD_FILENAMES": "/x.json", "HOME": "/root", "OMP_NUM_THREADS": "8"}
    assert forwarded_env(env) == {"WANDB_API_KEY": "k", "MUJOCO_GL": "egl", "VK_ICD_FILENAMES": "/x.json"}


def test_gpus_per_run_above_one_is_refused(tmp_path):
    from mbabench.errors import MbabenchError
    from mbabench.sweep import run_sweep

    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out=tmp_path)
    with pytest.raises(MbabenchError, match="--gpus-per-run must be between 0 and 1"):
        run_sweep(plan, executor="ray", gpus_per_run=2, demos=tmp_path, generate=False)
