"""Demo sets as a sweep axis: a study's demo seeds reach the run folders, the workers and the summary; a
reused summary row (written before demo seeds were recorded) stands for demo set 0 only; the dry run and
the missing-demos message name every demo set's store."""

import os
import sys
import textwrap
from pathlib import Path

import fake_trainer
import pandas as pd
import pytest
from rich.console import Console

from mbabench import cli
from mbabench.errors import MbabenchError
from mbabench.results import RunKey, RunResult
from mbabench.sweep import ensure_demos, make_plan
from mbabench.sweep.local import run_local
from mbabench.sweep.study import load_study

QUIET = Console(file=open(os.devnull, "w"))
REPO = Path(__file__).resolve().parents[2]


def _old_summary_row(policy: str, seed: int, top5: float) -> dict:
    """A summary row as the report wrote it before demo seeds were recorded (no demo_seed column)."""
    return dict(task="metaworld/reach", suite="metaworld", group="easy", policy=policy, profile="smoke", seed=seed,
                top5_pct=top5, final_pct=top5, trained_mean_pct=top5, best_pct=top5, best_epoch=1, n_evals=2, epochs=2,
                wall_time_s=1.0, code_version="v", suite_version=1, eval_set="mbabench:100000+3 max_steps=16",
                motion_translation_cm=float("nan"), motion_rotation_deg=float("nan"), protocol="mbabench",
                eval_epochs=[0, 1], eval_success_pct=[0.0, top5], hardware="")


def _study(tmp_path, demo_seeds="[0, 1]") -> Path:
    old = tmp_path / "old" / "summary.parquet"
    old.parent.mkdir()
    pd.DataFrame([_old_summary_row("dp3", 0, 50.0)]).to_parquet(old)
    path = tmp_path / "studies" / "demos.yaml"
    path.parent.mkdir()
    path.write_text(textwrap.dedent(f"""\
        name: demos
        profile: smoke
        out: {tmp_path / 'out'}
        reuse: [{old}]
        overrides: {{eval.episodes: 3}}
        grids:
          - tasks: [metaworld/reach]
            policies: [dp3, dp3_mba]
            seeds: [0, 1]
            demo_seeds: {demo_seeds}
        """))
    return path


def test_a_study_with_demo_seeds_round_trips_through_the_run_folders_and_the_summary(monkeypatch, capsys, tmp_path):
    fake_trainer.importable_in_workers(monkeypatch)
    monkeypatch.setattr("mbabench.report.variance.N_BOOTSTRAP", 5)  # the decomposition runs; its intervals are not tested here
    study = load_study(str(_study(tmp_path)))
    assert study.grids[0].demo_seeds == (0, 1) and len(study.runs()) == 2 * 2 * 2
    # the old row is demo set 0's run, and no other demo set's
    assert set(study.reused()) == {RunKey("metaworld/reach", "dp3", "smoke", 0)}
    pending, skipped = study.pending_plans()
    assert skipped == 1 and RunKey("metaworld/reach", "dp3", "smoke", 0, demo_seed=1) in pending[0][0].runs
    (plan, overrides), = pending
    assert str(plan.runs[0]) == "metaworld/reach/dp3_mba/smoke/seed0"  # seed 0, demo set 0 first
    assert str(plan.runs[1]) == "metaworld/reach/dp3/smoke/seed0-demo1"
    outcome = run_local(plan, demos=Path("unused"), trainer=fake_trainer.TRAINER, console=QUIET, poll_s=0.05, retries=0,
                        overrides=overrides)
    assert outcome.ok and len(outcome.ran) == 7
    folder = RunKey("metaworld/reach", "dp3", "smoke", 1, demo_seed=1).folder(tmp_path / "out")
    assert folder.name == "seed1-demo1" and RunResult.read(folder).demo_seed == 1  # the worker passed it on
    monkeypatch.setattr(sys, "argv", ["mbabench", "report", "--study", str(tmp_path / "studies" / "demos.yaml"),
                                      "--format", "markdown", "--no-paper"])
    cli.main()
    assert "study demos, all 8 runs" in capsys.readouterr().out.replace("\n", " ")
    summary = pd.read_parquet(tmp_path / "out" / "summary.parquet")
    runs = {(r.policy, r.seed, r.demo_seed): r.top5_pct for r in summary.itertuples()}
    assert len(runs) == 8 and runs["dp3", 0, 0] == 50.0  # the reused row, as demo set 0
    assert (tmp_path / "out" / "variance.parquet").exists() and (tmp_path / "out" / "report" / "variance.md").exists()


@pytest.mark.parametrize("value", ["[one]", "[-1]", "[2147483648]"])
def test_bad_demo_seeds_are_a_one_line_error(tmp_path, value):
    """Out of `train --demo-seed`'s range too: the study would load, then every run of it fail."""
    with pytest.raises(MbabenchError, match="grid 1: 'demo_seeds' must be a list of integers from 0 to 2147483647"):
        load_study(str(_study(tmp_path, demo_seeds=value)))


def test_the_dry_run_and_the_missing_demos_name_every_demo_set(monkeypatch, capsys, tmp_path):
    data = tmp_path / "data"
    monkeypatch.setattr(sys, "argv", ["mbabench", "sweep", "--tasks", "metaworld/reach", "--policies", "dp3", "--seeds",
                                      "0,1", "--demo-seeds", "0-2", "--dry-run", "--out", str(tmp_path / "r"),
                                      "--demos", str(data)])
    cli.main()
    out = capsys.readouterr().out.replace("\n", " ")
    assert "6 runs planned, 6 to do" in out and "demo seeds" in out and "0,1,2" in out
    plan = make_plan(tasks="metaworld/reach", policies="dp3", seeds="0", demo_seeds="0,2", out=tmp_path / "r")
    with pytest.raises(MbabenchError) as e:
        ensure_demos(plan, data, generate=False)
    assert (f"mbabench generate-demos --tasks metaworld/reach --out {data}; "
            f"mbabench generate-demos --tasks metaworld/reach --out {data} --seed 2") in str(e.value)


def test_the_demo_variance_study_is_the_first_studys_schedule_on_three_demo_sets(monkeypatch):
    monkeypatch.chdir(REPO)  # its reuse path is relative to the repository
    first = load_study("mba-cpu")
    study = load_study("mba-demo-variance")
    dp3_grid = next(g for g in first.grids if "dp3" in g.policies)
    (grid,) = study.grids
    assert grid.overrides == dp3_grid.overrides and study.profile == first.profile
    assert set(grid.tasks) == {"metaworld/dial-turn", "metaworld/bin-picking"} and grid.policies == ("dp3", "dp3_mba")
    assert grid.seeds == (0, 1, 2) and grid.demo_seeds == (0, 1, 2)
    pending, skipped = study.pending_plans()
    assert skipped >= 12 and not any(k.demo_seed == 0 for p, _ in pending for k in p.runs)
    assert sum(len(p.runs) for p, _ in pending) + skipped == 36
