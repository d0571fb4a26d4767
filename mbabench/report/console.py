"""`mbabench report` around `build`: the option combinations it refuses, and what it prints once the report is built.

The console's tables are Table models drawn by `render.to_console`: the overview (`tables.overview`, whose cells
are built as the appendix's) and the very `stats` table written to stats.<ext>, so the console and the files
cannot disagree on a number.
"""

from __future__ import annotations

from mbabench.errors import MbabenchError


def check_options(*, results, from_summary, paper_only: bool, no_paper: bool, profile, study, pairs) -> None:
    """Refuse the `report` options that contradict each other, before anything is read."""
    if from_summary is not None and (paper_only or results is not None):
        raise MbabenchError("--from-summary replaces --results and the run folders: drop --results / --paper-only")
    if paper_only and (no_paper or profile is not None or results is not None):
        raise MbabenchError("--paper-only renders the paper's numbers alone: drop --no-paper / --profile / --results")
    if paper_only and study is not None:
        raise MbabenchError("--study reports the study's runs: drop --paper-only")
    if paper_only and pairs is not None:
        raise MbabenchError("--pairs compares runs of ours: drop --paper-only")


def console_lines(rep, compare_paper: bool = True, scope_line: str = "") -> list:
    """The report on the console, in order: the overview and what qualifies it (mixed suite versions, unfinished
    runs, compute), the paired statistics (a study's endpoints), `scope_line` (a study's), the pairs left out, the
    floor tasks, the files."""
    from mbabench.report.aggregation import paper_aggregate
    from mbabench.report.render import to_console
    from mbabench.report.tables import overview, protocol_note, suite_version_note

    lines: list = []
    if rep.aggregate is not None:
        paper = paper_aggregate(like=rep.summary) if compare_paper else None
        lines.append(to_console(overview(rep.aggregate, paper, protocol_note(rep.summary["protocol"]))))
        if mixed := suite_version_note(rep.summary):
            lines.append(f"[yellow]{mixed}[/]")
        if rep.missing:
            lines.append(f"[yellow]{rep.missing} run(s) of the task x policy x seed grid are not finished[/]")
        total = rep.compute.iloc[-1]  # the "all" row
        lines.append(f"compute: {total['hours']:.2f} h of run time over {total['runs']} finished run(s), on "
                     f"{total['hardware']} (per policy: the report's compute table)")
    # a study's endpoints rather than `stats`, which pools its task sets (its controls with its primary set)
    stats = next((t for t in rep.tables if t.name == "endpoints"), None) or next(
        (t for t in rep.tables if t.name == "stats"), None)
    if stats is not None:  # its caption's first sentence says what is compared with what
        lines.append(to_console(stats, title=f"{stats.caption.split('. ')[0]}: Δ in points (the {stats.name} table)"))
    if scope_line:
        lines.append(scope_line)
    lines += [f"[yellow]not paired (different evaluation episodes):[/] {line}" for line in rep.unpaired]
    lines += [f"[yellow]at the floor (neither policy more than {rep.tie:g} points above its untrained, epoch-0 score; "
              f"its Δ says little):[/] {line}" for line in rep.floor]
    return lines + [f"wrote {path}" for path in rep.files]
