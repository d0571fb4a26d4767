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
    assert "(2/57 tasks, top-5 of 1)" in row and "(1/57 tasks, top-5 of 1)" in row


def test_console_paired_statistics_round_like_the_files(tmp_path):
    """The console's mean Δ [CI] is the stats table's, half-up rounded (-5.35 -> -5.4, not Python's -5.3)."""
    from typer.testing import CliRunner

    from mbabench.cli import app

    out = tmp_path / "results"
    # Δ = -10 and -0.7 points: mean -5.35, which Python's format rounds to -5.3 and the tables to -5.4.
    for task, (a, b) in {"metaworld/disassemble": (0.1, 0.0), "metaworld/bin-picking": (0.2, 0.193)}.items():
        make_run(out, task, "dp3", 0, [a])
        make_run(out, task, "dp3_mba", 0, [b])
    res = CliRunner().invoke(app, ["report", "--results", str(out), "--format", "markdown", "--no-paper"],
                             env={"COLUMNS": "250"})
    assert res.exit_code == 0, res.output
    row = next(ln for ln in (out / "report" / "stats.md").read_text().splitlines() if "| ours |" in ln)
    cell = row.split("|")[4].strip()  # "mean Δ [95% CI]"
    assert cell == "-5.4" and f" {cell} │" in res.output, (cell, res.output)  # 2 tasks: no interval


def test_console_cells_are_the_files_cells(results):
    """Each task's number on the console is the appendix file's cell for it (bold marks aside), and each row of
    the console's statistics table is a row of stats.md: one builder, two renderers."""
    from typer.testing import CliRunner

    from mbabench.cli import app
    from mbabench.report.tables import task_title

    res = CliRunner().invoke(app, ["report", "--results", str(results), "--format", "markdown", "--no-paper"],
                             env={"COLUMNS": "250"})
    assert res.exit_code == 0, res.output
    rep = results / "report"
    appendix = {ln.split("|")[1].strip(): [c.strip().replace("**", "") for c in ln.split("|")[2:-1]]
                for ln in (rep / "appendix.md").read_text().splitlines() if ln.startswith("| ")}
    for task in ("metaworld/disassemble", "metaworld/shelf-place"):
        console = next(ln for ln in res.output.splitlines() if ln.startswith(f"│ {task} "))
        dp3, dp3_mba = [c.strip() for c in console.split("│")[2:4]]
        assert [dp3, dp3_mba] == appendix[task_title(task)][:2], (console, appendix[task_title(task)])
    stats = [[c.strip() for c in ln.split("|")[1:-1]] for ln in (rep / "stats.md").read_text().splitlines()
             if ln.startswith("| DP3")]
    shown = [[c.strip() for c in ln.split("│")[1:-1]] for ln in res.output.splitlines() if ln.startswith("│ DP3")]
    assert stats and shown == stats


def test_console_renderer_prints_cells_literally_and_aligns_numbers_right():
    from rich.console import Console

    from mbabench.report.render import to_console
    from mbabench.report.tables import Cell, Table

    t = Table("t", "a caption [not markup]", [[("Name", 1), ("Value", 1)]],
              [[Cell(label="[bold]x[/]"), Cell(mean=52.25, std=1.0, note="n=2")], "rule", ("section", "group"),
               [Cell(label="y"), Cell()]])
    console = Console(width=80, record=True)
    console.print(to_console(t))
    text = console.export_text()
    assert "a caption [not markup]" in text and "[bold]x[/]" in text and "52.3 ± 1.0 (n=2)" in text
    row = next(line for line in text.splitlines() if line.startswith("│ y"))
    assert row.rstrip().endswith("— │")  # a number column is right-aligned, a missing cell is "—"
