"""`mbabench report` from end to end, in its stages: read the runs (or the paper's numbers) and write
their Parquet, make the paper's tables and ours, the paired statistics, the variance split, then
render every table in every format, draw the figures and, for `html`, the one page.

Every stage adds (table, its CSV) pairs to the outputs and the paths it wrote to the files, in the
order the report lists them; nothing is rendered before every statistic is known.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.io import check_writable_dir, ensure_dir, write_parquet, write_text
from mbabench.report.aggregation import (ALL, GROUPS, SHOWCASE, aggregate, compute, group_members, merge_summaries,
                                         paper_aggregate, read_summary, summarize)
from mbabench.report.figures import forest_plot, learning_curves, task_curves, variance_bars
from mbabench.report.paired import (METRICS, PRIMARY_METRIC, at_floor, check_pairs, metric_sensitivity, paired_deltas,
                                    paired_summary, pairs_in, paper_deltas, unpaired)
from mbabench.report.render import to_csv, to_latex, to_markdown
from mbabench.report.stats import TIE_POINTS
from mbabench.report.stats_tables import paired_table, sensitivity_table, stats_table, variance_table
from mbabench.report.tables import (FEW_EVALS_NOTE, PAPER_STD_NOTE, PAPER_TASK_NOTE, STD_NOTE, TASK_STD_NOTE, Table,
                                    appendix, by_key, compute_table, motion_table, protocol_note, runs_table,
                                    suite_version_note, table1, table2)
from mbabench.report.variance import decompose, has_design

FORMATS = ("latex", "markdown", "csv", "html")
_EXT = {"latex": "tex", "markdown": "md", "csv": "csv"}
PAPER_NOTE = "paper = MBA's published per-task numbers"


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
    tie: float = TIE_POINTS  # the tie margin (points), which the floor rule uses too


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
    the run folders: everything is re-made from it (it is never rewritten), the tables and the Parquet outputs
    into `out`; without `out`, the tables into its folder's report/ and the Parquet next to it, where the
    committed ones lie. The html page then has no videos.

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
    formats = _check_formats(fmt)
    src = (_paper_inputs(out) if paper_only else
           _our_inputs(results, out, profile, compare_paper, scope, from_summary, extra_summaries, only_runs, pairs))
    _result_tables(src, compare_paper)
    paired = _paired_statistics(src, compare_paper, tie, pairs, task_sets)
    variance_rows = _variance(src)
    tables = [t for t, _ in src.outputs]
    _write_tables(src, formats)
    if figures:
        _draw_figures(src, paired, variance_rows, tie, task_sets)
    if "html" in formats:
        _write_page(src, tables, from_summary is not None)
    summary, found = src.summary, len(paired.rows) > 0
    return Report(files=src.files, summary=summary, aggregate=src.agg, tables=tables, missing=_missing(summary),
                  paired=paired.deltas if found else None, paired_summary=paired.rows if found else None,
                  unpaired=unpaired(summary, pairs) if summary is not None else [], compute=src.cost,
                  floor=at_floor(paired.deltas) if found else [], tie=tie)


@dataclasses.dataclass
class _Inputs:
    """What the tables are made of, where they go, and what the stages have made so far."""

    out: Path  # the tables and figures (and, with --paper-only, the Parquet)
    results: Path | None  # ours' Parquet (None with --paper-only)
    summary: object | None  # ours: one row per run (None with --paper-only)
    agg: object | None  # ours, aggregated
    paper: object  # the paper's numbers in the aggregate layout
    ours_note: str | None  # what ours are: profile, seeds, code, protocol (None with --paper-only)
    note: str  # the caption of Table 1 and the appendix
    task_note: str  # the caption of Table 2
    files: list[Path] = dataclasses.field(default_factory=list)
    outputs: list[tuple[Table, object]] = dataclasses.field(default_factory=list)  # (table, a callable giving its CSV)
    cost: object | None = None  # aggregation.compute (ours)

    @property
    def paper_only(self) -> bool:
        return self.summary is None

    def parquet(self, frame, path: Path) -> None:
        write_parquet(frame, path)
        self.files.append(path)


def _check_formats(fmt: str | Sequence[str]) -> list[str]:
    formats = [fmt] if isinstance(fmt, str) else list(dict.fromkeys(fmt))
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise MbabenchError(f"unknown format {(bad or [''])[0]!r}; valid: {', '.join(FORMATS)}")
    return formats


def _paper_inputs(out) -> _Inputs:
    """--paper-only: the paper's per-task numbers, aggregated as ours are, into `out` (default runs/paper)."""
    paper = paper_aggregate()
    out = check_writable_dir(ensure_dir(out if out is not None else Path(C.DEFAULT_OUT) / "paper"))
    src = _Inputs(out, None, None, None, paper, None, PAPER_STD_NOTE, PAPER_TASK_NOTE)
    src.parquet(paper, out / "aggregate.parquet")  # the paper's numbers in our aggregate layout
    return src


def _our_inputs(results, out, profile, compare_paper, scope, from_summary, extra_summaries, only_runs,
                pairs=None) -> _Inputs:
    """Ours: the runs' summary (from the run folders, the summaries they extend, or one summary.parquet),
    its aggregate written into `results`, and the captions saying what the runs are. `pairs` naming a
    policy the runs do not have is refused here, before any folder or file is made."""
    if from_summary is not None:
        summary = read_summary(from_summary, profile)
        # `out` holds everything made from it, so a committed report can be re-made elsewhere and compared
        results = Path(out) if out is not None else Path(from_summary).parent
    elif results is None:
        raise MbabenchError("give --results (the sweep's --out folder) or --paper-only")
    else:
        results = Path(results)
        summary = (merge_summaries(results, extra_summaries, profile, only=only_runs) if extra_summaries
                   else summarize(results, profile))
    if pairs is not None:
        check_pairs(summary, pairs)
    out = ensure_dir(out if out is not None else results / "report")  # before anything is written
    check_writable_dir(results)
    check_writable_dir(out)
    ours_note = _ours_note(summary, scope)
    note = (f"{ours_note}; {STD_NOTE}; '—' = no finished run, 'n=k' = fewer seeds than the others, "
            f"'k/n tasks' = a group with missing tasks; {FEW_EVALS_NOTE}")
    task_note = (f"{ours_note}; {TASK_STD_NOTE}; '—' = no finished run, 'n=k' = fewer seeds than the others; "
                 f"{FEW_EVALS_NOTE}")
    if compare_paper:
        note += f"; {PAPER_NOTE}, aggregated the same way over the same tasks"
        task_note += f"; {PAPER_NOTE}"
    src = _Inputs(out, results, summary, None, paper_aggregate(like=summary), ours_note, note, task_note)
    if from_summary is None:
        src.parquet(summary, results / "summary.parquet")
    src.agg = aggregate(summary)
    src.parquet(src.agg, results / "aggregate.parquet")
    return src


def _ours_note(summary, scope: str) -> str:
    """What every caption of ours says the runs are: the profile, seeds (and demo sets), code and protocol."""
    per_run = summary.groupby(["task", "policy"]).size()  # seeds per task and policy
    n_demo = summary["demo_seed"].nunique()  # one demo set (the paper's design) goes unsaid
    unit, units = ("seed(s)", "seeds") if n_demo == 1 else ("runs", "runs")
    seeds = (f"{per_run.max()} {unit}" if per_run.min() == per_run.max()
             else f"{per_run.min()}–{per_run.max()} {units} per task and policy")
    if n_demo > 1:
        seeds += f" (training seeds × {n_demo} demo sets: ± includes the demo set)"
    return (f"Ours{f' ({scope})' if scope else ''}: profile '{summary['profile'].iloc[0]}', {seeds}, "
            f"{_code_note(summary['code_version'])}, {protocol_note(summary['protocol'])}"
            + (f", {mixed}" if (mixed := suite_version_note(summary)) else ""))


def _code_note(code_versions) -> str:
    """The code the runs were made with: a few versions by name; many (a long study, resumed across commits,
    'a..b' where a run started on a and finished on b) by count, each run's being in the runs table."""
    versions = sorted(set(code_versions))
    if len(versions) <= 3:
        return f"code {', '.join(versions)}"
    dirty = sum(".dirty" in v for v in versions)
    changed = f", {dirty} of them with uncommitted changes" if dirty else ""
    return f"code of {len(versions)} versions (each run's is in the runs table{changed})"


def _result_tables(src: _Inputs, compare_paper: bool) -> None:
    """The paper's three tables (ours beside the paper's), and ours' motion, runs and compute tables."""
    summary, with_paper = src.summary, src.paper_only or compare_paper
    ours = src.agg
    paper_idx = by_key(src.paper) if with_paper else None
    ours_idx = by_key(ours) if ours is not None else None
    keys = {"table1": [*GROUPS, ALL], "table2": list(SHOWCASE),
            "appendix": [k for g in GROUPS for k in (*group_members(g), g)]}
    # (table, its CSV): the paper's tables as ours-and-paper rows, the others as the frame they show
    paper_csv = src.paper if with_paper else None
    src.outputs += [(t, lambda name=t.name: to_csv(ours, paper_csv, keys[name]))
                    for t in (table1(ours_idx, paper_idx, src.note), table2(ours_idx, paper_idx, src.task_note),
                              appendix(ours_idx, paper_idx, src.note))]
    motion = motion_table(summary, src.ours_note)
    if motion is not None:
        src.outputs.append((motion, lambda: summary[summary["motion_translation_cm"].notna()].to_csv(index=False,
                                                                                                   float_format="%.4g")))
    runs = runs_table(summary, src.ours_note)
    if runs is not None:  # the summary itself, its learning curves as "a/b/c"
        joined = {c: summary[c].map(lambda xs: "/".join(f"{x:g}" for x in xs)) for c in ("eval_epochs", "eval_success_pct")}
        src.outputs.append((runs, lambda: summary.assign(**joined).to_csv(index=False, float_format="%.4g")))
    if summary is not None:
        cost = src.cost = compute(summary)
        src.outputs.append((compute_table(cost, src.ours_note), lambda: cost.to_csv(index=False, float_format="%.6g")))


@dataclasses.dataclass
class _Paired:
    """The paired statistics: per task (`deltas`, ours and the paper's) and over tasks (`rows`)."""

    deltas: object
    rows: object
    correlation: object | None = None  # Spearman's ρ of ours' Δ and the paper's, per task set
    endpoints: object | None = None  # a study's: the statistics per task set (the first the primary endpoint)


def _paired_statistics(src: _Inputs, compare_paper: bool, tie: float, pairs, task_sets) -> _Paired:
    """MBA (or `pairs`' other policy) against its base: ours, where both ran on a task, next to the paper's;
    their Parquet and tables, and (ours) the same on two other run metrics and the study's endpoints."""
    import pandas as pd

    summary = src.summary
    if src.paper_only:
        ours_deltas = deltas = paper_deltas(tie)
        rows = paired_summary(deltas, tie)
        note, parquet_dir = "The paper's per-task numbers", src.out
    else:
        # Δ on each run metric (top-5 the primary; the others for the sensitivity table and a study's endpoints)
        by_metric = {m: paired_deltas(summary, tie, m, pairs) for m in METRICS}  # `pairs` was checked with the summary
        ours_deltas = deltas = by_metric[PRIMARY_METRIC]
        if compare_paper and len(ours_deltas):  # the paper's numbers for the pairs we ran
            deltas = pd.concat([ours_deltas, paper_deltas(tie, pairs_in(ours_deltas))], ignore_index=True)
        rows = paired_summary(deltas, tie, same_tasks_as=ours_deltas)
        paper_part = f"; {PAPER_NOTE}" if compare_paper else ""
        note, parquet_dir = src.ours_note + paper_part, src.results
    paired = _Paired(deltas, rows)
    if not len(rows):
        return paired
    parquets = {"paired": deltas, "paired_summary": rows}
    # A study's sets together are not its primary endpoint (its controls are in): a reader of `stats` must not take
    # them for it. Said right after what ours are, before the paper's part of the note.
    pooled_note = note
    if task_sets and len(task_sets) > 1 and not src.paper_only:
        pooled_note = (f"{src.ours_note}; ours pool every task of the study, its sets {' and '.join(task_sets)} "
                       f"together: not its pre-registered primary endpoint, which is in the endpoints table{paper_part}")
    # over tasks, per task, and (ours) the same over tasks on two other run metrics: does the finding depend on top-5?
    frames = [(stats_table(rows.to_dict("records"), tie, pooled_note), rows), (paired_table(deltas, note, tie), deltas)]
    if not src.paper_only:
        sens = parquets["sensitivity"] = metric_sensitivity(by_metric, tie)
        frames.append((sensitivity_table(sens.to_dict("records"), tie, pooled_note), sens))
        if task_sets and len(ours_deltas):
            secondary = {m: d for m, d in by_metric.items() if m != PRIMARY_METRIC}
            frames += _endpoints(deltas, task_sets, tie, note, compare_paper, parquets, secondary)
            paired.correlation, paired.endpoints = parquets.get("correlation"), parquets["endpoints"]
    for name, df in parquets.items():
        src.parquet(df, parquet_dir / f"{name}.parquet")
    src.outputs += [(t, lambda frame=frame: frame.to_csv(index=False, float_format="%.6g")) for t, frame in frames]
    return paired


def _endpoints(deltas, task_sets, tie: float, note: str, compare_paper: bool, parquets: dict, metric_deltas) -> list:
    """A study's endpoints (per task set, per group, without the floor tasks, on the other run metrics) and,
    beside the paper's, the correlation of the per-task Δ: their (table, frame) pairs; their frames join `parquets`."""
    from mbabench.report.endpoints import correlation_rows, endpoint_rows
    from mbabench.report.stats_tables import correlation_table, endpoints_table

    ends = parquets["endpoints"] = endpoint_rows(deltas, task_sets, tie, metric_deltas)
    frames = [(endpoints_table(ends.to_dict("records"), tie, note), ends)]
    if compare_paper:
        corr = parquets["correlation"] = correlation_rows(deltas, task_sets)
        frames.append((correlation_table(corr.to_dict("records"), note), corr))
    return frames


def _variance(src: _Inputs):
    """Several demo sets and seeds of a task: the spread of top-5 and Δ split into its sources (None otherwise)."""
    summary = src.summary
    if summary is None or not has_design(summary):
        return None
    rows = decompose(summary)
    src.parquet(rows, src.results / "variance.parquet")
    src.outputs.append((variance_table(rows.to_dict("records"), src.ours_note),
                        lambda: rows.to_csv(index=False, float_format="%.6g")))
    return rows


def _write_tables(src: _Inputs, formats: list[str]) -> None:
    """Every table in every file format (html is one page, written last)."""
    render = {"latex": to_latex, "markdown": to_markdown}
    for f in formats:
        if f == "html":
            continue
        for t, csv_text in src.outputs:
            path = src.out / f"{t.name}.{_EXT[f]}"
            write_text(path, csv_text() if f == "csv" else render[f](t))
            src.files.append(path)


def _draw_figures(src: _Inputs, paired: _Paired, variance_rows, tie: float, task_sets) -> None:
    """The forest plot (and the study's Δ scatter), the variance bars, and ours' learning curves."""
    out, files = src.out, src.files
    if len(paired.rows):
        # a study's mean row is its primary endpoint (the endpoints rows), not every task pooled
        endpoints = paired.endpoints.to_dict("records") if paired.endpoints is not None else None
        files += forest_plot(paired.deltas, paired.rows.to_dict("records"), out / "forest", tie, task_sets, endpoints)
        if paired.correlation is not None:
            from mbabench.report.figures import delta_scatter

            files += delta_scatter(paired.deltas, task_sets, paired.correlation, out / "scatter")
    if variance_rows is not None and len(variance_rows):
        files += variance_bars(variance_rows.to_dict("records"), out / "variance")
    if src.summary is not None:
        files += learning_curves(src.summary, out / "learning_curves")
        files += task_curves(src.summary, out / "task_curves")


def _write_page(src: _Inputs, tables: list[Table], from_summary: bool) -> None:
    """One self-contained page: every table, the figures drawn above and (from run folders) the videos."""
    from mbabench.report.html import PAGE, page

    pngs = [p for p in src.files if p.suffix == ".png"]
    title = "MBA: the paper's tables" if src.paper_only else f"mbabench report: {src.results}"
    videos = None if src.paper_only or from_summary else src.results  # the videos live in the run folders
    write_text(src.out / PAGE, page(title, tables, videos, src.summary, pngs))
    src.files.append(src.out / PAGE)


def _missing(summary) -> int:
    """(task, policy, seed, demo set) combinations of the observed grid with no finished run."""
    if summary is None:
        return 0
    grid = (summary["task"].nunique() * summary["policy"].nunique() * summary["seed"].nunique()
            * summary["demo_seed"].nunique())
    return grid - len(summary)
