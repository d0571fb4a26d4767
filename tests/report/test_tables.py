"""The report's tables: contents and structure of the LaTeX, Markdown and CSV renderings."""

import re

import pandas as pd
import pytest

from mbabench import report
from mbabench.errors import MbabenchError
from mbabench.report.aggregation import GROUPS, SHOWCASE, compute
from mbabench.report.tables import task_title
from mbabench.tasks import all_tasks
from report_tree import make_run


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
        assert task_title(task.id) in appendix
    for title in GROUPS.values():
        assert title in appendix and title in (out / "table1.tex").read_text()
    assert sum(1 for r in _latex_rows(appendix) if not r.startswith(r"\multicolumn")) == 57 + 6  # tasks + group means
    captions = {t.name: t.caption for t in rep.tables}
    assert "group" in captions["table1"].lower() and "group" not in captions["table2"].lower()  # Table 2 has no groups


def test_missing_runs_are_marked_never_silently_averaged(results, tmp_path):
    report.build(results, tmp_path / "r", fmt="markdown")
    appendix = (tmp_path / "r" / "appendix.md").read_text()
    shelf = next(line for line in appendix.splitlines() if line.startswith("| Shelf Place |"))
    assert "50.0 ± 14.1 (n=2, top-5 of 1)" in shelf  # seed 0 has one evaluation: its top-5 is of 1 value
    assert "| 17 ± 10 |" in shelf  # the paper's DP3 shelf-place, side by side
    hammer = next(line for line in appendix.splitlines() if line.startswith("| Hammer |"))  # Adroit hammer: no run
    assert hammer.split("|")[2].strip() == "—"
    table1 = (tmp_path / "r" / "table1.md").read_text()
    assert "54.0 ± 11.1 (2/5 tasks, n=2, top-5 of 1)" in table1
    # The paper's very-hard DP3 mean over the same two tasks (69 and 17), and the delta to ours.
    assert "| 43.0 ± 7.0 (2/5 tasks) |" in table1 and "| +11.0 |" in table1
    assert (results / "summary.parquet").exists() and (results / "aggregate.parquet").exists()
    assert (tmp_path / "r" / "learning_curves.png").stat().st_size > 0
    assert (tmp_path / "r" / "learning_curves.pdf").exists()


def test_csv_tables_hold_the_numbers(results, tmp_path):
    report.build(results, tmp_path / "c", fmt="csv", figures=False)
    t2 = pd.read_csv(tmp_path / "c" / "table2.csv")
    assert len(t2) == 11 * 4 and set(t2.key) == set(SHOWCASE)
    row = t2[(t2.key == "metaworld/disassemble") & (t2.policy == "dp3")].iloc[0]
    assert (row.ours_mean, row.ours_std, row.paper_mean, row.delta) == (58, 8, 69, -11)


def test_runs_table_lists_every_run_with_its_curve_pairs_side_by_side(results, tmp_path):
    report.build(results, tmp_path / "r", fmt="markdown", figures=False)
    lines = [ln for ln in (tmp_path / "r" / "runs.md").read_text().splitlines() if ln.startswith("| Disassemble | 0 |")]
    # disassemble seed 0: DP3 then DP3+MBA, next to each other; the curve is every evaluation in order
    assert lines == ["| Disassemble | 0 | DP3 | 0 / 20 / 40 / 60 / 80 / 100 / 50 | 0, 10, …, 60 | 66.0 | 50.0 | 50 | 1.0 | v-test |",
                     "| Disassemble | 0 | DP3+MBA | 90 / 90 / 90 / 90 / 90 | 0, 10, …, 40 | 90.0 | 90.0 | 0 | 1.0 | v-test |"]
    assert sum(ln.startswith("| ") for ln in (tmp_path / "r" / "runs.md").read_text().splitlines()) == 1 + 6  # header + runs
    report.build(results, tmp_path / "c", fmt="csv", figures=False)
    runs = pd.read_csv(tmp_path / "c" / "runs.csv")
    assert runs.loc[(runs.task == "metaworld/shelf-place") & (runs.seed == 1), "eval_success_pct"].item() == "60/60"


def test_curves_name_each_policys_tasks_and_seeds(results, tmp_path, monkeypatch):
    """A group mean over different task sets must not pass for a comparison; per task, the seeds are named."""
    from mbabench.report import figures

    drawn = {}
    monkeypatch.setattr(figures, "_save", lambda fig, stem: drawn.setdefault(stem.name, fig) and [stem])
    summary = report.summarize(results)
    figures.learning_curves(summary, tmp_path / "learning_curves")
    figures.task_curves(summary, tmp_path / "task_curves")
    groups = [ax.get_title() for ax in drawn["learning_curves"].axes if ax.get_visible()]
    assert groups == ["MetaWorld Very Hard\n(tasks: DP3 2, DP3+MBA 1)"]  # DP3: disassemble + shelf-place
    tasks = [ax.get_title() for ax in drawn["task_curves"].axes if ax.get_visible()]
    assert tasks == ["Disassemble\n(seeds: DP3 3, DP3+MBA 1)", "Shelf Place\n(seeds: DP3 2)"]
    lines = {ln.get_label(): ln.get_ydata().tolist() for ln in drawn["task_curves"].axes[0].get_lines()}
    assert lines["DP3+MBA"] == [90.0] * 5  # seed 0's constant curve, the mean over its one seed
    # every policy with the same number of seeds: one short line
    make_run(results, "metaworld/shelf-place", "dp3_mba", 0, [0.5])
    make_run(results, "metaworld/shelf-place", "dp3_mba", 1, [0.5])
    figures.task_curves(report.summarize(results), tmp_path / "task_curves2")
    assert [ax.get_title() for ax in drawn["task_curves2"].axes if ax.get_visible()][1] == "Shelf Place (2 seeds each)"


def test_compute_table_sums_each_policys_run_time(results, tmp_path):
    """What a study cost is quoted from the report: hours per policy and in all, minutes per run."""
    from typer.testing import CliRunner

    from mbabench.cli import app

    # the fixture's runs took 60 s + seed: DP3 60, 61, 62 (disassemble), 60, 61 (shelf-place); DP3+MBA 60
    report.build(results, tmp_path / "c", fmt="csv", figures=False)
    cost = pd.read_csv(tmp_path / "c" / "compute.csv").set_index("policy")
    assert list(cost.index) == ["dp3", "dp3_mba", "all"]
    assert cost.loc["dp3", "runs"] == 5 and cost.loc["dp3", "hours"] == pytest.approx(304 / 3600, rel=1e-5)
    assert (cost.loc["dp3", "minutes_median"], cost.loc["dp3", "minutes_max"]) == pytest.approx((61 / 60, 62 / 60), rel=1e-5)
    assert cost.loc["all", "runs"] == 6 and cost.loc["all", "hours"] == pytest.approx(364 / 3600, rel=1e-5)
    report.build(results, tmp_path / "m", fmt="markdown", figures=False)
    assert "| All | 6 | 0.10 | 1.0 | 1.0–1.0 | not recorded |" in (tmp_path / "m" / "compute.md").read_text()
    res = CliRunner().invoke(app, ["report", "--results", str(results), "--format", "markdown", "--out",
                                   str(tmp_path / "cli")], env={"COLUMNS": "250"})
    assert res.exit_code == 0, res.output
    assert "compute: 0.10 h of run time over 6 finished run(s), on not recorded" in res.output


def test_compute_table_says_what_the_hours_ran_on(tmp_path):
    """GPU-hours and CPU core-hours are not the same currency: the table names each run's hardware."""
    for seed, hardware in enumerate(["NVIDIA H100 80GB HBM3", "NVIDIA H100 80GB HBM3", "cpu, 1 thread"]):
        make_run(tmp_path / "r", "metaworld/disassemble", "dp3", seed, [0.5], hardware=hardware)
    make_run(tmp_path / "r", "metaworld/disassemble", "dp3_mba", 0, [0.5], hardware="cpu, 1 thread")
    cost = compute(report.summarize(tmp_path / "r")).set_index("policy")["hardware"]
    assert cost["dp3"] == "NVIDIA H100 80GB HBM3 (2 runs); cpu, 1 thread (1 run)"
    assert cost["dp3_mba"] == "cpu, 1 thread"
    assert cost["all"] == "NVIDIA H100 80GB HBM3 (2 runs); cpu, 1 thread (2 runs)"


def test_several_formats_in_one_build_read_the_runs_once_and_write_what_each_format_alone_writes(results, tmp_path, monkeypatch):
    from mbabench.report import pipeline as build_module

    reads = []
    summarize = build_module.summarize
    monkeypatch.setattr(build_module, "summarize", lambda *a, **k: reads.append(a) or summarize(*a, **k))
    report.build(results, tmp_path / "all", fmt=["latex", "markdown", "csv"], figures=False)
    assert len(reads) == 1
    written = {p.name: p.read_text() for p in (tmp_path / "all").iterdir()}
    alone = {}
    for fmt in ("latex", "markdown", "csv"):
        report.build(results, tmp_path / fmt, fmt=fmt, figures=False)
        files = {p.name: p.read_text() for p in (tmp_path / fmt).iterdir()}
        assert not set(files) & set(alone)  # each format its own files
        alone |= files
    assert written == alone
    assert {"table1.tex", "table1.md", "table1.csv", "stats.md", "compute.csv"} <= set(written)
    with pytest.raises(MbabenchError, match="unknown format 'pdf'"):
        report.build(results, tmp_path / "bad", fmt=["latex", "pdf"])
    assert not (tmp_path / "bad").exists()


def test_a_caption_names_a_few_code_versions_and_counts_many():
    from mbabench.report.pipeline import _code_note

    assert _code_note(["0.2.0+b", "0.2.0+a", "0.2.0+b"]) == "code 0.2.0+a, 0.2.0+b"
    many = ["0.1.0+a1", "0.1.0+a1..b2.dirty", "0.1.0+b2.dirty..c3", "0.1.0+c3", "0.1.0+d4"]
    assert _code_note(many) == "code of 5 versions (each run's is in the runs table, 2 of them with uncommitted changes)"
