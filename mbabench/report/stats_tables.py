"""The statistics tables: per task (`paired`), over tasks (`stats`, `sensitivity`, a study's `endpoints`), the rank
correlation with the paper (`correlation`) and the variance split (`variance`), as Table models (mbabench.report.tables).

The numbers come from mbabench.report.paired, .endpoints and .variance; here they become cells and captions.
"""

from __future__ import annotations

import math

from mbabench.report.aggregation import GROUPS, METHODS
from mbabench.report.stats import TIE_POINTS
from mbabench.report.tables import Cell, Table, format_number, format_p, task_title
from mbabench.tasks import all_tasks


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
