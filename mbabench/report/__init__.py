"""The report: run folders -> summary and aggregate Parquet -> the paper's tables, the paired
statistics of MBA against its base policy, a forest plot and learning curves.

The package, along its seams: `aggregation` (run folders -> summary -> per task / group statistics, and
the paper's numbers in the same layout), `stats` (the statistics themselves: intervals, bootstrap,
wins / ties / losses, signed-rank test), `paired` (MBA against its base policy per (task, seed), per task
and over tasks, ours and the paper's), `tables` (the table model: cells, Table 1, Table 2, the appendix,
the statistics tables), `render` (LaTeX, Markdown, CSV), `figures` (learning curves per group and per task, the forest plot),
`variance` (the spread split into demo set, training seed and residual, beside the evaluation episodes' noise),
and `build` (here), which ties them together for `mbabench report`.

Everything is computed from the results schema (mbabench.results) only; the statistics are stated in
`aggregation`'s docstring and in every table caption. Success rates are in percent, like the paper.

Missing runs are never averaged away silently: a task with fewer seeds than the others carries an
"n=k" marker, a group with missing tasks a "k/n tasks" marker, and a cell with nothing is "—".
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.io import check_writable_dir, ensure_dir, write_parquet, write_text
from mbabench.report.aggregation import (AGGREGATE_COLUMNS, ALL, GROUPS, METHODS, PAIRS, SHOWCASE, SUITE_NAMES,
                                         SUMMARY_COLUMNS, aggregate, compute, group_members, merge_summaries, paper_aggregate, paper_results, read_summary,
                                         run_folders, summarize, summarize_run)
from mbabench.report.figures import forest_plot, learning_curves, task_curves, variance_bars
from mbabench.report.paired import (at_floor, check_pairs, metric_sensitivity, paired_deltas, paired_summary, pairs_in,
                                    paper_deltas, parse_pairs, unpaired)
from mbabench.report.render import to_csv, to_html, to_latex, to_markdown
from mbabench.report.stats import TIE_POINTS, bootstrap_ci, mean_std_ci, over_tasks, signed_rank, wins_ties_losses
from mbabench.report.tables import (FEW_EVALS_NOTE, PAPER_STD_NOTE, PAPER_TASK_NOTE, STD_NOTE, TASK_STD_NOTE, Cell,
                                    Table, appendix, by_key, compute_table, format_number, motion_table, paired_table, protocol_note, runs_table,
                                    suite_version_note,
                                    sensitivity_table,
                                    stats_table, table1, table2, task_title, variance_table)
from mbabench.report.variance import decompose, has_design

FORMATS = ("latex", "markdown", "csv", "html")
_EXT = {"latex": "tex", "markdown": "md", "csv": "csv"}
__all__ = ["AGGREGATE_COLUMNS", "ALL", "FORMATS", "GROUPS", "METHODS", "PAIRS", "SHOWCASE", "SUITE_NAMES",
           "SUMMARY_COLUMNS", "TIE_POINTS", "Cell", "Report", "Table", "aggregate", "appendix", "bootstrap_ci",
           "build", "by_key", "compute", "forest_plot", "format_number", "group_members", "learning_curves", "mean_std_ci",
           "task_curves",
           "over_tasks", "paired_deltas", "paired_summary", "paired_table", "paper_aggregate", "paper_deltas",
           "paper_results", "parse_pairs", "protocol_note", "read_summary", "run_folders", "signed_rank", "stats_table", "summarize", "summarize_run",
           "table1", "table2", "task_title", "to_csv", "to_html", "to_latex", "to_markdown", "unpaired",
           "wins_ties_losses"]


@dataclasses.dataclass
class Report:
    files: list[Path]
    summary: object | None  # DataFrame (None with --paper-only)
    aggregate: object | None
    tables: list[Table]
    missing: int  # (task, policy, seed) combinations of the observed grid with no finished run
    paired: object | None = None  # per-task paired Δ (mbabench.report.paired), ours and the paper's
    paired_summary: object | None = None  # the same over tasks: mean Δ, CI, W/T/L, Wilcoxon
    unpaired: list[str] = dataclasses.field(default_factory=list)  # pairs left out: evaluated on different episodes
    floor: list[str] = dataclasses.field(default_factory=list)  # ours' tasks where neither policy learned (paired.at_floor)
    compute: object | None = None  # run time per policy and in all (aggregation.compute); None with --paper-only


def build(results: Path | str | None = Path(C.DEFAULT_OUT), out: Path | str | None = None, fmt: str | Sequence[str] = "latex",
          paper_only: bool = False, profile: str | None = None, compare_paper: bool = True,
          figures: bool = True, tie: float = TIE_POINTS, scope: str = "", from_summary: Path | str | None = None,
          extra_summaries: Sequence[Path | str] = (), task_sets: dict[str, list[str]] | None = None,
          only_runs=None, pairs: Sequence[tuple[str, str]] | None = None) -> Report:
    """Write summary/aggregate/paired Parquet (into `results`), the paper's three tables and the statistics
    tables (`stats`: over tasks, `paired`: per task) in `fmt` (one format or several: the runs are read and
    the statistics computed once), the forest plot and the learning curves (into `out`).
    With `paper_only`, the same from the paper's per-task numbers alone, the Parquet (the paper's aggregate and
    paired statistics) into `out`.

    `scope` (e.g. "study mba-cpu: 6 of its 54 runs finished") goes into every caption of ours, so a
    table of an unfinished study says it is one.

    `from_summary` (a summary.parquet this function wrote, e.g. the one committed in results/) replaces
    the run folders: everything is re-made from it, the Parquet outputs next to it (it is not rewritten),
    the tables into `out` (default: its folder's report/); the html page then has no videos.

    `extra_summaries` (summary.parquet files, e.g. a study's committed one and those it reuses) add the runs
    they hold that have no run folder under `results` and, with `only_runs` (a set of (task, policy, profile,
    seed, demo_seed)), are among those; a run folder wins over a summary row of the same run.
    The summary written into `results` then holds both, so it alone can resume the record on another machine.

    `task_sets` (a study's labelled grids, the first the primary) add its endpoints: the paired statistics
    per set, per group within the primary and without its floor tasks (`endpoints`), Spearman's ρ between
    our per-task Δ and the paper's (`correlation`) and their scatter (`scatter.png/pdf`).

    `pairs` ((base, other), e.g. [("dp3", "flow")]) replaces the default pairing of every base with its
    +MBA variant in the paired statistics, tables and forest plot; the paper's numbers join the pairs it has.

    Runs on ≥ 2 demo sets crossed with ≥ 2 training seeds of a task add `variance.parquet` (into `results`), the
    `variance` table and its figure (`variance.png/pdf`): the split of top-5's and Δ's variance (`variance`).

    MBA runs add the `motion` table: their predicted-motion error beside their success. `runs` lists
    every finished run with its learning curve, `compute` what the runs cost (hours per policy). `html` writes
    one self-contained page, `<out>/report.html`, with every table, the figures and the rollout videos.
    """
    import pandas as pd

    formats = [fmt] if isinstance(fmt, str) else list(dict.fromkeys(fmt))
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise MbabenchError(f"unknown format {(bad or [''])[0]!r}; valid: {', '.join(FORMATS)}")
    files: list[Path] = []
    summary = agg = cost = None
    if paper_only:
        ours_note = None
        ours, note, task_note, paper = None, PAPER_STD_NOTE, PAPER_TASK_NOTE, paper_aggregate()
        out = check_writable_dir(ensure_dir(out if out is not None else Path(C.DEFAULT_OUT) / "paper"))
        write_parquet(paper, out / "aggregate.parquet")  # the paper's numbers in our aggregate layout
        files.append(out / "aggregate.parquet")
    else:
        if from_summary is not None:
            summary = read_summary(from_summary, profile)
            results = Path(from_summary).parent
        elif results is None:
            raise MbabenchError("give --results (the sweep's --out folder) or --paper-only")
        else:
            results = Path(results)
            summary = (merge_summaries(results, extra_summaries, profile, only=only_runs) if extra_summaries
                       else summarize(results, profile))
        out = ensure_dir(out if out is not None else results / "report")  # before anything is written
        check_writable_dir(results)
        check_writable_dir(out)
        if from_summary is None:
            write_parquet(summary, results / "summary.parquet")
            files.append(results / "summary.parquet")
        agg = aggregate(summary)
        write_parquet(agg, results / "aggregate.parquet")
        files.append(results / "aggregate.parquet")
        ours, paper = agg, paper_aggregate(like=summary)
        prof = summary["profile"].iloc[0]
        per_run = summary.groupby(["task", "policy"]).size()  # seeds per task and policy
        n_demo = summary["demo_seed"].nunique()  # one demo set (the paper's design) goes unsaid
        unit, units = ("seed(s)", "seeds") if n_demo == 1 else ("runs", "runs")
        seeds = (f"{per_run.max()} {unit}" if per_run.min() == per_run.max()
                 else f"{per_run.min()}–{per_run.max()} {units} per task and policy")
        if n_demo > 1:
            seeds += f" (training seeds × {n_demo} demo sets: ± includes the demo set)"
        ours_note = (f"Ours{f' ({scope})' if scope else ''}: profile '{prof}', {seeds}, "
                     f"code {', '.join(sorted(summary['code_version'].unique()))}, {protocol_note(summary['protocol'])}"
                     + (f", {mixed}" if (mixed := suite_version_note(summary)) else ""))
        note = (f"{ours_note}; {STD_NOTE}; '—' = no finished run, 'n=k' = fewer seeds than the others, "
                f"'k/n tasks' = a group with missing tasks; {FEW_EVALS_NOTE}")
        task_note = (f"{ours_note}; {TASK_STD_NOTE}; '—' = no finished run, 'n=k' = fewer seeds than the others; "
                     f"{FEW_EVALS_NOTE}")
        if compare_paper:
            note += "; paper = MBA's published per-task numbers, aggregated the same way over the same tasks"
            task_note += "; paper = MBA's published per-task numbers"
    paper_idx = by_key(paper) if (paper_only or compare_paper) else None
    ours_idx = by_key(ours) if ours is not None else None
    keys = {"table1": [*GROUPS, ALL], "table2": list(SHOWCASE),
            "appendix": [k for g in GROUPS for k in (*group_members(g), g)]}
    # (table, its CSV): the paper's tables as ours-and-paper rows, the others as the frame they show
    paper_csv = paper if (paper_only or compare_paper) else None
    outputs: list[tuple[Table, object]] = [
        (t, lambda name=t.name: to_csv(ours, paper_csv, keys[name]))
        for t in (table1(ours_idx, paper_idx, note), table2(ours_idx, paper_idx, task_note), appendix(ours_idx, paper_idx, note))]
    motion = motion_table(summary)
    if motion is not None:
        outputs.append((motion, lambda: summary[summary["motion_translation_cm"].notna()].to_csv(index=False, float_format="%.4g")))
    runs = runs_table(summary, ours_note)
    if runs is not None:  # the summary itself, its learning curves as "a/b/c"
        joined = {c: summary[c].map(lambda xs: "/".join(f"{x:g}" for x in xs)) for c in ("eval_epochs", "eval_success_pct")}
        outputs.append((runs, lambda: summary.assign(**joined).to_csv(index=False, float_format="%.4g")))
    if summary is not None:
        cost = compute(summary)
        outputs.append((compute_table(cost, ours_note), lambda: cost.to_csv(index=False, float_format="%.6g")))
    # Paired statistics: ours (when both policies of a pair ran on a task) next to the paper's.
    if paper_only:
        deltas = paper_deltas(tie)
        stats_rows = paired_summary(deltas, tie)
        stats_note, parquet_dir = "The paper's per-task numbers", out
    else:
        if pairs is not None:
            check_pairs(summary, pairs)
        ours_deltas = paired_deltas(summary, tie, pairs=pairs)
        deltas = ours_deltas
        if compare_paper and len(ours_deltas):  # the paper's numbers for the pairs we ran
            theirs = paper_deltas(tie, pairs_in(ours_deltas))
            deltas = pd.concat([ours_deltas, theirs], ignore_index=True)
        stats_rows = paired_summary(deltas, tie, same_tasks_as=ours_deltas)
        stats_note, parquet_dir = ours_note + ("; paper = MBA's published per-task numbers" if compare_paper else ""), results
    if len(stats_rows):
        records = stats_rows.to_dict("records")
        parquets = {"paired": deltas, "paired_summary": stats_rows}
        # over tasks, per task, and (ours) the same over tasks on two other run metrics: does the finding
        # depend on top-5?
        frames = [(stats_table(records, tie, stats_note), stats_rows), (paired_table(deltas, stats_note, tie), deltas)]
        if not paper_only:
            sens = metric_sensitivity(summary, tie, pairs)
            parquets["sensitivity"] = sens
            frames.append((sensitivity_table(sens.to_dict("records"), tie, stats_note), sens))
        if task_sets and not paper_only and len(ours_deltas):
            from mbabench.report.endpoints import correlation_rows, endpoint_rows
            from mbabench.report.tables import correlation_table, endpoints_table

            ends = endpoint_rows(deltas, task_sets, tie)
            parquets["endpoints"] = ends
            frames.append((endpoints_table(ends.to_dict("records"), tie, stats_note), ends))
            if compare_paper:
                corr = correlation_rows(deltas, task_sets)
                parquets["correlation"] = corr
                frames.append((correlation_table(corr.to_dict("records"), stats_note), corr))
        for name, df in parquets.items():
            write_parquet(df, parquet_dir / f"{name}.parquet")
            files.append(parquet_dir / f"{name}.parquet")
        outputs += [(t, lambda frame=frame: frame.to_csv(index=False, float_format="%.6g")) for t, frame in frames]
    variance_rows = None
    if summary is not None and has_design(summary):  # several demo sets and seeds of a task: split the spread
        variance_rows = decompose(summary)
        write_parquet(variance_rows, results / "variance.parquet")
        files.append(results / "variance.parquet")
        outputs.append((variance_table(variance_rows.to_dict("records"), ours_note),
                        lambda: variance_rows.to_csv(index=False, float_format="%.6g")))
    tables = [t for t, _ in outputs]
    render = {"latex": to_latex, "markdown": to_markdown}
    for f in formats:
        if f == "html":
            continue  # one page at the end
        for t, csv_text in outputs:
            path = out / f"{t.name}.{_EXT[f]}"
            write_text(path, csv_text() if f == "csv" else render[f](t))
            files.append(path)
    if figures and len(stats_rows):
        files += forest_plot(deltas, records, out / "forest", tie)
        if "correlation" in parquets:
            from mbabench.report.figures import delta_scatter

            files += delta_scatter(deltas, task_sets, parquets["correlation"], out / "scatter")
    if figures and variance_rows is not None and len(variance_rows):
        files += variance_bars(variance_rows.to_dict("records"), out / "variance")
    missing = 0
    if summary is not None:
        grid = (summary["task"].nunique() * summary["policy"].nunique() * summary["seed"].nunique()
                * summary["demo_seed"].nunique())
        missing = grid - len(summary)
        if figures:
            files += learning_curves(summary, out / "learning_curves")
            files += task_curves(summary, out / "task_curves")
    if "html" in formats:
        from mbabench.report.html import PAGE, page

        pngs = [p for p in files if p.suffix == ".png"]
        title = "MBA: the paper's tables" if paper_only else f"mbabench report: {results}"
        videos = None if paper_only or from_summary is not None else results  # the videos live in the run folders
        write_text(out / PAGE, page(title, tables, videos, summary, pngs))
        files.append(out / PAGE)
    return Report(files=files, summary=summary, aggregate=agg, tables=tables, missing=missing,
                  paired=deltas if len(stats_rows) else None, paired_summary=stats_rows if len(stats_rows) else None,
                  unpaired=unpaired(summary, pairs) if summary is not None else [], compute=cost,
                  floor=at_floor(deltas) if len(stats_rows) else [])
