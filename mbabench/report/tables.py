"""The table model (Cell, Table), and the tables of results: Table 1 (groups), Table 2 (showcased tasks) and the
57-task appendix as cells, the console overview, and the motion, runs and compute tables. The statistics tables
are in mbabench.report.stats_tables.

A renderer (mbabench.report.render) turns a Table into text; nothing here knows LaTeX or Markdown.
"""

from __future__ import annotations

import dataclasses
import math
from decimal import ROUND_HALF_UP, Decimal

from mbabench.report.aggregation import (ALL, GROUPS, METHODS, PAIRS, SHOWCASE, SUITE_NAMES, TOP_K, group_members, method_name,
                                         policy_order)
from mbabench.tasks import all_tasks

TASK_STD_NOTE = "± is the sample std over seeds (ddof=1)"
STD_NOTE = (f"{TASK_STD_NOTE} for a task, and the mean over tasks of the per-task std "
            "for a group; group values are means over tasks of the per-task means")
PAPER_TASK_NOTE = "The paper's per-task means ± std over 3 seeds"
FEW_EVALS_NOTE = f"'top-{TOP_K} of k' = a run with only k < {TOP_K} evaluations, whose top-{TOP_K} averages those k"
PROTOCOL_NOTE = {
    "mbabench": "evaluated with mbabench's protocol (fixed reset seeds, every env step inspected; more lenient "
                "on MetaWorld than the paper's, `--set eval.protocol=dp3` gives DP3's)",
    "dp3": "evaluated with DP3's protocol, as the paper (unseeded resets, the last 2 steps of each chunk inspected)",
}


def protocol_note(protocols) -> str:
    """Which evaluation protocol produced the numbers, for the captions (mixed protocols are said so)."""
    found = sorted({p for s in protocols for p in str(s).split(",")})
    if len(found) == 1:
        return PROTOCOL_NOTE.get(found[0], f"evaluated with protocol '{found[0]}'")
    return f"evaluated with MIXED protocols ({', '.join(found)}): numbers are not comparable across runs"
def suite_version_note(summary) -> str:
    """"" unless a suite's runs were made under several suite versions (env changes that move scores,
    constants.SUITE_VERSION): then the captions say which, as for mixed protocols."""
    suites = summary["task"].str.split("/").str[0]
    mixed = {s: sorted(set(v)) for s, v in summary.groupby(suites)["suite_version"] if len(set(v)) > 1}
    if not mixed:
        return ""
    listed = "; ".join(f"{s} {', '.join(map(str, v))}" for s, v in sorted(mixed.items()))
    return f"MIXED suite versions ({listed}): those runs ran in different envs and are not comparable"


PAPER_STD_NOTE = ("Group values are means over tasks of the paper's per-task means; ± is the mean over tasks of "
                  "the per-task std, which reproduces the paper's Table 1 except DP3+MBA MetaWorld Easy and Medium, "
                  "DP+MBA MetaWorld Easy and the two +MBA averages, where the PDF differs from its own per-task numbers")


@dataclasses.dataclass
class Cell:
    """One table cell: a number (mean ± std, or a signed delta), a label, or missing ("—")."""

    mean: float | None = None
    std: float | None = None
    decimals: int = 1
    bold: bool = False
    note: str = ""  # "n=2" (fewer seeds), "3/5 tasks" (a group with missing tasks), "top-5 of 3" (fewer than 5 evaluations)
    signed: bool = False  # a delta: always show the sign
    label: str | None = None

    @property
    def missing(self) -> bool:
        return self.label is None and (self.mean is None or math.isnan(self.mean))


def format_number(x: float, decimals: int, signed: bool = False) -> str:
    """Half-up rounding, as the paper rounds (52.25 -> 52.3), not Python's round-half-even."""
    q = Decimal(repr(float(x))).quantize(Decimal(1).scaleb(-decimals), rounding=ROUND_HALF_UP)
    if q == 0:
        q = abs(q)
    return f"{q:+}" if signed else f"{q}"


def format_p(p: float) -> str:
    """A p-value to 2 significant digits, half-up like every other number (0.0625 -> 0.063, not 0.062)."""
    d = Decimal(repr(float(p)))
    if d == 0:
        return "0"
    q = d.quantize(Decimal(1).scaleb(d.adjusted() - 1), rounding=ROUND_HALF_UP)
    return f"{float(q):.2g}"  # q has 2 significant digits: this only picks the notation (2.8e-05)


@dataclasses.dataclass
class Table:
    name: str  # file stem: table1, table2, appendix
    caption: str
    header: list[list[tuple[str, int]]]  # header rows of (text, column span)
    rows: list  # list[Cell] rows, "rule" (a midrule) or ("section", text)
    rules_under: list[list[tuple[int, int]]] = dataclasses.field(default_factory=list)  # cmidrule spans per header row

    @property
    def n_cols(self) -> int:
        return sum(span for _, span in self.header[-1])


def _value_cell(agg: dict, key: str, policy: str, decimals: int) -> Cell:
    r = agg.get((key, policy))
    if r is None or math.isnan(r["mean"]):
        return Cell()
    notes = []
    if r["n_tasks"] < r["n_tasks_expected"]:
        notes.append(f"{r['n_tasks']}/{r['n_tasks_expected']} tasks")
    if r["n_seeds"] < r["n_seeds_expected"]:
        notes.append(f"n={r['n_seeds']}")
    few = r.get("min_evals")
    if few is not None and not (isinstance(few, float) and math.isnan(few)) and few < TOP_K:
        notes.append(f"top-{TOP_K} of {int(few)}")
    return Cell(mean=r["mean"], std=None if math.isnan(r["std"]) else r["std"], decimals=decimals, note=", ".join(notes))


def _delta_cell(ours: Cell, paper: Cell) -> Cell:
    if ours.missing or paper.missing:
        return Cell()
    return Cell(mean=ours.mean - paper.mean, decimals=1, signed=True)


def _bold_pairs(cells: dict[str, Cell]) -> None:
    """Bold the better of each (base, +MBA) pair; both on a tie; none if either is missing."""
    for base, mba in PAIRS:
        a, b = cells.get(base), cells.get(mba)
        if a is None or b is None or a.missing or b.missing:
            continue
        ra, rb = format_number(a.mean, a.decimals), format_number(b.mean, b.decimals)
        a.bold, b.bold = Decimal(ra) >= Decimal(rb), Decimal(rb) >= Decimal(ra)


def by_key(agg_df) -> dict:
    return {(r["key"], r["policy"]): r for r in agg_df.to_dict("records")} if agg_df is not None else {}


def _method_row_tables(name: str, caption: str, header, rules, columns: list[str], ours, paper,
                       decimals_ours: int, decimals_paper: int) -> Table:
    """Methods as rows, `columns` (groups or tasks) as columns; with both sources: ours / paper / Δ rows."""
    rows: list = []
    for pair_i, pair in enumerate(PAIRS):
        if pair_i:
            rows.append("rule")
        blocks = {}
        for src, agg, dec in (("ours", ours, decimals_ours), ("paper", paper, decimals_paper)):
            if agg is None:
                continue
            cells = {p: [_value_cell(agg, c, p, dec) for c in columns] for p in pair}
            for j in range(len(columns)):
                _bold_pairs({p: cells[p][j] for p in pair})
            blocks[src] = cells
        for p in pair:
            if "ours" in blocks and "paper" in blocks:
                rows.append([Cell(label=METHODS[p])] + blocks["ours"][p])
                rows.append([Cell(label=f"{METHODS[p]} (paper)")] + blocks["paper"][p])
                rows.append([Cell(label="Δ ours − paper")] +
                            [_delta_cell(o, q) for o, q in zip(blocks["ours"][p], blocks["paper"][p])])
            else:
                (src,) = blocks
                rows.append([Cell(label=METHODS[p] + (" (paper)" if src == "paper" else ""))] + blocks[src][p])
    return Table(name, caption, header, rows, rules)


def table1(ours, paper, note: str) -> Table:
    cols = [*GROUPS, ALL]
    counts = {g: len(group_members(g)) for g in cols}
    header = [[("Method", 1)] + [(f"{GROUPS.get(g, 'Average')} ({counts[g]})", 1) for g in cols]]
    caption = f"Success rates (%, mean ± std over seeds) of policies with and without MBA across {counts[ALL]} simulation tasks. {note}."
    return _method_row_tables("table1", caption, header, [], cols, ours, paper, 1, 1)


def table2(ours, paper, note: str) -> Table:
    suites = [s for s in SUITE_NAMES if any(t.startswith(s + "/") for t in SHOWCASE)]
    spans, start, rules = [("", 1)], 2, []
    for s in suites:
        n = sum(t.startswith(s + "/") for t in SHOWCASE)
        spans.append((SUITE_NAMES[s], n))
        rules.append((start, start + n - 1))
        start += n
    header = [spans, [("Method", 1)] + [(task_title(t), 1) for t in SHOWCASE]]
    caption = f"Task-level success rates (%) on {len(SHOWCASE)} showcased tasks, with and without MBA. {note}."
    return _method_row_tables("table2", caption, header, [rules], list(SHOWCASE), ours, paper, 1, 0)


def task_title(task_id: str) -> str:
    return task_id.split("/", 1)[1].replace("-", " ").title()


def appendix(ours, paper, note: str) -> Table:
    """Tasks as rows grouped by suite/difficulty; columns DP3, DP3+MBA, DP, DP+MBA (x ours, paper, Δ)."""
    both = ours is not None and paper is not None
    sub = ["ours", "paper", "Δ"] if both else None
    if both:
        header = [[("", 1)] + [(m, 3) for m in METHODS.values()], [("Task", 1)] + [(s, 1) for _ in METHODS for s in sub]]
        rules = [[(2 + 3 * i, 4 + 3 * i) for i in range(len(METHODS))]]
    else:
        header, rules = [[("Task", 1)] + [(m, 1) for m in METHODS.values()]], []
    rows: list = []
    tasks = all_tasks()
    for group, title in GROUPS.items():
        members = [t.id for t in tasks if t.group == group]
        rows.append(("section", f"{title} ({len(members)})"))
        for key in [*members, group]:
            label = Cell(label=f"mean ({title})" if key == group else task_title(key))
            per_src = {}
            for src, agg in (("ours", ours), ("paper", paper)):
                if agg is None:
                    continue
                dec = 0 if src == "paper" and key != group else 1
                cells = {p: _value_cell(agg, key, p, dec) for p in METHODS}
                _bold_pairs(cells)
                per_src[src] = cells
            row = [label]
            for p in METHODS:
                if both:
                    row += [per_src["ours"][p], per_src["paper"][p], _delta_cell(per_src["ours"][p], per_src["paper"][p])]
                else:
                    row.append(next(iter(per_src.values()))[p])
            rows.append(row)
            if key == group:
                rows.append("rule")
    rows.pop()  # no rule after the last group
    caption = f"Per-task success rates (%) on all {len(tasks)} tasks, with each group's mean. {note}."
    return Table("appendix", caption, header, rows, rules)


def overview(agg, paper, note: str) -> Table:
    """What ran, at a glance (`mbabench report` prints it): a row per task and group with a finished run, a column
    per policy that ran (plug-ins too) with the paper's beside ours where it has one; cells as the appendix's."""
    ours, theirs = by_key(agg), by_key(paper)
    policies = policy_order(agg["policy"])
    with_paper = {p for p in policies if paper is not None and p in METHODS}
    header = [[("Task / group", 1)] + [(method_name(p), 2 if p in with_paper else 1) for p in policies]]
    if with_paper:
        header = [[("", 1)] + header[0][1:], [("Task / group", 1)] + [(s, 1) for p in policies
                                                                     for s in (("ours", "paper") if p in with_paper else ("ours",))]]
    shown = agg[(agg["level"] == "task") | (agg["n_tasks"] > 0)]
    rows: list = []
    for key, level in dict.fromkeys(zip(shown["key"], shown["level"])):
        cells = {p: _value_cell(ours, key, p, 1) for p in policies}
        _bold_pairs(cells)
        row = [Cell(label=key if level == "task" else f"{key} (mean over tasks)")]
        for p in policies:
            row += [cells[p], _value_cell(theirs, key, p, 0 if level == "task" else 1)] if p in with_paper else [cells[p]]
        rows.append(row)
    caption = f"Top-5 success (%), mean ± std over seeds, of each task and group with a finished run; {note}"
    return Table("overview", caption, header, rows)


MOTION_NOTE = ("mean error of the object motion predicted by the object head against the object's actual poses over "
               "every predicted frame of every chunk with a known actual pose, at the final evaluation (mbabench.motion)")


def motion_table(summary, note: str = "") -> Table | None:
    """One row per MBA run: its predicted-motion error next to its success rates (None without MBA runs);
    `note` says what the runs are (an unfinished study's count), as in every other table of ours."""
    if summary is None or "motion_translation_cm" not in summary:
        return None
    runs = summary[summary["motion_translation_cm"].notna()]
    if runs.empty:
        return None
    header = [[("Task", 1), ("Method", 1), ("Seed", 1), ("Final success (%)", 1), ("Top-5 success (%)", 1),
               ("Translation error (cm)", 1), ("Rotation error (°)", 1)]]
    rows = [[Cell(label=task_title(r.task)), Cell(label=method_name(r.policy)), Cell(label=str(r.seed)),
             Cell(mean=r.final_pct), Cell(mean=r.top5_pct), Cell(mean=r.motion_translation_cm, decimals=2),
             Cell(mean=r.motion_rotation_deg)] for r in runs.itertuples()]
    return Table("motion", f"Predicted object motion vs success. {MOTION_NOTE[0].upper()}{MOTION_NOTE[1:]}."
                 + (f" {note}." if note else ""), header, rows)


def _epochs_text(epochs: list[int]) -> str:
    """0, 16, 32, 48, 64, 80 -> "0, 16, …, 80": the schedule, short when it is evenly spaced."""
    if len(epochs) > 3 and len({b - a for a, b in zip(epochs, epochs[1:])}) == 1:
        return f"{epochs[0]}, {epochs[1]}, …, {epochs[-1]}"
    return ", ".join(map(str, epochs))


def runs_table(summary, note: str) -> Table | None:
    """One row per finished run, the pairs of a task and seed side by side: its learning curve, top-5,
    final, best epoch, wall time and code version. What a reader checks a study's aggregate against."""
    if summary is None or summary.empty or "eval_success_pct" not in summary:
        return None
    order = {p: i for i, p in enumerate(METHODS)}
    demo = "demo_seed" in summary and summary["demo_seed"].nunique() > 1  # the column only with several demo sets
    runs = summary.assign(_p=summary["policy"].map(order), demo_set=summary["demo_seed"] if demo else 0).sort_values(
        ["task", "demo_set", "seed", "_p"], kind="stable")
    header = [[("Task", 1), *([("Demo set", 1)] if demo else []), ("Seed", 1), ("Method", 1),
               ("Success (%) at each evaluation", 1), ("Epochs", 1),
               ("Top-5 (%)", 1), ("Final (%)", 1), ("Best epoch", 1), ("Wall (min)", 1), ("Code", 1)]]
    rows, previous = [], None
    for r in runs.itertuples():
        if previous is not None and (r.task, r.demo_set, r.seed) != previous:
            rows.append("rule")
        previous = (r.task, r.demo_set, r.seed)
        curve = " / ".join(format_number(x, 0) for x in r.eval_success_pct)
        rows.append([Cell(label=task_title(r.task)), *([Cell(label=str(r.demo_set))] if demo else []),
                     Cell(label=str(r.seed)), Cell(label=method_name(r.policy)),
                     Cell(label=curve or "—"), Cell(label=_epochs_text(list(r.eval_epochs)) or "—"),
                     Cell(mean=r.top5_pct), Cell(mean=r.final_pct), Cell(label=str(r.best_epoch)),
                     Cell(mean=r.wall_time_s / 60), Cell(label=str(r.code_version))])
    return Table("runs", f"Every finished run. {note}; wall = the run's own training and evaluation time.", header, rows)


COMPUTE_NOTE = ("hours = the finished runs' own training and evaluation wall time, summed (GPU-hours on a GPU, "
                "core-hours for CPU runs at one thread with a core each); demo generation and unfinished runs are not counted")


def compute_table(frame, note: str) -> Table:
    """What the results cost: runs, hours, and minutes per run (median and range) per policy and in all."""
    header = [[("Method", 1), ("Runs", 1), ("Hours", 1), ("Minutes per run, median", 1), ("Minutes per run, range", 1),
               ("Hardware", 1)]]
    rows = []
    for r in frame.itertuples():
        if r.policy == ALL:
            rows.append("rule")
        rows.append([Cell(label="All" if r.policy == ALL else method_name(r.policy)), Cell(label=str(r.runs)),
                     Cell(mean=r.hours, decimals=2), Cell(mean=r.minutes_median),
                     Cell(label=f"{format_number(r.minutes_min, 1)}–{format_number(r.minutes_max, 1)}"),
                     Cell(label=r.hardware)])
    return Table("compute", f"Compute. {note}; {COMPUTE_NOTE}.", header, rows)

