"""`report --from-summary`: a reader re-makes every table and statistic from the committed summary.parquet,
without the run folders (which stay out of git)."""

import shutil
import sys

import pandas as pd
import pytest
from report_tree import make_run
from typer.testing import CliRunner

from mbabench import cli, report
from mbabench.cli import app


def test_tables_from_the_summary_are_the_tables_from_the_run_folders(results, tmp_path):
    report.build(results, tmp_path / "a", fmt="markdown")
    from_folders = pd.read_parquet(results / "aggregate.parquet")
    committed = tmp_path / "committed"
    committed.mkdir()
    shutil.copy(results / "summary.parquet", committed)  # what a clone has: the Parquet, no run folders
    rep = report.build(None, tmp_path / "b", fmt="markdown", from_summary=committed / "summary.parquet")
    tables = sorted(p.name for p in (tmp_path / "a").glob("*.md"))
    assert "runs.md" in tables and "stats.md" in tables and "compute.md" in tables
    for name in tables:
        assert (tmp_path / "b" / name).read_text() == (tmp_path / "a" / name).read_text(), name
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "b" / "aggregate.parquet"), from_folders)
    assert (tmp_path / "b" / "task_curves.png").stat().st_size > 0  # the curves come from the summary's columns
    # with --out, everything goes there: a committed folder is re-made elsewhere and compared, never touched
    assert [p.name for p in committed.iterdir()] == ["summary.parquet"]
    assert committed / "summary.parquet" not in rep.files  # the input is read, never rewritten
    report.build(None, None, fmt="markdown", figures=False, from_summary=committed / "summary.parquet")
    pd.testing.assert_frame_equal(pd.read_parquet(committed / "aggregate.parquet"), from_folders)  # without: beside it
    assert (committed / "report" / "stats.md").read_text() == (tmp_path / "a" / "stats.md").read_text()


def test_study_captions_count_the_runs_the_summary_holds(tmp_path):
    out = tmp_path / "results"
    make_run(out, "metaworld/disassemble", "dp3", 0, [0.1, 0.3], profile="cpu")  # a run of studies/mba-cpu.yaml
    make_run(out, "metaworld/disassemble", "dp3_mba", 0, [0.2, 0.4], profile="cpu")
    report.build(out, tmp_path / "first", fmt="markdown", figures=False)
    res = CliRunner().invoke(app, ["report", "--study", "mba-cpu", "--from-summary", str(out / "summary.parquet"),
                                   "--format", "markdown", "--out", str(tmp_path / "r")], env={"COLUMNS": "250"})
    assert res.exit_code == 0, res.output
    assert "INTERIM, 2 of its 54 runs finished" in (tmp_path / "r" / "stats.md").read_text()


def test_bad_summary_files_are_one_line_errors(results, tmp_path, monkeypatch, capsys):
    not_parquet = tmp_path / "summary.parquet"
    not_parquet.write_text("task,policy\n")
    report.build(results, tmp_path / "a", fmt="markdown", figures=False)
    partial = tmp_path / "partial.parquet"
    pd.read_parquet(results / "summary.parquet").drop(columns=["top5_pct"]).to_parquet(partial)
    monkeypatch.setenv("COLUMNS", "300")
    for args, message in [(["--from-summary", str(tmp_path / "none.parquet")], "summary file not found"),
                          (["--from-summary", str(not_parquet)], "not a readable Parquet file"),
                          (["--from-summary", str(partial)], "not a report summary (missing column(s) top5_pct)"),
                          (["--from-summary", str(results / "summary.parquet"), "--results", str(results)],
                           "--from-summary replaces --results")]:
        monkeypatch.setattr(sys, "argv", ["mbabench", "report", *args, "--out", str(tmp_path / "r")])
        with pytest.raises(SystemExit) as exit_:
            cli.main()
        err = capsys.readouterr().err
        assert exit_.value.code == 2 and message in err and len(err.strip().splitlines()) == 1, (args, err)
    assert not (tmp_path / "r").exists()  # nothing written on a bad input


def test_report_refuses_an_out_file_before_writing_anything_next_to_the_summary(tmp_path):
    from mbabench.errors import MbabenchError

    make_run(tmp_path / "r", "metaworld/disassemble", "dp3", 0, [0.5])
    report.build(tmp_path / "r", tmp_path / "first", fmt="csv", figures=False)
    (tmp_path / "r" / "aggregate.parquet").unlink()
    (tmp_path / "afile").write_text("")
    with pytest.raises(MbabenchError, match="afile is a file, not a folder"):
        report.build(None, tmp_path / "afile", fmt="csv", from_summary=tmp_path / "r" / "summary.parquet")
    assert not (tmp_path / "r" / "aggregate.parquet").exists()
