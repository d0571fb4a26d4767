"""The report's statistics: bootstrap intervals, paired differences, wins / ties / losses and the signed-rank
test on a hand-made results tree with known values, and the paper's own counts under --paper-only."""

import math

import numpy as np
import pandas as pd
import pytest
from report_tree import make_run
from scipy import stats as sps

from mbabench import report
from mbabench.report import paired, stats

# Per task: (DP3 top-5 per seed, DP3+MBA top-5 per seed), as rates; one evaluation each, so top-5 = the rate.
TREE = {
    "metaworld/disassemble": ([0.2, 0.4, 0.3], [0.5, 0.6, 0.7]),  # Δ 30, 20, 40 -> +30: win, win
    "metaworld/bin-picking": ([0.5, 0.5, 0.5], [0.5, 0.6, 0.4]),  # Δ 0, 10, -10 -> 0: tie, tie
    "metaworld/sweep-into": ([0.1, 0.1, 0.1], [0.2, 0.1, 0.1]),  # Δ 10, 0, 0 -> +3.33: win, tie (|Δ| ≤ 5)
    "metaworld/dial-turn": ([0.9, 0.8, 0.7], [0.8, 0.7, 0.6]),  # Δ -10 x 3 -> -10: loss, loss
    "metaworld/drawer-open": ([0.3, 0.3, 0.3], [0.4, 0.5, 0.6]),  # Δ 10, 20, 30 -> +20: win, win
}
TASK_DELTAS = {"metaworld/disassemble": 30.0, "metaworld/bin-picking": 0.0, "metaworld/sweep-into": 10 / 3,
               "metaworld/dial-turn": -10.0, "metaworld/drawer-open": 20.0}


@pytest.fixture
def tree(tmp_path):
    out = tmp_path / "results"
    for task, (base, mba) in TREE.items():
        for seed, (a, b) in enumerate(zip(base, mba)):
            make_run(out, task, "dp3", seed, [a])
            make_run(out, task, "dp3_mba", seed, [b])
    make_run(out, "metaworld/hammer", "dp3", 0, [0.5])  # no DP3+MBA run: not paired
    make_run(out, "metaworld/hammer", "dp", 0, [0.5])  # DP without DP+MBA: no DP pair at all
    return out


def test_bootstrap_ci_of_a_fixed_sample():
    # n = 3: the 27 equally likely resamples are enumerated; their means sorted are 0 (x1), 10/3 (x3), ...
    # The 2.5% quantile (numpy's linear rule) sits 0.65 of the way from 0 to 10/3; the interval is symmetric.
    low, high = stats.bootstrap_ci([0.0, 10.0, 20.0])
    assert (low, high) == (pytest.approx(0.65 * 10 / 3), pytest.approx(20 - 0.65 * 10 / 3))
    assert stats.bootstrap_ci([5.0, 5.0, 5.0]) == (5.0, 5.0)
    assert all(math.isnan(x) for x in stats.bootstrap_ci([42.0]))  # one seed: no interval
    # Large n (Monte Carlo, fixed seed): close to the normal interval mean ± 1.96 s_plugin / sqrt(n), and reproducible.
    x = np.random.default_rng(1).normal(50, 10, size=400)
    half = 1.959964 * x.std(ddof=0) / math.sqrt(len(x))
    low, high = stats.bootstrap_ci(x)
    assert low == pytest.approx(x.mean() - half, abs=0.15) and high == pytest.approx(x.mean() + half, abs=0.15)
    assert stats.bootstrap_ci(x) == (low, high)


def test_outcome_tie_rules():
    assert [stats.outcome(d) for d in (0.0, 1e-12, 0.1, -0.1)] == ["tie", "tie", "win", "loss"]
    assert [stats.outcome(d, 5.0) for d in (5.0, -5.0, 5.1, -5.1)] == ["tie", "tie", "win", "loss"]
    assert stats.outcome(100 * 0.65 - 100 * 0.6, 5.0) == "tie"  # 5.000000000000007 is 5 points
    assert stats.wins_ties_losses([3, 0, -1, 7, -6], 5.0) == (1, 3, 1)


def test_paired_differences_on_a_hand_made_tree(tree):
    d = paired.paired_deltas(report.summarize(tree))
    assert set(d["base"]) == {"dp3"} and set(d["task"]) == set(TREE)  # hammer has no pair
    d = d.set_index("task")
    for task, delta in TASK_DELTAS.items():
        assert d.loc[task, "delta"] == pytest.approx(delta) and d.loc[task, "n_seeds"] == 3
    # The per-task CI is the bootstrap over that task's per-seed differences.
    assert (d.loc["metaworld/disassemble", "ci95_low"], d.loc["metaworld/disassemble", "ci95_high"]) == (
        pytest.approx(20 + 0.65 * 10 / 3), pytest.approx(40 - 0.65 * 10 / 3))
    assert d.loc["metaworld/disassemble", "delta_std"] == pytest.approx(10.0)
    assert d.loc["metaworld/dial-turn", "ci95_low"] == pytest.approx(-10.0) == d.loc["metaworld/dial-turn", "ci95_high"]
    assert list(d.loc[list(TASK_DELTAS), "outcome"]) == ["win", "tie", "win", "loss", "win"]
    assert list(d.loc[list(TASK_DELTAS), "outcome_tol"]) == ["win", "tie", "tie", "loss", "win"]


def test_over_tasks_wins_ties_losses_and_wilcoxon_against_scipy(tree):
    d = paired.paired_deltas(report.summarize(tree))
    s = paired.paired_summary(d).iloc[0]
    values = list(TASK_DELTAS.values())
    assert (s["n_tasks"], s["delta_mean"]) == (5, pytest.approx(np.mean(values)))
    assert (s["wins"], s["ties"], s["losses"]) == (3, 1, 1)
    assert (s["wins_tol"], s["ties_tol"], s["losses_tol"], s["tie_points"]) == (2, 2, 1, 5.0)
    assert (s["ci95_low"], s["ci95_high"]) == pytest.approx(stats.bootstrap_ci(values))
    ref = sps.wilcoxon([30.0, 10 / 3, -10.0, 20.0])  # scipy on the same numbers, the zero difference dropped
    assert (s["wilcoxon_stat"], s["wilcoxon_p"], s["wilcoxon_n"]) == (pytest.approx(ref.statistic),
                                                                      pytest.approx(ref.pvalue), 4)
    assert sps.wilcoxon(values).pvalue == pytest.approx(s["wilcoxon_p"])  # scipy's own zero handling agrees
    assert math.isnan(stats.signed_rank([0.0, 0.0])[1])


def test_report_writes_the_statistics_ours_next_to_the_paper(tree, tmp_path):
    rep = report.build(tree, tmp_path / "r", fmt="markdown")
    names = {f.name for f in rep.files}
    assert {"paired.parquet", "paired_summary.parquet", "stats.md", "paired.md", "forest.png", "forest.pdf"} <= names
    s = pd.read_parquet(tree / "paired_summary.parquet")
    # Only the pairs we ran (no DP+MBA run here, so no DP pair), the paper's over all 57 tasks and over ours.
    assert list(zip(s["base"], s["source"], s["scope"])) == [("dp3", "ours", "all tasks"), ("dp3", "paper", "all tasks"),
                                                             ("dp3", "paper", "our tasks")]
    same = s[(s["source"] == "paper") & (s["scope"] == "our tasks")].iloc[0]
    paper = report.paper_results().set_index(["task", "policy"])["mean"]
    expected = [paper[t, "dp3_mba"] - paper[t, "dp3"] for t in TREE]  # +29 +20 +19 +19 +0
    assert (same["n_tasks"], same["delta_mean"]) == (5, pytest.approx(np.mean(expected)))
    table = (tmp_path / "r" / "stats.md").read_text()
    assert "| DP3 → DP3+MBA | ours | 5 | +8.7 [" in table and "| 3 / 1 / 1 | 2 / 2 / 1 |" in table
    per_task = (tmp_path / "r" / "paired.md").read_text()
    assert "| Disassemble | +30.0 [+22.2, +37.8] | +29.0 |" in per_task


def test_paper_only_wins_ties_losses_reproduce_the_issue_counts(tmp_path):
    s = paired.paired_summary(paired.paper_deltas()).set_index("base")
    counts = {b: tuple(int(s.loc[b, c]) for c in ("wins", "ties", "losses", "wins_tol", "ties_tol", "losses_tol"))
              for b in ("dp3", "dp")}
    assert counts == {"dp3": (29, 19, 9, 19, 36, 2), "dp": (36, 12, 9, 26, 27, 4)}
    assert (s.loc["dp3", "n_tasks"], s.loc["dp", "n_tasks"]) == (57, 57)
    assert s.loc["dp3", "delta_mean"] == pytest.approx(7.368421, abs=1e-6)
    csv = report.paper_results().pivot(index="task", columns="policy", values="mean")
    assert s.loc["dp", "wilcoxon_p"] == pytest.approx(sps.wilcoxon(csv["dp_mba"] - csv["dp"]).pvalue)
    report.build(None, tmp_path / "p", fmt="latex", paper_only=True, figures=False)
    tex = (tmp_path / "p" / "stats.tex").read_text()
    assert "29 / 19 / 9 & 19 / 36 / 2" in tex and "36 / 12 / 9 & 26 / 27 / 4" in tex


def test_runs_scored_on_different_evaluation_episodes_are_not_paired(tree, tmp_path):
    from mbabench.io import write_json
    from mbabench.results import RunKey

    def config(policy, seed, episodes):
        write_json(RunKey("metaworld/disassemble", policy, "smoke", seed).folder(tree) / "config.json",
                   {"profile": {"eval": {"protocol": "mbabench", "seed_base": 100_000, "episodes": episodes}}})

    config("dp3", 0, 20)
    config("dp3_mba", 0, 10)  # a pilot's 10-episode run next to a 20-episode one: not the same scenes
    config("dp3", 1, 20)
    config("dp3_mba", 1, 20)
    summary = report.summarize(tree)
    assert summary.set_index(["task", "policy", "seed"]).loc[("metaworld/disassemble", "dp3", 1), "eval_set"] == \
        "mbabench:100000+20"
    d = paired.paired_deltas(summary).set_index("task")
    assert d.loc["metaworld/disassemble", "n_seeds"] == 2  # seeds 1 (same set) and 2 (no config: trusted)
    assert d.loc["metaworld/disassemble", "delta"] == pytest.approx((20 + 40) / 2)
    assert paired.unpaired(summary) == ["metaworld/disassemble seed 0: dp3 on mbabench:100000+20, "
                                        "dp3_mba on mbabench:100000+10"]
    assert report.build(tree, tmp_path / "r", fmt="csv", figures=False).unpaired == paired.unpaired(summary)


def test_sensitivity_repeats_the_statistics_on_other_run_metrics(tmp_path):
    """Δ on top-5, on the final evaluation and on the mean after epoch 0 can disagree: a run whose
    untrained epoch-0 score is its best gets a high top-5, which the other two metrics do not credit."""
    out = tmp_path / "results"
    # Evaluations at epochs 0, 10, 20 (report_tree: epoch = 10 x index). Base: lucky at epoch 0, flat after.
    for task in ("metaworld/disassemble", "metaworld/bin-picking"):
        make_run(out, task, "dp3", 0, [0.6, 0.1, 0.1])  # top-5 26.7, final 10, trained mean 10
        make_run(out, task, "dp3_mba", 0, [0.0, 0.2, 0.4])  # top-5 20, final 40, trained mean 30
    rep = report.build(out, tmp_path / "r", fmt="markdown", figures=False)
    sens = pd.read_parquet(out / "sensitivity.parquet").set_index("metric")
    assert list(sens.index) == ["top5_pct", "final_pct", "trained_mean_pct"]
    assert sens.loc["top5_pct", "delta_mean"] == pytest.approx(20 - 80 / 3)
    assert sens.loc["final_pct", "delta_mean"] == pytest.approx(30.0)
    assert sens.loc["trained_mean_pct", "delta_mean"] == pytest.approx(20.0)
    assert (sens.loc["top5_pct", "losses"], sens.loc["final_pct", "wins"]) == (2, 2)
    # The primary metric's row is the stats table's ours row.
    primary = pd.read_parquet(out / "paired_summary.parquet").iloc[0]
    assert primary["delta_mean"] == pytest.approx(sens.loc["top5_pct", "delta_mean"])
    table = (tmp_path / "r" / "sensitivity.md").read_text()
    assert "| DP3 → DP3+MBA | final evaluation | 2 | +30.0 |" in table  # 2 tasks: no interval
    assert "sensitivity" in {t.name for t in rep.tables}


def test_small_samples_get_no_bootstrap_interval_and_float_noise_does_not_break_ties():
    """Two values give a percentile-bootstrap "interval" of little more than the two values (a task with
    Δ = 0 and +17 would read +8.5 [+0.6, +16.4], excluding 0): none below 3. And 7.000000000000001 vs
    −7 are a tie in |Δ| for the signed-rank test, as 89 − 82 computed in floats is."""
    assert all(math.isnan(x) for x in stats.bootstrap_ci([0.0, 17.0]))
    assert not any(math.isnan(x) for x in stats.bootstrap_ci([0.0, 17.0, 3.0]))
    noisy = stats.signed_rank([7.000000000000001, -7, 3, 5, 9, 11, 13])
    assert noisy == stats.signed_rank([7.0, -7, 3, 5, 9, 11, 13]) and noisy[0] == 3.5  # averaged ranks


def test_p_values_round_half_up_like_every_other_number():
    from mbabench.report.tables import format_p

    assert [format_p(p) for p in (0.0625, 0.078125, 0.00027, 2.84e-05, 0.5, 1.0)] == \
        ["0.063", "0.078", "0.00027", "2.8e-05", "0.5", "1"]


def test_paired_rows_and_captions_say_when_a_task_has_fewer_seeds(tmp_path):
    """A Δ over one seed next to Δs over two must say so: the table marks it 'n=1', the caption gives the range."""
    out = tmp_path / "results"
    for seed in (0, 1):
        make_run(out, "metaworld/disassemble", "dp3", seed, [0.1])
        make_run(out, "metaworld/disassemble", "dp3_mba", seed, [0.3])
    make_run(out, "metaworld/bin-picking", "dp3", 0, [0.1])
    make_run(out, "metaworld/bin-picking", "dp3", 1, [0.1])
    make_run(out, "metaworld/bin-picking", "dp3_mba", 0, [0.2])
    report.build(out, tmp_path / "r", fmt="markdown", figures=False, compare_paper=False)
    table = (tmp_path / "r" / "paired.md").read_text()
    assert "| Bin Picking | +10.0 (n=1) |" in table and "| Disassemble | +20.0 |" in table
    assert "1–2 seeds per task and policy" in table


def test_tasks_where_neither_policy_learned_are_named_not_dropped(tmp_path):
    """A Δ between two policies still at their untrained score says nothing about MBA (the CPU study's
    sweep-into: 15-20% at epoch 0 and no policy above it later). The report names such a task in the
    paired table, the forest plot's labels and the console, and still counts it over tasks."""
    out = tmp_path / "results"
    # Evaluations at epochs 0, 10, 20. floor: both policies' mean after epoch 0 is at or below epoch 0's
    # (+MBA exactly 5 points above: "more than 5" is needed to count as learned). learned: the base rises.
    for seed in (0, 1):
        make_run(out, "metaworld/sweep-into", "dp3", seed, [0.20, 0.15, 0.15])  # −5
        make_run(out, "metaworld/sweep-into", "dp3_mba", seed, [0.10, 0.15, 0.15])  # +5
        make_run(out, "metaworld/dial-turn", "dp3", seed, [0.0, 0.1, 0.2])  # +15
        make_run(out, "metaworld/dial-turn", "dp3_mba", seed, [0.0, 0.3, 0.5])  # +40
    rep = report.build(out, tmp_path / "r", fmt="markdown", compare_paper=False)
    d = pd.read_parquet(out / "paired.parquet").set_index("task")
    assert d.loc["metaworld/sweep-into", ["base_over_untrained", "mba_over_untrained"]].tolist() == [-5.0, 5.0]
    assert d.loc["metaworld/dial-turn", ["base_over_untrained", "mba_over_untrained"]].tolist() == [15.0, 40.0]
    assert d["at_floor"].tolist() == [False, True]  # dial-turn, sweep-into (sorted by task)
    assert rep.floor == ["DP3 → DP3+MBA: metaworld/sweep-into"]
    table = (tmp_path / "r" / "paired.md").read_text()
    assert "| Sweep Into | -3.3 (floor) |" in table and "| Dial Turn | +16.7 |" in table  # top-5 of 3 = their mean
    assert "'floor' = neither policy's mean success after epoch 0 is more than 5 points above" in table
    assert pd.read_parquet(out / "paired_summary.parquet").iloc[0]["n_tasks"] == 2  # not dropped
    # No epoch-0 evaluation (or none after it): unknown, not "learned" and not "floor".
    summary = rep.summary.assign(eval_epochs=[[10, 20]] * len(rep.summary))
    assert paired.paired_deltas(summary)["at_floor"].isna().all()
    only_epoch0 = rep.summary.iloc[:1].assign(eval_epochs=[[0]], eval_success_pct=[[10.0]], trained_mean_pct=math.nan)
    assert math.isnan(paired.over_untrained(only_epoch0)
                      [rep.summary.iloc[0]["policy"], rep.summary.iloc[0]["task"], int(rep.summary.iloc[0]["seed"]), 0])
