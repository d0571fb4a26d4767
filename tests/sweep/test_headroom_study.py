"""The headroom study: its task list is the pre-registered rule applied to the paper's numbers, it takes
the first CPU study's runs of the same schedule from that study's committed summary instead of re-running
them, and a study's report merges summaries with run folders (a run folder winning)."""

import sys
import textwrap
from pathlib import Path

import pandas as pd
import pytest

from mbabench.errors import MbabenchError
from mbabench.report.aggregation import merge_summaries, read_summary
from mbabench.report.design import headroom_tasks, simulate_power
from mbabench.sweep.study import load_study

REPO = Path(__file__).resolve().parents[2]
CONTROLS = ["metaworld/drawer-open", "metaworld/coffee-push"]
sys.path.insert(0, str(REPO / "tests" / "report"))
from report_tree import make_run  # noqa: E402


@pytest.fixture
def in_repo(monkeypatch):
    monkeypatch.chdir(REPO)  # the study's paths (out, reuse) are relative to the repository


def test_task_list_is_the_rule_plus_the_controls(in_repo):
    study = load_study("mba-headroom")
    rule = headroom_tasks(max_base=90, floor=10)
    assert len(rule) == 22
    assert study.task_sets() == {"headroom": rule, "controls": CONTROLS}
    assert all(g.policies == ("dp3", "dp3_mba") and g.seeds == (0, 1, 2) for g in study.grids)


def test_schedule_is_the_first_studys_dp3_grid(in_repo):
    first = load_study("mba-cpu")
    dp3_grid = next(g for g in first.grids if "dp3" in g.policies)
    assert all(g.overrides == dp3_grid.overrides for g in load_study("mba-headroom").grids)
    assert load_study("mba-headroom").profile == first.profile


def test_the_first_studys_runs_are_reused_not_rerun(in_repo):
    study = load_study("mba-headroom")
    reused = study.reused()
    first_dp3 = [k for k in load_study("mba-cpu").runs() if k.policy.startswith("dp3")]
    assert set(first_dp3) <= set(reused) and len(first_dp3) == 42
    pending, skipped = study.pending_plans()
    assert skipped >= 42
    assert sum(len(p.runs) for p, _ in pending) + skipped == 144
    assert not set(first_dp3) & {k for p, _ in pending for k in p.runs}


def _summary(tmp_path, name, rows):
    path = tmp_path / name / "summary.parquet"
    path.parent.mkdir(parents=True)
    pd.DataFrame(rows).to_parquet(path)
    return path


def _row(task, policy, seed, top5, epochs=2, eval_set="mbabench:100000+3 max_steps=16"):  # smoke cuts at 16
    cols = dict(task=task, suite="metaworld", group="easy", policy=policy, profile="smoke", seed=seed, top5_pct=top5,
                final_pct=top5, trained_mean_pct=top5, best_pct=top5, best_epoch=1, n_evals=2, epochs=epochs,
                wall_time_s=1.0, code_version="v", suite_version=1, eval_set=eval_set, motion_translation_cm=float("nan"),
                motion_rotation_deg=float("nan"), protocol="mbabench", eval_epochs=[0, 1], eval_success_pct=[0.0, top5],
                hardware="")
    return cols


def _study(tmp_path, reuse):
    text = textwrap.dedent(f"""\
        name: tiny
        profile: smoke
        out: {tmp_path / 'out'}
        reuse: [{reuse}]
        overrides: {{eval.episodes: 3}}
        grids:
          - tasks: [metaworld/reach]
            policies: [dp3, dp3_mba]
            seeds: [0, 1]
        """)
    (tmp_path / "tiny.yaml").write_text(text)
    return load_study(str(tmp_path / "tiny.yaml"))


def test_a_reused_run_of_another_schedule_is_refused(tmp_path):
    path = _summary(tmp_path, "old", [_row("metaworld/reach", "dp3", 0, 50.0, epochs=99)])
    with pytest.raises(MbabenchError, match="99 epochs.*cannot be reused"):
        _study(tmp_path, path).reused()


@pytest.mark.parametrize("eval_set", ["mbabench:100000+5", "mbabench:100000+3", "dp3:unseeded+3 max_steps=16"])
def test_a_reused_run_scored_on_other_episodes_is_refused(tmp_path, eval_set):
    """Other episodes, episodes cut shorter, another protocol: not the grid's scores."""
    path = _summary(tmp_path, "old", [_row("metaworld/reach", "dp3", 0, 50.0, eval_set=eval_set)])
    with pytest.raises(MbabenchError, match="evaluation set .*cannot be reused"):
        _study(tmp_path, path).reused()


def test_reused_and_own_summaries_count_as_done(tmp_path):
    old = _summary(tmp_path, "old", [_row("metaworld/reach", "dp3", 0, 50.0)])
    study = _study(tmp_path, old)
    _summary(tmp_path, "out", [_row("metaworld/reach", "dp3_mba", 0, 60.0)])  # the study's own committed one
    assert {str(k) for k in study.reused()} == {"metaworld/reach/dp3/smoke/seed0", "metaworld/reach/dp3_mba/smoke/seed0"}
    pending, skipped = study.pending_plans()
    assert skipped == 2 and {k.seed for p, _ in pending for k in p.runs} == {1}


def test_merge_prefers_run_folders_then_the_first_summary(tmp_path):
    out = tmp_path / "results"
    make_run(out, "metaworld/reach", "dp3", 0, [0.1, 0.2])  # top-5 15
    a = _summary(tmp_path, "a", [_row("metaworld/reach", "dp3", 0, 99.0), _row("metaworld/reach", "dp3", 1, 40.0)])
    b = _summary(tmp_path, "b", [_row("metaworld/reach", "dp3", 1, 77.0), _row("metaworld/reach", "dp3_mba", 1, 70.0)])
    merged = merge_summaries(out, [a, b])
    top5 = {(r.policy, r.seed): r.top5_pct for r in merged.itertuples()}
    assert top5 == {("dp3", 0): pytest.approx(15.0), ("dp3", 1): 40.0, ("dp3_mba", 1): 70.0}
    assert list(read_summary(a).columns) == list(merged.columns)


def test_power_grows_with_tasks_and_vanishes_without_an_effect():
    small, large = (simulate_power(n, 7.4, 12.4, 8.5, sims=2000) for n in (7, 25))
    assert small.wilcoxon < 0.4 < 0.7 < large.wilcoxon
    null = simulate_power(22, 0.0, 12.4, 8.5, sims=2000)
    assert null.wilcoxon < 0.08 and null.t_test < 0.08
