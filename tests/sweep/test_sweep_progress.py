"""What `sweep --dry-run` says about started runs, and the estimate that counts only the epochs left."""

import os
import subprocess
import sys

import pytest

from mbabench import cli
from mbabench import constants as C
from mbabench.io import write_json
from mbabench.results import RunResult, append_evals, append_train_log
from mbabench.sweep import state as S
from mbabench.sweep.plan import estimate, make_plan
from mbabench.sweep.progress import plan_progress


def _started(folder, *, epochs_done, num_epochs, evals=()):
    """A run folder as the trainer leaves it mid-run: config.json, one log row per epoch, its evaluations."""
    folder.mkdir(parents=True, exist_ok=True)
    write_json(folder / C.RUN_CONFIG, {"profile": {"training": {"num_epochs": num_epochs}}})
    append_train_log(folder, [dict(epoch=e, step=10 * e, loss=1.0, loss_action=1.0, loss_object=float("nan"),
                                   lr=1e-4, epoch_time_s=1.0, wall_time_s=float(e)) for e in range(epochs_done)])
    append_evals(folder, [dict(epoch=e, step=10 * e, success_rate=r, n_episodes=20, mean_return=0.0, top5_so_far=r,
                               eval_time_s=1.0, protocol="mbabench", val_action_mse=0.1) for e, r in evals])


def _dead_pid():
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


@pytest.fixture
def study_folder(tmp_path):
    """Four runs: one done (400 s), one running at 30/40 epochs, one interrupted at 10/40, one never started."""
    plan = make_plan(tasks="metaworld/reach,metaworld/push", policies="dp3,dp3_mba", seeds="0", out=tmp_path / "r")
    done, running, interrupted, _ = plan.runs  # reach/dp3, reach/dp3_mba, push/dp3, push/dp3_mba
    RunResult(done.task, done.policy, done.profile, 0, .5, .5, .5, 0, 1, 40, 400.0, "t", 1).write(plan.folder(done))
    _started(plan.folder(running), epochs_done=30, num_epochs=40, evals=[(0, 0.0), (16, 0.35)])
    S.mark_running(plan.folder(running), os.getpid())
    _started(plan.folder(interrupted), epochs_done=10, num_epochs=40)
    S.mark_running(plan.folder(interrupted), _dead_pid())
    return plan


def test_progress_reads_state_epochs_and_last_evaluation(study_folder):
    rows = {str(p.key): p for p in plan_progress(study_folder.runs, study_folder.out)}
    assert [p.status for p in rows.values()] == ["done", "running", "interrupted", "pending"]
    running = rows["metaworld/reach/dp3_mba/smoke/seed0"]
    assert (running.epochs_done, running.num_epochs, running.last_eval) == (30, 40, (16, 0.35))
    assert running.owner == f"{os.getpid()}@{S.hostname()}" and running.fraction_done == 0.75
    assert rows["metaworld/push/dp3/smoke/seed0"].fraction_done == 0.25
    assert rows["metaworld/push/dp3_mba/smoke/seed0"].fraction_done == 0.0


def test_estimate_counts_only_the_epochs_left(study_folder):
    est = estimate(study_folder, workers=1)
    # Every run is measured by the one finished run (400 s): (0.25 + 0.75 + 1) x 400 s left.
    assert est.runs_todo == 3
    assert est.wall_seconds == pytest.approx(800.0)
    assert "only the epochs left of 2 started run(s)" in est.basis


def test_dry_run_lists_started_runs(monkeypatch, capsys, study_folder):
    monkeypatch.setenv("COLUMNS", "200")
    monkeypatch.setattr(sys, "argv", ["mbabench", "sweep", "--tasks", "metaworld/reach,metaworld/push", "--policies",
                                      "dp3,dp3_mba", "--seeds", "0", "--profile", "smoke", "--dry-run", "--out", str(study_folder.out)])
    cli.main()
    out = capsys.readouterr().out
    assert "4 runs planned, 3 to do" in out
    assert "metaworld/reach/dp3_mba/smoke/seed0" in out and "30/40" in out and "35% at epoch 16" in out
    assert "metaworld/push/dp3/smoke/seed0" in out and "interrupted: resumes from its checkpoint" in out
    assert "metaworld/push/dp3_mba/smoke/seed0" not in out  # never started: counted, not listed


def test_dry_run_estimates_at_the_runs_in_flight(monkeypatch, capsys, study_folder):
    """Two sweeps (one per core) run the plan: the dry run also gives the time left at two runs at a time."""
    _, _, interrupted, _ = study_folder.runs
    S.mark_running(study_folder.folder(interrupted), os.getpid())  # now a second run in flight
    monkeypatch.setenv("COLUMNS", "250")
    monkeypatch.setattr(sys, "argv", ["mbabench", "sweep", "--tasks", "metaworld/reach,metaworld/push", "--policies",
                                      "dp3,dp3_mba", "--seeds", "0", "--profile", "smoke", "--dry-run", "--out", str(study_folder.out)])
    cli.main()
    out = " ".join(capsys.readouterr().out.split())
    # 800 s left over 3 runs: 0.22 h one at a time, 2 waves of 266.7 s = 0.15 h at two at a time
    assert "time estimate: 0.22 h on 1 worker(s); 0.15 h at the 2 runs in flight now," in out
