"""The report verb's console table."""

from report_tree import make_run


def test_console_table_gives_each_policy_its_own_task_count(tmp_path):
    """Policies can have finished different numbers of a group's tasks; the printed group row must not
    label all of them with one count."""
    from typer.testing import CliRunner

    from mbabench.cli import app

    out = tmp_path / "results"
    make_run(out, "metaworld/disassemble", "dp3", 0, [0.5])
    make_run(out, "metaworld/shelf-place", "dp3", 0, [0.5])
    make_run(out, "metaworld/disassemble", "dp", 0, [0.5])
    res = CliRunner().invoke(app, ["report", "--results", str(out), "--format", "markdown"], env={"COLUMNS": "250"})
    assert res.exit_code == 0, res.output
    row = next(line for line in res.output.splitlines() if line.startswith("│ all"))
    assert "[2/57 tasks]" in row and "[1/57 tasks]" in row
