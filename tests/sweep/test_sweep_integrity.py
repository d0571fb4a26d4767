"""A sweep killed in the worst moments: during a run's epoch-0 evaluation (before its first
checkpoint), and after a worker wrote result.json but before the sweep recorded it."""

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
import slow_eval_trainer
from rich.console import Console
from synthetic_demos import write_store_like

from mbabench import constants as C
from mbabench import results
from mbabench.errors import MbabenchError
from mbabench.sweep import run_sweep
from mbabench.sweep import state as S
from mbabench.sweep.plan import make_plan, parse_seeds

QUIET = Console(file=open(os.devnull, "w"))
SMOKE = {"training.num_epochs": "2", "eval.episodes": "1", "eval.max_steps": "8"}

DRIVER = textwrap.dedent("""
    import json, os, sys
    from pathlib import Path
    from rich.console import Console
    from mbabench.sweep import run_sweep
    from mbabench.sweep.plan import make_plan
    out, demos, overrides = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", out=out, overrides=overrides)
    outcome = run_sweep(plan, demos=Path(demos), generate=False, workers=1, retries=0, device="cpu", overrides=overrides,
                        trainer="slow_eval_trainer:train_run", console=Console(file=open(os.devnull, "w")))
    sys.exit(0 if outcome.ok else 1)
""")


@pytest.fixture(autouse=True)
def _workers_import_the_test_trainers(monkeypatch):
    fake_trainer.importable_in_workers(monkeypatch)
    assert slow_eval_trainer.TRAINER


def test_sigkill_between_the_first_log_row_and_the_first_checkpoint_duplicates_no_row(tmp_path):
    demos = tmp_path / "data"
    write_store_like(demos, "metaworld/reach", episodes=3, length=24)
    script = tmp_path / "driver.py"
    script.write_text(DRIVER)
    out = tmp_path / "results"
    args = [sys.executable, str(script), str(out), str(demos), json.dumps(SMOKE)]
    folder = results.run_dir(out, "metaworld/reach", "dp3", "smoke", 0)
    driver = subprocess.Popen(args, env={**os.environ, "SLOW_EVAL_S": "120"}, start_new_session=True)
    deadline = time.time() + 240
    while not (folder / C.RUN_TRAIN_LOG).exists():
        assert time.time() < deadline and driver.poll() is None, "the run never logged its first epoch"
        time.sleep(0.05)
    time.sleep(0.5)
    assert not (folder / C.RUN_CHECKPOINT).exists()  # inside the epoch-0 evaluation
    os.killpg(driver.pid, signal.SIGKILL)  # the sweep and its worker, as a Ctrl-\\ or an OOM kill of the group
    driver.wait()
    assert results.read_table(folder, C.RUN_TRAIN_LOG)["epoch"].tolist() == [0]
    subprocess.run(args, check=True, timeout=300, env={**os.environ, "SLOW_EVAL_S": "0"})
    assert len(list(out.rglob(C.RUN_RESULT))) == 1
    assert results.read_table(folder, C.RUN_TRAIN_LOG)["epoch"].tolist() == [0, 1]
    assert results.read_table(folder, C.RUN_EVALS)["epoch"].tolist() == [0, 1]
    assert sorted(set(results.read_table(folder, C.RUN_EPISODES)["epoch"])) == [0, 1]
    assert S.read_state(folder).status == "done"


def _dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def test_a_result_the_killed_sweep_never_recorded_is_recorded_by_the_next(tmp_path):
    out = tmp_path / "results"
    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0,1", out=out)
    done, gone = (plan.folder(k) for k in plan.runs)
    for folder in (done, gone):
        folder.mkdir(parents=True)
    S.mark_running(done, _dead_pid())  # the worker finished and exited, the sweep died before mark_finished
    results.RunResult(task="metaworld/reach", policy="dp3", profile="smoke", seed=0, top5_success=0.5, final_success=0.5,
                      best_success=0.5, best_epoch=0, n_evals=1, epochs=1, wall_time_s=1.0, code_version="x",
                      suite_version=1).write(done)
    S.write_state(gone, S.RunState(status="done", attempts=1))  # its result.json was deleted by hand
    assert json.loads((done / S.STATE_FILE).read_text())["status"] == "running"
    write_store_like(tmp_path / "data", "metaworld/reach", episodes=2, length=20)  # the re-run's (unread) demos
    run_sweep(plan, demos=tmp_path / "data", generate=False, retries=0, trainer=fake_trainer.TRAINER,
              overrides={"epochs": 1}, console=QUIET)
    raw = json.loads((done / S.STATE_FILE).read_text())
    assert raw["status"] == "done" and raw["pid"] is None and raw["finished_at"] is not None
    # "done" without a result.json is reconciled to not done, then re-run: the trainer ran it once more
    assert (gone / "fake_attempts").read_text() == "1" and (gone / C.RUN_RESULT).exists()
    assert S.read_state(gone).status == "done" and S.read_state(gone).attempts == 2
    assert not (done / "fake_attempts").exists()  # the finished one is recorded, never re-trained


def test_reconcile_leaves_consistent_states_alone(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    S.mark_running(folder, os.getpid())  # a live owner
    before = (folder / S.STATE_FILE).read_text()
    assert S.reconcile(folder).status == "running" and (folder / S.STATE_FILE).read_text() == before


def test_a_reversed_seed_range_says_so():
    with pytest.raises(MbabenchError, match=r"bad seed range '2-0': it ends below its start \(write 0-2\)"):
        parse_seeds("2-0")
    assert parse_seeds("0-2") == [0, 1, 2]
