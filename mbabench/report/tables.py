"""The table model: Table 1 (groups), Table 2 (showcased tasks) and the 57-task appendix as cells.

A renderer (mbabench.report.render) turns a Table into text; nothing here knows LaTeX or Markdown.
"""

from __future__ import annotations

import dataclasses
import math
from decimal import ROUND_HALF_UP, Decimal

from mbabench.report.aggregation import (ALL, GROUPS, METHODS, PAIRS, SHOWCASE, SUITE_NAMES, TOP_K, group_members, method_name,
                                         policy_order)
from mbabench.report.stats import TIE_POINTS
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


# ---------------------------------------------------------------- statistics tables (mbabench.report.paired)
PAIRED_NOTE = ("Δ = top-5 success of +MBA minus that of its base policy, in points. Ours: per task the mean over seeds "
               "of the paired Δ (same task, seed and evaluation seeds), 95% CI by percentile bootstrap over seeds "
               "(all resamples enumerated; no CI below 3 seeds), 'n=k' = a task with fewer paired seeds than "
               "the pair's others; paper: the difference of its published per-task means (3 seeds; "
               "it gives no per-seed numbers, so no CI)")
# With `report --pairs` naming a pair that is not a base and its +MBA variant, "+MBA" in the notes reads
# as "the second policy of the pair" (B of A:B) and "its base policy" as the first (A).
ANY_PAIR_NOTE = ("Pairs given with --pairs A:B: 'base' is A and '+MBA' is B in what follows, Δ = B − A")
SUMMARY_NOTE = ("Over tasks: the mean of the per-task Δ with a 95% percentile-bootstrap CI over tasks "
                "(every resample enumerated up to 6 tasks, else 10,000 with a fixed seed; no CI below 3 tasks); W / T / L = tasks where +MBA wins / ties / loses, counting "
                "every difference (tie: Δ = 0) and with ties at |Δ| ≤ {tie:g} points; Wilcoxon signed-rank "
                "test (two-sided, scipy) on the per-task Δ, zero differences dropped, n = the non-zero ones")


def delta_text(d: float, low: float = math.nan, high: float = math.nan) -> str:
    if math.isnan(d):
        return "—"
    text = format_number(d, 1, signed=True)
    if not (math.isnan(low) or math.isnan(high)):
        text += f" [{format_number(low, 1, signed=True)}, {format_number(high, 1, signed=True)}]"
    return text


def _p_text(p: float, n: int) -> str:
    return "—" if math.isnan(p) else f"{format_p(p)} (n={n})"


def _over_tasks_table(name: str, caption: str, rows, second: tuple[str, object], tie: float) -> Table:
    """The over-tasks statistics, one row per record of `rows` grouped by pair; `second` = (header, record ->
    label) for the column after the pair (the source in `stats`, the run metric in `sensitivity`)."""
    from mbabench.report.paired import pair_name

    header = [[("Pair", 1), (second[0], 1), ("Tasks", 1), ("mean Δ [95% CI]", 1), ("W / T / L (Δ ≠ 0)", 1),
               (f"W / T / L (|Δ| ≤ {tie:g})", 1), ("Wilcoxon p (n)", 1)]]
    body: list = []
    for base, mba in dict.fromkeys((r["base"], r["mba"]) for r in rows):
        block = [r for r in rows if (r["base"], r["mba"]) == (base, mba)]
        if not block:
            continue
        if body:
            body.append("rule")
        for r in block:
            body.append([Cell(label=pair_name(base, mba)), Cell(label=second[1](r)), Cell(label=str(r["n_tasks"])),
                         Cell(label=delta_text(r["delta_mean"], r["ci95_low"], r["ci95_high"])),
                         Cell(label=f"{r['wins']} / {r['ties']} / {r['losses']}"),
                         Cell(label=f"{r['wins_tol']} / {r['ties_tol']} / {r['losses_tol']}"),
                         Cell(label=_p_text(r["wilcoxon_p"], r["wilcoxon_n"]))])
    return Table(name, caption, header, body)


def _any_pair_note(rows) -> str:
    """ANY_PAIR_NOTE when some pair is not a base and its +MBA variant ('' otherwise: the captions unchanged)."""
    from mbabench.report.paired import is_mba_pairing

    return "" if is_mba_pairing({(r["base"], r["mba"]) for r in rows}) else f"{ANY_PAIR_NOTE}. "


def _pairing_lead(rows, where: str) -> str:
    note = _any_pair_note(rows)
    return f"MBA against its base policy {where}." if not note else f"Each pair's second policy against its first {where}. {note}"


def stats_table(summary_rows, tie: float, note: str) -> Table:
    """One row per (pair, source, scope): tasks, mean Δ [CI], W/T/L under both tie rules, Wilcoxon p (n)."""
    from mbabench.report.paired import SAME_TASKS

    def source(r) -> str:
        return "ours" if r["source"] == "ours" else ("paper, our tasks" if r["scope"] == SAME_TASKS else "paper")

    caption = f"{_pairing_lead(summary_rows, 'over tasks')} {SUMMARY_NOTE.format(tie=tie)}. {note}."
    return _over_tasks_table("stats", caption, summary_rows, ("Source", source), tie)


def sensitivity_table(rows, tie: float, note: str) -> Table:
    """Ours over tasks with Δ taken on each run metric (paired.METRICS): does the finding hold without top-5?"""
    from mbabench.report.paired import METRICS

    caption = (f"Sensitivity of ours to the run metric: Δ (+MBA − base, points, per task the mean over paired seeds) "
               f"taken on DP3's top-5 (the primary metric, as in `stats`), on the final evaluation, and on the mean "
               f"over the evaluations after epoch 0. {_any_pair_note(rows)}{SUMMARY_NOTE.format(tie=tie)}. {note}.")
    return _over_tasks_table("sensitivity", caption, rows, ("Metric", lambda r: METRICS[r["metric"]]), tie)


def endpoints_table(rows, tie: float, note: str) -> Table:
    """A study's endpoints: over-tasks statistics per named task set (the first is the primary), per group
    within it, without its floor tasks and on the other run metrics; ours beside the paper's Δ on the same tasks."""
    caption = (f"A study's endpoints: MBA against its base over each of the study's task sets (the first is the "
               f"primary), over each MetaWorld group within it, over it without its floor tasks, and (ours) over it "
               f"with Δ on the final evaluation and on the mean after epoch 0 instead of top-5; the paper's "
               f"Δ on exactly the tasks of each row. {SUMMARY_NOTE.format(tie=tie)}. {note}.")
    return _over_tasks_table("endpoints", caption, rows, ("Tasks, source", lambda r: f"{r['scope']}, {r['source']}"), tie)


def correlation_table(rows, note: str) -> Table:
    """Per pair and task set: Spearman's ρ between the paper's per-task Δ and ours, with its permutation p."""
    from mbabench.report.paired import pair_name

    header = [[("Pair", 1), ("Tasks", 1), ("n", 1), ("Spearman ρ", 1), ("permutation p", 1)]]
    body = [[Cell(label=pair_name(r["base"], r["mba"])), Cell(label=str(r["scope"])), Cell(label=str(r["n_tasks"])),
             Cell(label="—" if math.isnan(r["spearman_rho"]) else format_number(r["spearman_rho"], 2, signed=True)),
             Cell(label="—" if math.isnan(r["permutation_p"]) else format_p(r["permutation_p"]))] for r in rows]
    caption = ("Does the CPU proxy rank tasks as the paper does? Spearman's rank correlation between the paper's "
               "per-task Δ (+MBA − base) and ours, over the tasks of each set; two-sided permutation p-value "
               f"(10,000 random pairings, fixed seed; scipy). {note}.")
    return Table("correlation", caption, header, body)


FLOOR_NOTE = ("'floor' = neither policy's mean success after epoch 0 is more than {tie:g} points above its own "
              "epoch-0 (untrained) score, averaged over the paired seeds: that Δ compares policies that have not "
              "learned the task (kept in every statistic over tasks)")


def paired_table(deltas, note: str, tie: float = TIE_POINTS) -> Table:
    """Tasks as rows (registry order, sections by group); per pair the paper's Δ and, when present, ours with its CI."""
    from mbabench.report.paired import floor_rows, pair_name

    from mbabench.report.paired import pairs_in

    sources = [s for s in ("ours", "paper") if s in set(deltas["source"])]
    pairs = pairs_in(deltas)
    idx = {(r["source"], r["base"], r["mba"], r["task"]): r for r in deltas.to_dict("records")}
    ours_tasks = {r["task"] for r in idx.values() if r["source"] == "ours"}
    most_seeds = deltas.groupby(["source", "base", "mba"])["n_seeds"].max().to_dict()
    if len(sources) > 1:
        header = [[("", 1)] + [(pair_name(*p), len(sources)) for p in pairs],
                  [("Task", 1)] + [(s, 1) for _ in pairs for s in sources]]
        rules = [[(2 + len(sources) * i, 1 + len(sources) * (i + 1)) for i in range(len(pairs))]]
    else:
        header, rules = [[("Task", 1)] + [(pair_name(*p), 1) for p in pairs]], []
    rows: list = []
    tasks = all_tasks()
    for group, title in GROUPS.items():
        members = [t.id for t in tasks if t.group == group and (not ours_tasks or t.id in ours_tasks)]
        if not members:
            continue
        rows.append(("section", f"{title} ({len(members)})"))
        for task in members:
            row = [Cell(label=task_title(task))]
            for base, other in pairs:
                for s in sources:
                    r = idx.get((s, base, other, task))
                    text = delta_text(r["delta"], r["ci95_low"], r["ci95_high"]) if r else "—"
                    if r and r["n_seeds"] < most_seeds[s, base, other]:
                        text += f" (n={r['n_seeds']})"
                    if r and r.get("at_floor") is True:
                        text += " (floor)"
                    row.append(Cell(label=text))
            rows.append(row)
    floor = f" {FLOOR_NOTE.format(tie=tie)}." if len(floor_rows(deltas)) else ""
    lead = _any_pair_note(deltas.to_dict("records"))
    caption = f"Per-task paired differences. {lead}{PAIRED_NOTE}.{floor} {note}."
    return Table("paired", caption, header, rows, rules)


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


VARIANCE_NOTE = ("Shares of the variance (REML, statsmodels MixedLM: demo set and training seed as crossed random "
                 "effects, one run per cell, the interaction in the residual; pooled: the task a fixed effect, the "
                 "demo set and the seed nested in it) with 95% parametric-bootstrap intervals ({n_boot} refits, fixed "
                 "seed); SD = the square root of the three components' sum, in points; episodes SD = the binomial "
                 "noise of the evaluations alone, √(Σ p(1−p)/n)/k over the k ≤ 5 evaluations a top-5 averages at "
                 "their observed rates p and n episodes (the two runs' summed for a Δ), part of the SD, not added to "
                 "it; per demo set = the mean over training seeds on each demo set (mbabench.report.variance)")


def _share_text(r: dict, component: str) -> str:
    share = r[f"{component}_share"]
    if share is None or math.isnan(share):
        return "—"
    low, high = r[f"{component}_share_low"], r[f"{component}_share_high"]
    text = f"{format_number(100 * share, 0)}%"
    if not (math.isnan(low) or math.isnan(high)):
        text += f" [{format_number(100 * low, 0)}, {format_number(100 * high, 0)}]"
    return text


def variance_quantity(r: dict) -> str:
    """"DP3 top-5" or "Δ DP3 → DP3+MBA": what a row of the variance decomposition splits."""
    from mbabench.report.paired import pair_name

    return f"Δ {pair_name(r['base'], r['policy'])}" if r["quantity"] == "delta" else f"{METHODS[r['policy']]} top-5"


def _design_label(r: dict, tasks: int) -> str:
    """"demo sets × seeds", and how many runs (pairs for a Δ) the fit had when the grid is not full yet,
    so an interim's "2 × 3" is not read as six runs per demo set."""
    label = f"{r['n_demo_sets']} × {r['n_seeds']}"
    full = r["n_demo_sets"] * r["n_seeds"] * tasks
    return label if r["n_runs"] >= full else f"{label} ({r['n_runs']} of {full})"


def variance_table(rows, note: str) -> Table:
    """Per task (and pooled) and per policy's top-5 and pair's Δ: the demo-set, training-seed and residual shares
    of the variance with their intervals, beside the evaluation episodes' binomial noise."""
    header = [[("Score", 1), ("Demo sets × seeds", 1), ("Mean", 1), ("SD", 1), ("Demo set", 1), ("Training seed", 1),
               ("Residual", 1), ("Episodes SD", 1), ("Per demo set", 1)]]
    body: list = []
    for task in dict.fromkeys(r["task"] for r in rows):
        block = [r for r in rows if r["task"] == task]
        pooled = block[0]["level"] != "task"
        tasks = len({r["task"] for r in rows if r["level"] == "task"})
        body.append(("section", f"Pooled over {tasks} tasks" if pooled else task_title(task)))
        for r in block:
            signed = r["quantity"] == "delta"
            total = sum(r[f"{c}_var"] for c in ("demo", "seed", "residual"))
            per_demo = " / ".join(format_number(m, 1, signed=signed) for m in r["per_demo_mean"])
            body.append([Cell(label=variance_quantity(r)), Cell(label=_design_label(r, tasks if pooled else 1)),
                         Cell(mean=r["mean"], signed=signed), Cell(mean=math.sqrt(total) if total >= 0 else math.nan),
                         *(Cell(label=_share_text(r, c)) for c in ("demo", "seed", "residual")),
                         Cell(mean=math.sqrt(r["episodes_var"]) if r["episodes_var"] >= 0 else math.nan),
                         Cell(label=per_demo or "—")])
    n_boot = max((r["n_bootstrap"] for r in rows), default=0)
    caption = (f"Where the spread comes from: demo set, training seed and evaluation episodes. "
               f"{VARIANCE_NOTE.format(n_boot=n_boot)}. {note}.")
    return Table("variance", caption, header, body)
