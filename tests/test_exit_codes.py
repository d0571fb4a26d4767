"""The exit-status contract of docs/exit-codes.md, verb by verb: 0 done, 1 the work failed (a sweep with
a failed run), 2 bad input, 75 busy (another process holds the work), 130 interrupted (with one line
saying what to do next).

Each verb has a row: a cheap invocation that finishes (0), a bad input (2), and the library call a
Ctrl-C interrupts (130, raised in-process). A real SIGINT to a training subprocess checks the same."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import warnings

import pytest
import torch
from cli_main import assert_one_line_error, run_main

from mbabench import cli
from mbabench import constants as C

FAST = {"training.num_epochs": "1", "eval.episodes": "1", "eval.max_steps": "8"}
RESUME_HINT = "run the same command again to continue from its last checkpoint"


def _toy_run(tmp_path, toy_demos):
    from mbabench.train import train_run

    return train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path / "runs", demos=toy_demos,
                     overrides=FAST, progress=False)


def _verbs() -> set[str]:
    top = {c.name or c.callback.__name__ for c in cli.app.registered_commands}
    return top | {f"bench {c.name}" for c in cli.bench_app.registered_commands}


# verb -> (arguments, the one-line message)
BAD_INPUT = {
    "tasks": (["tasks", "--suite", "nosuchsuite"], "nosuchsuite"),
    "generate-demos": (["generate-demos", "--episodes", "1"], "give --suite or --tasks"),
    "train-expert": (["train-expert", "--task", "metaworld/reach"], "is scripted and needs no training"),
    "eval-expert": (["eval-expert", "--task", "metaworld/reach", "--episodes", "0"], "--episodes must be positive"),
    "train": (["train", "--task", "metaworld/reach", "--policy", "dp4"], "dp4"),
    "eval": (["eval", "--run", "{tmp}/no-run"], "no-run"),
    "bench demos": (["bench", "demos", "--tasks", "adroit/door"], "MetaWorld tasks only"),
    "bench policy": (["bench", "policy", "--config", "smoke", "--batch", "-1", "--device", "cpu"], "--batch must be at least 1"),
    "bench train": (["bench", "train", "--steps", "0", "--demos", "{tmp}"], "must be >= 1"),
    "bench eval": (["bench", "eval", "--run", "{tmp}", "--episodes", "1"], "no checkpoint.pt"),
    "sweep": (["sweep", "--tasks", "metaworld/reach", "--executor", "kubernetes"], "unknown executor 'kubernetes'"),
    "report": (["report", "--paper-only", "--format", "pdf"], "unknown format 'pdf'"),
    "export-demos": (["export-demos", "--tasks", "metaworld/reach", "--format", "hdf5", "--out", "{tmp}/x"],
                     "unknown --format 'hdf5'"),
    "policies": (["policies", "--profile", "huge"], "huge"),
    "import-demos": (["import-demos", "--from", "{tmp}", "--task", "metaworld/reach", "--format", "hdf5"],
                     "unknown --format 'hdf5'"),
}

# verb -> (arguments that pass validation, the library function the CLI calls: Ctrl-C lands there)
INTERRUPTED = {
    "tasks": (["tasks"], "mbabench.tasks.select_tasks"),
    "generate-demos": (["generate-demos", "--tasks", "metaworld/reach", "--out", "{tmp}"], "mbabench.demos.generate.generate"),
    "train-expert": (["train-expert", "--task", "adroit/door", "--out", "{tmp}"], "mbabench.experts.train_expert"),
    "eval-expert": (["eval-expert", "--task", "metaworld/reach"], "mbabench.expert_eval.evaluate_expert"),
    "train": (["train", "--task", "metaworld/reach", "--policy", "dp3", "--out", "{tmp}"], "mbabench.train.train_run"),
    "eval": (["eval", "--run", "{tmp}"], "mbabench.evaluate.evaluate_run"),
    "bench demos": (["bench", "demos"], "mbabench.bench.demos.bench_demos"),
    "bench policy": (["bench", "policy", "--device", "cpu"], "mbabench.bench.policy.bench_policy"),
    "bench train": (["bench", "train"], "mbabench.bench.train.bench_train"),
    "bench eval": (["bench", "eval", "--run", "{tmp}"], "mbabench.bench.eval.bench_eval"),
    "sweep": (["sweep", "--tasks", "metaworld/reach", "--out", "{tmp}"], "mbabench.sweep.run_grids"),
    "report": (["report", "--paper-only", "--out", "{tmp}"], "mbabench.report.build"),
    "export-demos": (["export-demos", "--tasks", "metaworld/reach", "--out", "{tmp}/x"],
                     "mbabench.demos.lerobot.export_tasks"),
    "policies": (["policies", "--profile", "smoke"], "mbabench.catalog.list_policies"),
    "import-demos": (["import-demos", "--from", "{tmp}", "--task", "metaworld/reach", "--out", "{tmp}/d"],
                     "mbabench.demos.lerobot.import_into"),
}


def _done_args(verb, tmp_path, toy_demos) -> list[str]:
    """A real, cheap invocation of `verb` that finishes its work."""
    out = str(tmp_path / "out")
    run = str(_toy_run(tmp_path, toy_demos)) if verb in ("eval", "bench eval", "train") else ""
    return {
        "tasks": ["tasks", "--suite", "adroit"],
        "generate-demos": ["generate-demos", "--tasks", "metaworld/reach", "--episodes", "1", "--out", out],
        "eval-expert": ["eval-expert", "--task", "metaworld/reach", "--episodes", "1", "--out", f"{out}/e.parquet"],
        "train": ["train", "--task", "metaworld/drawer-open", "--policy", "dp3", "--profile", "smoke", "--out",
                  str(tmp_path / "runs"), "--demos", str(toy_demos), "--no-progress",  # the finished run, resumed
                  *(f"--set={k}={v}" for k, v in FAST.items())],
        "eval": ["eval", "--run", run, "--episodes", "1", "--device", "cpu"],
        "bench demos": ["bench", "demos", "--tasks", "metaworld/reach", "--steps", "1", "--baseline-steps", "1"],
        "bench policy": ["bench", "policy", "--config", "smoke", "--device", "cpu", "--repeats", "1", "--out",
                         f"{out}/p.json"],
        "bench train": ["bench", "train", "--task", "metaworld/drawer-open", "--policies", "dp3", "--profile", "smoke",
                        "--steps", "1", "--episodes", "1", "--demos", str(toy_demos), "--device", "cpu",
                        "--set", "eval.max_steps=8", "--out", f"{out}/t.json"],
        "bench eval": ["bench", "eval", "--run", run, "--episodes", "1", "--modes", "batched", "--device", "cpu",
                       "--out", f"{out}/e.json"],
        "sweep": ["sweep", "--tasks", "metaworld/reach", "--policies", "dp3", "--seeds", "0", "--out", out, "--dry-run"],
        "report": ["report", "--paper-only", "--format", "csv", "--out", out],
        "export-demos": ["export-demos", "--tasks", "metaworld/drawer-open", "--demos", str(toy_demos), "--out", out],
        "policies": ["policies", "--profile", "smoke"],
        "import-demos": ["import-demos", "--from", _exported(toy_demos, tmp_path), "--task", "metaworld/drawer-open",
                         "--policies", "dp", "--out", out],
    }[verb]


def _exported(toy_demos, tmp_path) -> str:
    """A store with the task's real shapes as a LeRobotDataset, for import-demos to read back."""
    from mbabench.demos.lerobot import export_tasks
    from mbabench.demos.synthetic import write_synthetic_store

    write_synthetic_store(tmp_path / "real-shapes", "metaworld/drawer-open", episodes=1, length=8)
    (path,) = export_tasks(["metaworld/drawer-open"], tmp_path / "real-shapes", tmp_path / "lerobot")
    return str(path)


DONE = [v for v in sorted(BAD_INPUT) if v != "train-expert"]  # train-expert's 0: test_train_expert_done_is_0


def test_every_verb_has_a_row():
    assert set(BAD_INPUT) == set(INTERRUPTED) == _verbs()


@pytest.mark.parametrize("verb", sorted(BAD_INPUT))
def test_bad_input_is_2(verb, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    args, message = BAD_INPUT[verb]
    code, err = run_main(monkeypatch, capsys, *(a.format(tmp=tmp_path) for a in args))
    assert_one_line_error(code, err, message)


def test_a_usage_error_is_2(monkeypatch, capsys):
    code, err = run_main(monkeypatch, capsys, "train", "--task", "metaworld/reach", "--bogus")
    assert_one_line_error(code, err, "No such option: --bogus")
    code, err = run_main(monkeypatch, capsys)  # a bare `mbabench`: the help, and 2 as click says
    assert code == 2 and "error:" not in err


@pytest.mark.parametrize("verb", sorted(INTERRUPTED))
def test_ctrl_c_is_130_with_what_to_do_next(verb, tmp_path, monkeypatch, capsys):
    args, target = INTERRUPTED[verb]
    module, name = target.rsplit(".", 1)

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(f"{module}.{name}", interrupted)
    monkeypatch.setattr("mbabench.bench.demos.pin_one_core", lambda: None)  # pytest keeps its cores
    code, err = run_main(monkeypatch, capsys, *(a.format(tmp=tmp_path) for a in args))
    assert code == 130, err
    assert "Traceback" not in err and err.strip().startswith("interrupted:") and len(err.strip().splitlines()) == 1
    assert (RESUME_HINT in err) == (verb in cli.RESUMABLE)


def test_a_file_that_ends_too_soon_is_bad_input_not_an_interrupt(tmp_path, monkeypatch, capsys):
    """click turns any EOFError into the Abort a Ctrl-C raises; a cut or empty file must not read as 130."""

    def cut_file(*a, **k):
        raise EOFError("No data left in file")

    monkeypatch.setattr("mbabench.tasks.select_tasks", cut_file)
    code, err = run_main(monkeypatch, capsys, "tasks")
    assert_one_line_error(code, err, "a file ended before its data did (empty or cut short): No data left in file")


@pytest.mark.parametrize("verb", DONE)
def test_finished_work_is_0(verb, tmp_path, monkeypatch, capsys, toy_demos, toy_env):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("mbabench.bench.demos.pin_one_core", lambda: None)
    code, err = run_main(monkeypatch, capsys, *_done_args(verb, tmp_path, toy_demos))
    assert code == 0, err
    assert "error:" not in err


def test_train_expert_done_is_0(tmp_path, monkeypatch, capsys):
    """A finished VRL3 run re-run: nothing left to train, the checkpoint is reported, exit 0."""
    args = ["train-expert", "--task", "adroit/door", "--profile", "smoke", "--frames", "2", "--eval-every", "2",
            "--out", str(tmp_path), "--device", "cpu"]
    code, err = run_main(monkeypatch, capsys, *args)
    assert code == 0, err
    assert (tmp_path / "adroit" / "door" / "checkpoint.pt").is_file()


@pytest.mark.parametrize("failed, busy, status", [(True, False, 1), (False, True, 75), (True, True, 1)])
def test_a_sweep_that_did_not_finish_everything_is_1_or_75(failed, busy, status, tmp_path, monkeypatch, capsys):
    """A failed run is 1 (read its log), even beside a busy one; only busy runs are 75 (run it again later)."""
    from mbabench.results import RunKey
    from mbabench.sweep.local import SweepOutcome

    key, other = RunKey("metaworld/reach", "dp3", "smoke", 0), RunKey("metaworld/reach", "dp3", "smoke", 1)
    outcome = SweepOutcome(failed={key: "RuntimeError: boom"} if failed else {}, busy=[other] if busy else [])
    monkeypatch.setattr("mbabench.sweep.run_grids", lambda *a, **k: outcome)
    code, err = run_main(monkeypatch, capsys, "sweep", "--tasks", "metaworld/reach", "--policies", "dp3", "--seeds", "0",
                         "--profile", "smoke", "--out", tmp_path / "results", "--demos", tmp_path / "data")
    assert code == status, err
    assert ("failed" in err) == failed and ("owned by another live sweep" in err) == busy


def test_sigint_stops_a_training_with_130_and_the_resume_hint(tmp_path):
    """A real Ctrl-C (SIGINT) to `mbabench train` in its own process, once the run has started."""
    from mbabench.demos.synthetic import write_synthetic_store
    from mbabench.results import run_dir

    write_synthetic_store(tmp_path / "data", "metaworld/reach", episodes=3, length=24)
    args = [sys.executable, "-m", "mbabench", "train", "--task", "metaworld/reach", "--policy", "dp3", "--profile", "smoke",
            "--out", str(tmp_path / "runs"), "--demos", str(tmp_path / "data"), "--device", "cpu", "--no-progress",
            "--set", "training.num_epochs=1000"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    folder = run_dir(tmp_path / "runs", "metaworld/reach", "dp3", "smoke", 0)
    deadline = time.time() + 50
    while not (folder / C.RUN_CONFIG).exists():
        assert proc.poll() is None and time.time() < deadline, "the run never started"
        time.sleep(0.1)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=50)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert RESUME_HINT in err and "Traceback" not in err
    if "still stopping" in err:  # the status held, but only through exit_status.CtrlC's watchdog: show where it hung
        warnings.warn(f"train's unwind after Ctrl-C hung until the watchdog ended it:\n{err}")
    assert not (folder / C.RUN_RESULT).exists()
    assert os.path.isdir(folder)
