"""The report: run folders -> summary and aggregate Parquet -> the paper's tables and learning curves.

The package, along its seams: `aggregation` (run folders -> summary -> per task / group statistics, and
the paper's numbers in the same layout), `stats` (the statistics themselves), `tables` (the table model:
cells, Table 1, Table 2, the appendix), `render` (LaTeX, Markdown, CSV), `figures` (learning curves),
and `build` (here), which ties them together for `mbabench report`.

Everything is computed from the results schema (mbabench.results) only; the statistics are stated in
`aggregation`'s docstring and in every table caption. Success rates are in percent, like the paper.

Missing runs are never averaged away silently: a task with fewer seeds than the others carries an
"n=k" marker, a group with missing tasks a "k/n tasks" marker, and a cell with nothing is "—".
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from mbabench.errors import MbabenchError
from mbabench.io import write_parquet, write_text
from mbabench.report.aggregation import (AGGREGATE_COLUMNS, ALL, GROUPS, METHODS, PAIRS, SHOWCASE, SUITE_NAMES,
                                         SUMMARY_COLUMNS, aggregate, group_members, paper_aggregate, paper_results,
                                         run_folders, summarize, summarize_run)
from mbabench.report.figures import learning_curves
from mbabench.report.render import to_csv, to_latex, to_markdown
from mbabench.report.stats import mean_std_ci
from mbabench.report.render import to_html
from mbabench.report.tables import (PAPER_STD_NOTE, PAPER_TASK_NOTE, STD_NOTE, TASK_STD_NOTE, Cell, Table, appendix,
                                    by_key, format_number, motion_table, table1, table2, task_title)

FORMATS = ("latex", "markdown", "csv", "html")
__all__ = ["AGGREGATE_COLUMNS", "ALL", "FORMATS", "GROUPS", "METHODS", "PAIRS", "SHOWCASE", "SUITE_NAMES",
           "SUMMARY_COLUMNS", "Cell", "Report", "Table", "aggregate", "appendix", "build", "by_key", "format_number",
           "group_members", "learning_curves", "mean_std_ci", "paper_aggregate", "paper_results", "run_folders",
           "summarize", "summarize_run", "table1", "table2", "task_title", "to_csv", "to_html", "to_latex", "to_markdown"]


@dataclasses.dataclass
class Report:
    files: list[Path]
    summary: object | None  # DataFrame (None with --paper-only)
    aggregate: object | None
    tables: list[Table]
    missing: int  # (task, policy, seed) combinations of the observed grid with no finished run


def build(results: Path | str | None = Path("results"), out: Path | str | None = None, fmt: str = "latex",
          paper_only: bool = False, profile: str | None = None, compare_paper: bool = True,
          figures: bool = True) -> Report:
    """Write summary/aggregate Parquet (into `results`), the three tables in `fmt` and the learning curves (into `out`).

    MBA runs add a fourth table, their predicted-motion error beside their success. `html` writes one
    self-contained page, `<out>/report.html`, with all tables, the curves and the rollout videos.
    """
    if fmt not in FORMATS:
        raise MbabenchError(f"unknown format {fmt!r}; valid: {', '.join(FORMATS)}")
    files: list[Path] = []
    summary = agg = None
    if paper_only:
        ours, note, task_note, paper = None, PAPER_STD_NOTE, PAPER_TASK_NOTE, paper_aggregate()
        out = Path(out) if out is not None else Path("results/report")
    else:
        if results is None:
            raise MbabenchError("give --results (the sweep's --out folder) or --paper-only")
        results = Path(results)
        summary = summarize(results, profile)
        agg = aggregate(summary)
        out = Path(out) if out is not None else results / "report"
        write_parquet(summary, results / "summary.parquet")
        write_parquet(agg, results / "aggregate.parquet")
        files += [results / "summary.parquet", results / "aggregate.parquet"]
        ours, paper = agg, paper_aggregate(like=summary)
        prof = summary["profile"].iloc[0]
        ours_note = (f"Ours: profile '{prof}', {summary['seed'].nunique()} seed(s), "
                     f"code {', '.join(sorted(summary['code_version'].unique()))}")
        note = (f"{ours_note}; {STD_NOTE}; '—' = no finished run, 'n=k' = fewer seeds than the others, "
                "'k/n tasks' = a group with missing tasks")
        task_note = f"{ours_note}; {TASK_STD_NOTE}; '—' = no finished run, 'n=k' = fewer seeds than the others"
        if compare_paper:
            note += "; paper = MBA's published per-task numbers, aggregated the same way over the same tasks"
            task_note += "; paper = MBA's published per-task numbers"
    paper_idx = by_key(paper) if (paper_only or compare_paper) else None
    ours_idx = by_key(ours) if ours is not None else None
    tables = [table1(ours_idx, paper_idx, note), table2(ours_idx, paper_idx, task_note), appendix(ours_idx, paper_idx, note)]
    keys = {"table1": [*GROUPS, ALL], "table2": list(SHOWCASE),
            "appendix": [k for g in GROUPS for k in (*group_members(g), g)]}
    motion = motion_table(summary)
    if motion is not None:
        tables.append(motion)
    out.mkdir(parents=True, exist_ok=True)
    missing = 0
    if summary is not None:
        grid = summary["task"].nunique() * summary["policy"].nunique() * summary["seed"].nunique()
        missing = grid - len(summary)
    curves = learning_curves(results, summary, out / "learning_curves") if (summary is not None and figures) else []
    if fmt == "html":
        from mbabench.report.html import PAGE, page

        title = "MBA paper tables" if paper_only else f"mbabench report: {results}"
        path = out / PAGE
        write_text(path, page(title, tables, None if paper_only else results, summary,
                              next((p for p in curves if p.suffix == ".png"), None)))
        return Report(files=files + curves + [path], summary=summary, aggregate=agg, tables=tables, missing=missing)
    for t in tables:
        if t.name == "motion" and fmt == "csv":
            path, text = out / "motion.csv", summary[summary["motion_translation_cm"].notna()].to_csv(index=False, float_format="%.4g")
        elif fmt == "latex":
            path, text = out / f"{t.name}.tex", to_latex(t)
        elif fmt == "markdown":
            path, text = out / f"{t.name}.md", to_markdown(t)
        else:
            path = out / f"{t.name}.csv"
            text = to_csv(ours, paper if (paper_only or compare_paper) else None, keys[t.name])
        write_text(path, text)
        files.append(path)
    files += curves
    return Report(files=files, summary=summary, aggregate=agg, tables=tables, missing=missing)
