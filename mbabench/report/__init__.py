"""The report: run folders -> summary and aggregate Parquet -> the paper's tables, the paired
statistics of MBA against its base policy, a forest plot and learning curves.

The package, along its seams: `aggregation` (run folders -> summary -> per task / group statistics, and
the paper's numbers in the same layout), `stats` (the statistics themselves: intervals, bootstrap,
wins / ties / losses, signed-rank test), `paired` (MBA against its base policy per (task, seed), per task
and over tasks, ours and the paper's), `tables` (the table model: cells, Table 1, Table 2, the appendix,
the statistics tables), `render` (LaTeX, Markdown, CSV), `figures` (learning curves per group and per task, the forest plot),
`variance` (the spread split into demo set, training seed and residual, beside the evaluation episodes' noise),
and `pipeline`, whose `build` ties them together for `mbabench report`. The package itself exports
what a user calls: `build` and its `Report`, and the summaries, aggregates and paired statistics it
is made of (`__all__`); everything else is imported from its module.

Everything is computed from the results schema (mbabench.results) only; the statistics are stated in
`aggregation`'s docstring and in every table caption. Success rates are in percent, like the paper.

Missing runs are never averaged away silently: a task with fewer seeds than the others carries an
"n=k" marker, a group with missing tasks a "k/n tasks" marker, and a cell with nothing is "—".
"""

from __future__ import annotations

from mbabench.report.aggregation import aggregate, paper_aggregate, paper_results, read_summary, summarize
from mbabench.report.pipeline import FORMATS, Report, build
from mbabench.report.paired import paired_deltas, parse_pairs, unpaired
from mbabench.report.tables import protocol_note

__all__ = ["FORMATS", "Report", "aggregate", "build", "paired_deltas", "paper_aggregate", "paper_results", "parse_pairs",
           "protocol_note", "read_summary", "summarize", "unpaired"]
