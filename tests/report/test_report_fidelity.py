"""The report says which protocol produced its numbers, marks top-5s of fewer than 5 evaluations,
rounds half-up in the console as in the files, and names a truncated result.json cleanly."""

import re

import pytest

from report_tree import make_run

from mbabench import report
from mbabench.errors import MbabenchError
from mbabench.results import RunKey, append_evals


def _cli(out):
    from typer.testing import CliRunner

    from mbabench.cli import app

    return CliRunner().invoke(app, ["report", "--results", str(out), "--format", "markdown"], env={"COLUMNS": "300"})


def test_captions_name_the_protocol_and_mixed_protocols_are_flagged(tmp_path):
    out = tmp_path / "results"
    make_run(out, "metaworld/disassemble", "dp3", 0, [0.5] * 5)
    rep = report.build(out, tmp_path / "rep", fmt="markdown", figures=False)
    assert rep.summary["protocol"].tolist() == ["mbabench"]
    for name in ("table1", "table2", "appendix"):
        text = (tmp_path / "rep" / f"{name}.md").read_text()
        assert "mbabench's protocol" in text and "eval.protocol=dp3" in text, name
    folder = RunKey("metaworld/disassemble", "dp3", "smoke", 1).folder(out)
    make_run(out, "metaworld/disassemble", "dp3", 1, [0.5] * 5)
    append_evals(folder, [dict(epoch=99, step=1, success_rate=0.5, n_episodes=20, mean_return=0.0, top5_so_far=0.0,
                               eval_time_s=0.0, protocol="dp3", val_action_mse=0.0)])
    report.build(out, tmp_path / "rep2", fmt="markdown", figures=False)
    assert "MIXED protocols (dp3, mbabench)" in (tmp_path / "rep2" / "table1.md").read_text()
    res = _cli(out)
    assert res.exit_code == 0 and "MIXED protocols" in res.output


def test_a_top5_of_fewer_than_5_evaluations_is_marked_in_tables_and_console(results, tmp_path):
    rep = report.build(results, tmp_path / "rep", fmt="markdown", figures=False)
    agg = rep.aggregate.set_index(["key", "policy"])
    assert agg.loc[("metaworld/shelf-place", "dp3"), "min_evals"] == 1  # seeds with 1 and 2 evaluations
    assert agg.loc[("metaworld/disassemble", "dp3"), "min_evals"] == 5
    appendix = (tmp_path / "rep" / "appendix.md").read_text()
    assert "top-5 of 1" in next(line for line in appendix.splitlines() if line.startswith("| Shelf Place |"))
    assert "top-5 of" not in next(line for line in appendix.splitlines() if line.startswith("| Disassemble |"))
    assert "'top-5 of k' = a run with only k < 5 evaluations" in appendix
    res = _cli(results)
    row = next(line for line in res.output.splitlines() if "shelf-place" in line)
    assert "top-5 of 1" in row
    assert "top-5 of" not in next(line for line in res.output.splitlines() if "disassemble" in line)


def test_console_rounds_half_up_like_the_files(tmp_path):
    out = tmp_path / "results"
    make_run(out, "metaworld/disassemble", "dp3", 0, [0.5225] * 5)  # 52.25 %
    res = _cli(out)
    row = next(line for line in res.output.splitlines() if "disassemble" in line)
    assert "52.3" in row and "52.2 " not in row
    report.build(out, tmp_path / "rep", fmt="markdown", figures=False)
    assert "52.3" in (tmp_path / "rep" / "appendix.md").read_text()


def test_a_truncated_result_json_is_one_clean_line(results):
    path = next(results.rglob("result.json"))
    path.write_text(path.read_text()[:25])
    with pytest.raises(MbabenchError) as err:
        report.build(results, results / "rep", fmt="markdown", figures=False)
    msg = str(err.value)
    assert msg.startswith(f"{path}: corrupt JSON (") and "at at" not in msg
    assert re.search(r"\(Unterminated string starting at: line \d+, column \d+\)$", msg), msg


def test_runs_of_one_suite_under_several_suite_versions_are_flagged(tmp_path):
    """DexArt's env changed between suite versions 3 and 4 (contacts, point-cloud noise): a results
    folder holding both says so in every caption and on the console, as for mixed protocols."""
    import dataclasses

    from mbabench.results import RunResult

    out = tmp_path / "results"
    make_run(out, "metaworld/disassemble", "dp3", 0, [0.5] * 5)
    make_run(out, "dexart/laptop", "dp3", 0, [0.5] * 5)
    report.build(out, tmp_path / "rep", fmt="markdown", figures=False)
    assert "MIXED suite versions" not in (tmp_path / "rep" / "table1.md").read_text()
    make_run(out, "dexart/laptop", "dp3", 1, [0.5] * 5)
    folder = RunKey("dexart/laptop", "dp3", "smoke", 1).folder(out)
    dataclasses.replace(RunResult.read(folder), suite_version=4).write(folder)
    report.build(out, tmp_path / "rep2", fmt="markdown", figures=False)
    for name in ("table1", "appendix"):
        assert "MIXED suite versions (dexart 1, 4)" in (tmp_path / "rep2" / f"{name}.md").read_text(), name
    assert "MIXED suite versions" in _cli(out).output
