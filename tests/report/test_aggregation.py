"""The report's aggregation: hand-computed top-5 / mean / std / CI on synthetic run folders, the paper's groups."""

import math

import pytest
from report_tree import make_run

from mbabench import report
from mbabench.errors import MbabenchError
from mbabench.report.aggregation import GROUPS, METHODS
from mbabench.report.tables import format_number


def test_summary_recomputes_top5_final_and_best_epoch(results):
    s = report.summarize(results).set_index(["task", "policy", "seed"])
    row = s.loc["metaworld/disassemble", "dp3", 0]
    assert row.top5_pct == pytest.approx(66.0) and row.final_pct == pytest.approx(50.0)
    assert (row.best_pct, row.best_epoch, row.n_evals, row.group) == (pytest.approx(100.0), 50, 7, "very_hard")
    assert s.loc["metaworld/shelf-place", "dp3", 0].top5_pct == pytest.approx(40.0)
    assert s.loc["metaworld/disassemble", "dp3", 1].best_epoch == 0  # first epoch reaching the max
    assert len(s) == 6


def test_aggregate_matches_hand_computed_statistics(results):
    agg = report.aggregate(report.summarize(results)).set_index(["level", "key", "policy"])
    t = agg.loc["task", "metaworld/disassemble", "dp3"]  # 66, 50, 58
    half = 4.302652729911275 * 8.0 / math.sqrt(3)  # t_{0.975, 2} * s / sqrt(n)
    assert (t["mean"], t["std"], t["n_seeds"]) == (pytest.approx(58.0), pytest.approx(8.0), 3)
    assert (t["ci95_low"], t["ci95_high"]) == (pytest.approx(58.0 - half), pytest.approx(58.0 + half))
    one = agg.loc["task", "metaworld/disassemble", "dp3_mba"]
    assert one["mean"] == pytest.approx(90.0) and math.isnan(one["std"]) and one["n_seeds"] == 1
    g = agg.loc["group", "very_hard", "dp3"]  # tasks: 58 +- 8 (3 seeds), 50 +- 14.14 (2 seeds)
    assert g["mean"] == pytest.approx(54.0)  # mean over tasks of the per-task means
    assert g["std"] == pytest.approx((8.0 + math.sqrt(200)) / 2)  # mean of the per-task stds
    assert (g["n_tasks"], g["n_tasks_expected"], g["n_seeds"], g["n_seeds_expected"]) == (2, 5, 2, 3)
    # CI over the seeds both tasks have: seed group means 53 and 55.
    assert (g["ci95_low"], g["ci95_high"]) == (pytest.approx(54 - 12.706204736174703), pytest.approx(54 + 12.706204736174703))
    assert agg.loc["group", "all", "dp3"]["n_tasks_expected"] == 57


def test_paper_only_group_means_equal_the_csv_per_task_means(tmp_path):
    paper = report.paper_aggregate().set_index(["level", "key", "policy"])
    csv = report.paper_results()
    for group in (*GROUPS, "all"):
        for policy in METHODS:
            members = csv[(csv.policy == policy) & (csv.group == group if group != "all" else True)]
            assert paper.loc["group", group, policy]["mean"] == pytest.approx(members["mean"].mean())
            assert paper.loc["group", group, policy]["std"] == pytest.approx(members["std"].mean())
    # docs/protocol.md#the-papers-numbers, to one decimal (half-up, as the paper rounds).
    expected = {"adroit": (68.3, 79.7, 31.7, 64.0), "dexart": (53.5, 52.3, 22.8, 29.0), "easy": (90.9, 91.3, 83.6, 84.1),
                "medium": (61.6, 75.3, 31.1, 57.8), "hard": (29.7, 36.2, 9.0, 23.8), "very_hard": (49.0, 86.8, 26.6, 79.8),
                "all": (71.3, 78.7, 53.6, 67.4)}
    for group, values in expected.items():
        got = tuple(float(format_number(paper.loc["group", group, p]["mean"], 1)) for p in ("dp3", "dp3_mba", "dp", "dp_mba"))
        assert got == values, group
    # The ± of the paper's Table 1 is the mean per-task std: e.g. DP3 Adroit 3.3, very hard 6.8.
    assert format_number(paper.loc["group", "adroit", "dp3"]["std"], 1) == "3.3"
    assert format_number(paper.loc["group", "very_hard", "dp3"]["std"], 1) == "6.8"
    rep = report.build(None, tmp_path / "paper", fmt="markdown", paper_only=True)
    table1 = (tmp_path / "paper" / "table1.md").read_text()
    assert "| DP3+MBA (paper) | **79.7 ± 0.7** | 52.3 ± 2.8 |" in table1  # half-up: 52.25 -> 52.3
    assert rep.summary is None
    assert sorted(f.name for f in rep.files) == sorted(["table1.md", "table2.md", "appendix.md", "stats.md", "paired.md",
                                                        "aggregate.parquet", "paired.parquet", "paired_summary.parquet", "forest.png",
                                                        "forest.pdf"])


def test_profiles_are_never_mixed(results):
    make_run(results, "metaworld/disassemble", "dp3", 0, [0.1], profile="cpu")
    with pytest.raises(MbabenchError, match="several profiles"):
        report.summarize(results)
    assert len(report.summarize(results, profile="cpu")) == 1
    with pytest.raises(MbabenchError, match="no finished 'paper' run"):
        report.summarize(results, profile="paper")


@pytest.mark.parametrize("config", ['{"profile": ', "[1, 2]", '{"plugin": "not a record"}'])
def test_a_damaged_config_json_costs_its_run_the_config_columns_not_the_report(tmp_path, config):
    from mbabench.report.aggregation import summarize

    make_run(tmp_path, "metaworld/reach", "dp3", 0, [0.1, 0.5])
    next(tmp_path.rglob("result.json")).with_name("config.json").write_text(config)
    row = summarize(tmp_path).iloc[0]
    assert row["policy_source"] == "" and row["eval_set"] == "" and row["top5_pct"] == 30.0
