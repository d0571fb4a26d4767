"""A study's endpoints: statistics per labelled task set, per group, without floor tasks, and the rank
correlation with the paper's per-task gains."""

import math

import numpy as np
import pandas as pd
import pytest

from mbabench.report.endpoints import WITHOUT_FLOOR, correlation_rows, endpoint_rows, spearman_permutation

TASKS = {"a": "easy", "b": "easy", "c": "medium", "d": "hard", "e": "medium"}


def _deltas(ours: dict, paper: dict, floor=()):
    rows = [dict(source="ours", base="dp3", mba="dp3_mba", task=t, group=TASKS[t], delta=d, at_floor=t in floor)
            for t, d in ours.items()]
    rows += [dict(source="paper", base="dp3", mba="dp3_mba", task=t, group=TASKS[t], delta=d, at_floor=None)
             for t, d in paper.items()]
    return pd.DataFrame(rows)


def test_each_set_group_and_the_floor_sensitivity_get_a_row():
    deltas = _deltas({"a": 10, "b": 20, "c": -5, "d": 0, "e": 4}, {t: 1.0 for t in TASKS}, floor={"d"})
    rows = endpoint_rows(deltas, {"primary": ["a", "b", "c", "d"], "controls": ["e"]})
    ours = rows[rows["source"] == "ours"].set_index("scope")
    assert ours.loc["primary", "n_tasks"] == 4 and ours.loc["primary", "delta_mean"] == pytest.approx(25 / 4)
    assert ours.loc["controls", "delta_mean"] == 4
    assert ours.loc["primary: easy", "delta_mean"] == 15 and ours.loc["primary: medium", "n_tasks"] == 1
    assert ours.loc[f"primary, {WITHOUT_FLOOR}", "n_tasks"] == 3
    # the paper's row of a scope covers exactly the tasks ours has there
    paper = rows[rows["source"] == "paper"].set_index("scope")
    assert (paper["n_tasks"] == ours["n_tasks"]).all()


def test_tasks_without_ours_are_left_out_of_both_sources():
    deltas = _deltas({"a": 10}, {"a": 1.0, "b": 2.0})
    rows = endpoint_rows(deltas, {"primary": ["a", "b"]})
    assert set(rows["n_tasks"]) == {1}


def test_spearman_permutation_sees_a_perfect_ranking_and_not_noise():
    x = np.arange(12.0)
    rho, p = spearman_permutation(x, 3 * x + 1)
    assert rho == pytest.approx(1.0) and p < 0.001
    rng = np.random.default_rng(0)
    rho, p = spearman_permutation(x, rng.permutation(x))
    assert -1 <= rho <= 1 and p > 0.01
    assert all(math.isnan(v) for v in spearman_permutation([1, 2], [2, 1]))
    assert all(math.isnan(v) for v in spearman_permutation([1, 2, 3], [5, 5, 5]))


def test_correlation_rows_pair_ours_with_the_papers_tasks():
    deltas = _deltas({"a": 1, "b": 2, "c": 3, "d": 4}, {"a": 10, "b": 20, "c": 30, "d": 40, "e": 50})
    corr = correlation_rows(deltas, {"primary": ["a", "b", "c", "d", "e"]}).iloc[0]
    assert corr["n_tasks"] == 4 and corr["spearman_rho"] == pytest.approx(1.0)


def test_the_secondary_metrics_get_a_row_over_the_primary_set_only():
    deltas = _deltas({"a": 10, "b": 20, "c": -5, "e": 4}, {t: 1.0 for t in TASKS})
    final = _deltas({"a": 2, "b": 4, "c": 6, "e": 100}, {})
    rows = endpoint_rows(deltas, {"primary": ["a", "b", "c", "d"], "controls": ["e"]}, metric_deltas={"final_pct": final})
    row = rows[rows["scope"] == "primary, final evaluation"]
    assert list(row["source"]) == ["ours"]  # the paper has no such metric
    assert row["n_tasks"].item() == 3 and row["delta_mean"].item() == 4  # the control's 100 left out


def test_a_study_report_leads_with_its_primary_endpoint_not_its_sets_pooled(tmp_path):
    """The stats table pools the controls with the primary set: the caption, the console and the forest plot's
    mean row must not let it pass for the pre-registered endpoint."""
    from report_tree import make_run

    from mbabench import report
    from mbabench.report.console import console_lines

    out = tmp_path / "runs"
    primary = ["metaworld/reach", "metaworld/push", "metaworld/pick-place"]
    for task, gain in zip([*primary, "metaworld/drawer-open"], (0.1, 0.2, 0.0, 0.6)):
        for seed in (0, 1):
            make_run(out, task, "dp3", seed, [0.0, 0.3, 0.3])
            make_run(out, task, "dp3_mba", seed, [0.0, 0.3 + gain, 0.3 + gain])
    rep = report.build(out, tmp_path / "report", fmt="markdown",
                       task_sets={"headroom": primary, "controls": ["metaworld/drawer-open"]})
    stats = (tmp_path / "report" / "stats.md").read_text()
    assert ("ours pool every task of the study, its sets headroom and controls together: not its pre-registered "
            "primary endpoint") in stats
    endpoints = pd.read_parquet(tmp_path / "runs" / "endpoints.parquet").set_index(["scope", "source"])
    assert endpoints.loc[("headroom", "ours"), "delta_mean"] == pytest.approx(20 / 3)  # top-5 of 3 evals: 2/3 of each gain; the control's +40 not in it
    assert endpoints.loc[("headroom, final evaluation", "ours"), "n_tasks"] == 3
    text = "\n".join(str(getattr(line, "title", None) or line) for line in console_lines(rep))  # tables by title
    assert "the endpoints table" in text and "the stats table" not in text
    assert (tmp_path / "report" / "forest.png").exists()


def test_the_forest_plots_mean_row_is_the_primary_endpoint_where_a_pair_has_one(tmp_path, monkeypatch):
    """A pair with no task in the primary set keeps the mean over its tasks; tasks outside the primary set say so."""
    import matplotlib.axes

    from mbabench.report.figures import forest_plot

    ticks = []
    real = matplotlib.axes.Axes.set_yticks
    monkeypatch.setattr(matplotlib.axes.Axes, "set_yticks", lambda self, t, labels=None, **k: ticks.append(labels)
                        or real(self, t, labels, **k))
    reach, push, drawer = "metaworld/reach", "metaworld/push", "metaworld/drawer-open"
    rows = [dict(source="ours", base=b, mba=m, task=t, group="easy", delta=d, at_floor=False, ci95_low=d, ci95_high=d)
            for b, m, t, d in (("dp3", "dp3_mba", reach, 10), ("dp3", "dp3_mba", push, 20), ("dp3", "dp3_mba", drawer, 4),
                               ("dp", "dp_mba", drawer, 6))]
    deltas = pd.DataFrame(rows)
    sets = {"primary": [reach, push], "controls": [drawer]}
    primary = endpoint_rows(deltas, sets).to_dict("records")
    pooled = [dict(source="ours", base=b, mba=m, scope="all tasks", delta_mean=d, ci95_low=d, ci95_high=d, n_tasks=n)
              for b, m, d, n in (("dp3", "dp3_mba", 34 / 3, 3), ("dp", "dp_mba", 6.0, 1))]
    assert forest_plot(deltas, pooled, tmp_path / "forest", 5.0, sets, primary)
    dp3, dp = ticks
    assert dp3[0] == "mean, primary (2 tasks)" and "Drawer Open (controls)" in dp3 and "Push" in dp3
    assert dp[0] == "mean (1 tasks)"  # no primary endpoint for DP -> DP+MBA: the mean over its own tasks
