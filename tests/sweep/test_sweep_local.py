"""The local executor on real worker processes running a fake trainer: retries, failures, resume after kill -9."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import fake_trainer
import pytest
from rich.console import Console

from mbabench.sweep import state as S
from mbabench.sweep.local import run_local
from mbabench.sweep.plan import make_plan

QUIET = Console(file=open(os.devnull, "w"))


@pytest.fixture(autouse=True)
def _workers_import_the_fake(monkeypatch):
    fake_trainer.importable_in_workers(monkeypatch)


def _run(plan, **kw):
    kw.setdefault("retries", 0)
    return run_local(plan, demos=Path("unused"), trainer=fake_trainer.TRAINER, console=QUIET, poll_s=0.05, **kw)


def test_failures_are_retried_then_recorded_and_retried_next_invocation(tmp_path):
    plan = make_plan(tasks="metaworld/reach,metaworld/push", policies="dp3", seeds="0", out=tmp_path)
    reach, push = plan.runs
    # push fails twice; with 1 retry the first invocation gives up on it, reach needs its retry.
    overrides = {"fail_times": 1}
    (plan.folder(push)).mkdir(parents=True)
    (plan.folder(push) / "fake_attempts").write_text("-1")  # two failures to go for push
    outcome = _run(plan, workers=2, retries=1, overrides=overrides)
    assert outcome.ran == [reach] and list(outcome.failed) == [push]
    assert outcome.failed[push] == "RuntimeError: injected failure on attempt 1"
    st = S.read_state(plan.folder(push))
    assert (st.status, st.attempts, st.error) == ("failed", 2, "RuntimeError: injected failure on attempt 1")
    assert S.read_state(plan.folder(reach)).attempts == 2
    assert "Traceback" in (plan.folder(push) / S.WORKER_LOG).read_text()
    # The same command again: the failed run gets fresh attempts, the done one is left alone.
    outcome = _run(plan, workers=2, retries=1, overrides=overrides)
    assert outcome.ran == [push] and outcome.done == [reach] and outcome.ok
    assert (plan.folder(reach) / "fake_attempts").read_text() == "2"  # not rerun
    assert S.read_state(plan.folder(push)).attempts == 3


def test_a_worker_that_finds_its_run_held_by_another_trainer_costs_no_attempt(tmp_path):
    """A `train` started by hand can take the run's lock between the sweep's look and its worker's: the worker
    exits 75 (busy). The run is watched and started again once free, not failed (with --retries 0 it was)."""
    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out=tmp_path)
    outcome = _run(plan, overrides={"busy_times": 1})
    assert outcome.ok and outcome.ran == list(plan.runs)
    assert (plan.folder(plan.runs[0]) / "fake_attempts").read_text() == "2"


def test_each_concurrent_run_gets_one_of_the_gpus_the_sweep_was_given(tmp_path, monkeypatch):
    """A scheduler's allocation (CUDA_VISIBLE_DEVICES=4,6) is what the runs share, never GPUs 0 and 1."""
    from mbabench.sweep import local

    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "4, 6")
    monkeypatch.setattr(local, "_gpu_count", lambda: 2)
    assert local.gpu_ids() == ["4", "6"]
    monkeypatch.setattr(local, "_gpu_count", lambda: 1)  # CUDA stops at the first entry it cannot use
    assert local.gpu_ids() == ["4"]
    monkeypatch.delenv("CUDA_VISIBLE_DEVICES")
    monkeypatch.setattr(local, "_gpu_count", lambda: 2)
    assert local.gpu_ids() == ["0", "1"]

    monkeypatch.setattr(local, "gpu_ids", lambda: ["4", "6"])
    plan = make_plan(tasks="metaworld/reach,metaworld/push,metaworld/pick-place", policies="dp3", seeds="0", out=tmp_path)
    console = Console(file=open(os.devnull, "w"), record=True)
    outcome = run_local(plan, demos=Path("unused"), trainer=fake_trainer.TRAINER, console=console, poll_s=0.05,
                        workers=3, overrides={"sleep": 0.3})
    assert outcome.ok
    seen = [json.loads((plan.folder(k) / "fake_env.json").read_text())["CUDA_VISIBLE_DEVICES"] for k in plan.runs]
    assert seen == ["4", "6", "4"]  # the third worker shares the first GPU, and the sweep says so
    assert "3 workers share 2 GPU(s)" in console.export_text()
    cpu = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out=tmp_path / "cpu")
    run_local(cpu, demos=Path("unused"), trainer=fake_trainer.TRAINER, console=QUIET, poll_s=0.05, device="cpu")
    assert json.loads((cpu.folder(cpu.runs[0]) / "fake_env.json").read_text())["CUDA_VISIBLE_DEVICES"] is None


def test_user_errors_are_recorded_as_their_one_line_message(tmp_path):
    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out=tmp_path)
    outcome = _run(plan, overrides={"user_error": "demo store data/metaworld/reach.zarr is missing"})
    assert outcome.failed[plan.runs[0]] == "error: demo store data/metaworld/reach.zarr is missing"


DRIVER = textwrap.dedent("""
    import json, os, sys
    from pathlib import Path
    from rich.console import Console
    from mbabench.sweep.local import run_local
    from mbabench.sweep.plan import make_plan
    out, overrides = sys.argv[1], json.loads(sys.argv[2])
    plan = make_plan(tasks="metaworld/reach,metaworld/push", policies="dp3", seeds="0,1", out=out)
    run_local(plan, demos=Path("unused"), workers=2, retries=0, trainer="fake_trainer:train_run",
              overrides=overrides, console=Console(file=open(os.devnull, "w")), poll_s=0.05)
""")


def test_kill_9_mid_sweep_then_same_command_completes_each_run_once(tmp_path):
    script = tmp_path / "driver.py"
    script.write_text(DRIVER)
    out = tmp_path / "results"
    overrides = json.dumps({"epochs": 6, "sleep": 0.4})
    driver = subprocess.Popen([sys.executable, str(script), str(out), overrides])
    first = out / "metaworld" / "reach" / "dp3" / "smoke" / "seed0"
    deadline = time.time() + 60
    while not ((first / "fake_epochs").exists() and len((first / "fake_epochs").read_text().split()) >= 2):
        assert time.time() < deadline and driver.poll() is None, "the sweep never got going"
        time.sleep(0.05)
    worker_pid = S.read_state(first).pid
    driver.send_signal(signal.SIGKILL)
    driver.wait()
    # The workers die with the sweep (parent-death signal), leaving stale "running" states.
    deadline = time.time() + 20
    while S._pid_alive(worker_pid):
        assert time.time() < deadline, "worker outlived the killed sweep"
        time.sleep(0.05)
    assert not (first / "result.json").exists()
    assert S.read_state(first).stale
    subprocess.run([sys.executable, str(script), str(out), overrides], check=True, timeout=120)
    results = sorted(out.rglob("result.json"))
    assert len(results) == 4  # exactly one result per run
    epochs = [int(e) for e in (first / "fake_epochs").read_text().split()]
    assert sorted(set(epochs)) == list(range(6))
    # Resumed from its checkpoint, not restarted: epoch 0 trained once; at most the epoch in flight at
    # the kill (logged, checkpoint not yet written) is trained twice.
    assert epochs.count(0) == 1 and len(epochs) <= 7
    assert S.read_state(first).attempts == 2


def test_a_sweep_with_other_settings_does_not_count_runs_made_with_the_old_ones(tmp_path, monkeypatch, capsys):
    """Run folders are named without the --set values: `--set mba.fusion=official` into the same --out
    used to report the default-setting runs as its own finished results."""
    import sys

    from mbabench import cli
    from mbabench.errors import MbabenchError
    from mbabench.io import write_json
    from mbabench.profiles import profile_to_dict, task_profile
    from mbabench.sweep import run_sweep
    from mbabench.tasks import get_task

    made_with = {"training.num_epochs": "3"}
    plan = make_plan(tasks="metaworld/reach", policies="dp3_mba", seeds="0", profile="smoke", out=tmp_path / "r")
    key = plan.runs[0]
    folder = fake_trainer.train_run(key.task, key.policy, key.seed, key.profile, out=plan.out)
    write_json(folder / "config.json", {"profile": profile_to_dict(task_profile(get_task(key.task), "smoke", made_with))})
    same = run_sweep(plan, demos=tmp_path, generate=False, overrides=made_with, console=QUIET)
    assert same.done == [key] and same.ran == []
    with pytest.raises(MbabenchError, match=r"1 run\(s\) under .* were made with other settings than this sweep's "
                                            r"\(e.g. metaworld/reach/dp3_mba/smoke/seed0: mba.fusion: 'paper' -> 'official'\)"):
        run_sweep(plan, demos=tmp_path, generate=False, overrides={**made_with, "mba.fusion": "official"}, console=QUIET)
    monkeypatch.setattr(sys, "argv", ["mbabench", "sweep", "--tasks", key.task, "--policies", key.policy, "--seeds", "0",
                                      "--profile", "smoke", "--out", str(plan.out), "--set", "training.num_epochs=4", "--dry-run"])
    with pytest.raises(SystemExit) as exit_:
        cli.main()
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and "training.num_epochs: 3 -> 4" in err and len(err.strip().splitlines()) == 1


def test_workers_import_the_drivers_package_not_a_copy_in_the_working_directory(tmp_path, monkeypatch):
    """A sweep started in a folder holding another mbabench (a second checkout) must not train with it."""
    decoy = tmp_path / "elsewhere" / "mbabench"
    decoy.mkdir(parents=True)
    (decoy / "__init__.py").write_text("raise ImportError('the decoy mbabench in the working directory was imported')\n")
    monkeypatch.chdir(decoy.parent)
    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out=tmp_path / "out")
    outcome = _run(plan, retries=0)
    assert outcome.ok and outcome.ran == list(plan.runs), (plan.folder(plan.runs[0]) / S.WORKER_LOG).read_text()


def _held_by_hand(tmp_path, linger_s: float = 0.0):
    """A one-run plan whose run folder a process holds with the trainer's lock (a `train` started by hand),
    until the file `release` appears (then `linger_s` more). -> (plan, key, folder, release, holder)."""
    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out=tmp_path)
    (key,) = plan.runs
    folder = plan.folder(key)
    folder.mkdir(parents=True)
    release = tmp_path / "release"
    code = ("import os, sys, time; from mbabench.run_lock import one_trainer\n"
            "with one_trainer(sys.argv[1]):\n    print('held', flush=True)\n"
            f"    while not os.path.exists(sys.argv[2]): time.sleep(0.01)\n    time.sleep({linger_s})")
    holder = subprocess.Popen([sys.executable, "-c", code, str(folder), str(release)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    return plan, key, folder, release, holder


def _sweep_beside(plan, holder, monkeypatch, when_refused) -> tuple:
    """Run the plan while `holder` holds its run; `when_refused()` when the sweep is refused a start (the run
    held). -> (outcome, starts asked for)."""
    from mbabench.sweep import local

    spawns, spawn = [], local.LocalExecutor._spawn

    def watched(self, *args):
        spawns.append(1)
        run = spawn(self, *args)
        if run is None:
            when_refused()
        return run

    monkeypatch.setattr(local.LocalExecutor, "_spawn", watched)
    try:
        return _run(plan), len(spawns)
    finally:
        holder.kill()
        holder.wait()


def test_a_run_trained_by_hand_is_waited_for_not_retried_at_every_poll(tmp_path, monkeypatch):
    """A `mbabench train` started by hand holds the run's lock but writes no sweep state: the sweep leaves
    the run alone until the trainer lets go, then runs it, without asking to start it at every poll."""
    plan, key, folder, release, holder = _held_by_hand(tmp_path, linger_s=0.5)
    # the trainer ends half a second (about 10 polls) after the sweep was refused
    outcome, spawns = _sweep_beside(plan, holder, monkeypatch, release.touch)
    assert outcome.ran == [key] and outcome.ok
    assert spawns == 2  # refused once while held, started once the holder was gone


def test_a_failed_runs_line_is_one_line_in_a_log_file(tmp_path):
    """Sweeps run under nohup or sbatch write to a file, where rich wraps at 80 columns: the failure line,
    with its log's path, must stay one line for grep."""
    import io

    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out=tmp_path / ("deep" * 20))
    buf = io.StringIO()
    why = "a user error whose message is long enough to be wrapped at eighty columns by rich"
    outcome = run_local(plan, demos=Path("unused"), trainer=fake_trainer.TRAINER, poll_s=0.05, retries=0,
                        overrides={"user_error": why}, console=Console(file=buf, width=80))
    assert not outcome.ok
    (line,) = [ln for ln in buf.getvalue().splitlines() if ln.startswith("failed")]
    assert why in line and str(plan.folder(plan.runs[0]) / S.WORKER_LOG) in line


def test_a_run_another_trainer_finished_with_other_settings_is_not_counted_as_this_sweeps(tmp_path, monkeypatch):
    """The sweep compares settings when it starts; a run it then waited on was finished by a hand-started
    `train` with another `--set`. Counting it done would report the other settings as this sweep's."""
    from mbabench.io import write_json
    from mbabench.profiles import profile_to_dict, task_profile
    from mbabench.tasks import get_task

    plan, key, folder, release, holder = _held_by_hand(tmp_path)

    def finish_elsewhere():  # held: the other trainer finishes the run, with another learning rate
        other = task_profile(get_task(key.task), key.profile, {"training.lr": "0.001"})
        write_json(folder / "config.json", {"task": key.task, "policy": key.policy, "profile": profile_to_dict(other)})
        fake_trainer.RunResult(key.task, key.policy, key.profile, 0, 0.5, 0.5, 0.5, 0, 1, 1, 1.0, "test", 1).write(folder)
        release.touch()

    outcome, _ = _sweep_beside(plan, holder, monkeypatch, finish_elsewhere)
    assert not outcome.done and not outcome.ran
    assert outcome.failed[key].startswith("finished by another sweep or trainer with other settings (training.lr: ")
