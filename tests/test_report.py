"""The report: hand-computed top-5 / mean / std / CI on synthetic run folders, table contents and structure."""

import math
import re

import pandas as pd
import pytest

from mbabench import report
from mbabench.errors import MbabenchError
from mbabench.results import RunKey, RunResult, append_evals
from mbabench.tasks import all_tasks


def _run(out, task, policy, seed, rates, profile="smoke"):
    folder = RunKey(task, policy, profile, seed).folder(out)
    append_evals(folder, [dict(epoch=10 * i, step=i, success_rate=r, n_episodes=20, mean_return=0.0, top5_so_far=0.0,
                               eval_time_s=0.0, protocol="mbabench", val_action_mse=0.0) for i, r in enumerate(rates)])
    # result.json deliberately carries other numbers: the report recomputes from the evaluation rows.
    RunResult(task, policy, profile, seed, -1.0, -1.0, -1.0, -1, len(rates), 10 * len(rates), 60.0 + seed, "v-test", 1).write(folder)


@pytest.fixture
def results(tmp_path):
    out = tmp_path / "results"
    _run(out, "metaworld/disassemble", "dp3", 0, [0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 0.5])  # top-5 66, final 50, best @50
    _run(out, "metaworld/disassemble", "dp3", 1, [0.5] * 5)  # 50
    _run(out, "metaworld/disassemble", "dp3", 2, [0.58] * 5 + [0.1])  # 58
    _run(out, "metaworld/shelf-place", "dp3", 0, [0.4])  # 40 (one evaluation: top-5 = mean of what exists)
    _run(out, "metaworld/shelf-place", "dp3", 1, [0.6, 0.6])  # 60 (seed 2 missing)
    _run(out, "metaworld/disassemble", "dp3_mba", 0, [0.9] * 5)  # 90
    return out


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
    for group in (*report.GROUPS, "all"):
        for policy in report.METHODS:
            members = csv[(csv.policy == policy) & (csv.group == group if group != "all" else True)]
            assert paper.loc["group", group, policy]["mean"] == pytest.approx(members["mean"].mean())
            assert paper.loc["group", group, policy]["std"] == pytest.approx(members["std"].mean())
    # docs/protocol.md §9, to one decimal (half-up, as the paper rounds).
    expected = {"adroit": (68.3, 79.7, 31.7, 64.0), "dexart": (53.5, 52.3, 22.8, 29.0), "easy": (90.9, 91.3, 83.6, 84.1),
                "medium": (61.6, 75.3, 31.1, 57.8), "hard": (29.7, 36.2, 9.0, 23.8), "very_hard": (49.0, 86.8, 26.6, 79.8),
                "all": (71.3, 78.7, 53.6, 67.4)}
    for group, values in expected.items():
        got = tuple(float(report._fmt(paper.loc["group", group, p]["mean"], 1)) for p in ("dp3", "dp3_mba", "dp", "dp_mba"))
        assert got == values, group
    # The ± of the paper's Table 1 is the mean per-task std: e.g. DP3 Adroit 3.3, very hard 6.8.
    assert report._fmt(paper.loc["group", "adroit", "dp3"]["std"], 1) == "3.3"
    assert report._fmt(paper.loc["group", "very_hard", "dp3"]["std"], 1) == "6.8"
    rep = report.build(None, tmp_path / "paper", fmt="markdown", paper_only=True)
    table1 = (tmp_path / "paper" / "table1.md").read_text()
    assert "| DP3+MBA (paper) | **79.7 ± 0.7** | 52.3 ± 2.8 |" in table1  # half-up: 52.25 -> 52.3
    assert rep.summary is None and len(rep.files) == 3


def _latex_rows(tex: str) -> list[str]:
    body = tex.split(r"\midrule", 1)[1].split(r"\bottomrule")[0]
    rows = [r.replace(r"\midrule", "").strip() for r in body.split(r"\\")]
    return [r for r in rows if r]


def _width(row: str) -> int:
    row = row.replace(r"\midrule", "").strip()
    width = 0
    for cell in row.split("&"):
        m = re.match(r"\s*\\multicolumn\{(\d+)\}", cell)
        width += int(m.group(1)) if m else 1
    return width


@pytest.mark.parametrize("paper_only", [False, True])
def test_latex_tables_are_structurally_valid_and_complete(results, tmp_path, paper_only):
    out = tmp_path / "report"
    rep = report.build(None if paper_only else results, out, fmt="latex", paper_only=paper_only)
    for t in rep.tables:
        tex = (out / f"{t.name}.tex").read_text()
        for env in ("table*", "tabular"):
            assert tex.count(rf"\begin{{{env}}}") == tex.count(rf"\end{{{env}}}") == 1
        assert tex.count("{") == tex.count("}")
        assert tex.count("$") % 2 == 0
        spec = re.search(r"\\begin\{tabular\}\{([lc]+)\}", tex).group(1)
        assert all(_width(r) == len(spec) for r in _latex_rows(tex)), t.name
        assert t.n_cols == len(spec)
    appendix = (out / "appendix.tex").read_text()
    for task in all_tasks():
        assert report._task_title(task.id) in appendix
    for title in report.GROUPS.values():
        assert title in appendix and title in (out / "table1.tex").read_text()
    assert sum(1 for r in _latex_rows(appendix) if not r.startswith(r"\multicolumn")) == 57 + 6  # tasks + group means
    captions = {t.name: t.caption for t in rep.tables}
    assert "group" in captions["table1"].lower() and "group" not in captions["table2"].lower()  # Table 2 has no groups


def test_missing_runs_are_marked_never_silently_averaged(results, tmp_path):
    report.build(results, tmp_path / "r", fmt="markdown")
    appendix = (tmp_path / "r" / "appendix.md").read_text()
    shelf = next(line for line in appendix.splitlines() if line.startswith("| Shelf Place |"))
    assert "50.0 ± 14.1 (n=2)" in shelf
    assert "| 17 ± 10 |" in shelf  # the paper's DP3 shelf-place, side by side
    hammer = next(line for line in appendix.splitlines() if line.startswith("| Hammer |"))  # Adroit hammer: no run
    assert hammer.split("|")[2].strip() == "—"
    table1 = (tmp_path / "r" / "table1.md").read_text()
    assert "54.0 ± 11.1 (2/5 tasks, n=2)" in table1
    # The paper's very-hard DP3 mean over the same two tasks (69 and 17), and the delta to ours.
    assert "| 43.0 ± 7.0 (2/5 tasks) |" in table1 and "| +11.0 |" in table1
    assert (results / "summary.parquet").exists() and (results / "aggregate.parquet").exists()
    assert (tmp_path / "r" / "learning_curves.png").stat().st_size > 0
    assert (tmp_path / "r" / "learning_curves.pdf").exists()


def test_csv_tables_hold_the_numbers(results, tmp_path):
    report.build(results, tmp_path / "c", fmt="csv", figures=False)
    t2 = pd.read_csv(tmp_path / "c" / "table2.csv")
    assert len(t2) == 11 * 4 and set(t2.key) == set(report.SHOWCASE)
    row = t2[(t2.key == "metaworld/disassemble") & (t2.policy == "dp3")].iloc[0]
    assert (row.ours_mean, row.ours_std, row.paper_mean, row.delta) == (58, 8, 69, -11)


def test_profiles_are_never_mixed(results):
    _run(results, "metaworld/disassemble", "dp3", 0, [0.1], profile="cpu")
    with pytest.raises(MbabenchError, match="several profiles"):
        report.summarize(results)
    assert len(report.summarize(results, profile="cpu")) == 1
    with pytest.raises(MbabenchError, match="no finished 'paper' run"):
        report.summarize(results, profile="paper")


def test_console_table_gives_each_policy_its_own_task_count(tmp_path):
    """Policies can have finished different numbers of a group's tasks; the printed group row must not
    label all of them with one count."""
    from typer.testing import CliRunner

    from mbabench.cli import app

    out = tmp_path / "results"
    _run(out, "metaworld/disassemble", "dp3", 0, [0.5])
    _run(out, "metaworld/shelf-place", "dp3", 0, [0.5])
    _run(out, "metaworld/disassemble", "dp", 0, [0.5])
    res = CliRunner().invoke(app, ["report", "--results", str(out), "--format", "markdown"], env={"COLUMNS": "250"})
    assert res.exit_code == 0, res.output
    row = next(line for line in res.output.splitlines() if line.startswith("│ all"))
    assert "[2/57 tasks]" in row and "[1/57 tasks]" in row
