"""The report: run folders -> summary and aggregate Parquet -> the paper's tables and learning curves.

Everything is computed from the results schema (mbabench.results) only:
  per run      top-5 = mean of the 5 best evaluation success rates (DP3's final `SR_test_L5`,
               protocol.md §6), final = the last evaluation, best epoch = the first epoch reaching the max;
  per task     mean and std over seeds, n seeds, a 95% t-interval;
  per group    mean over the group's tasks of the per-task means (protocol.md §9 derives the paper's
               Table 1 this way, and so does "Average (57)": a mean over all 57 tasks, not over groups);
               ± is the mean over tasks of the per-task std, the convention that reproduces the paper's
               Table 1 from its per-task numbers; the group's 95% CI is a t-interval over seeds of the
               per-seed group means (seed k's group score = mean over tasks of seed k's top-5).
Std over seeds is the sample std (ddof=1); DP3 and the paper do not say which (protocol.md §6, §10.4),
and the table captions state ours. Success rates are in percent, like the paper.

Missing runs are never averaged away silently: a task with fewer seeds than the others carries an
"n=k" marker, a group with missing tasks a "k/n tasks" marker, and a cell with nothing is "—".
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
from decimal import ROUND_HALF_UP, Decimal
from pathlib import Path

import numpy as np

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.io import write_parquet, write_text
from mbabench.results import RunResult, read_table, top_k_mean
from mbabench.tasks import all_tasks

METHODS = {"dp3": "DP3", "dp3_mba": "DP3+MBA", "dp": "DP", "dp_mba": "DP+MBA"}  # the paper's column order
PAIRS = (("dp3", "dp3_mba"), ("dp", "dp_mba"))  # base, +MBA: the better one is set in bold
GROUPS = {"adroit": "Adroit", "dexart": "DexArt", "easy": "MetaWorld Easy", "medium": "MetaWorld Medium",
          "hard": "MetaWorld Hard", "very_hard": "MetaWorld Very Hard"}
ALL = "all"  # the "Average (57)" column
SHOWCASE = ("adroit/door", "adroit/pen", "dexart/laptop", "dexart/toilet", "metaworld/bin-picking",
            "metaworld/box-close", "metaworld/hammer", "metaworld/peg-insert-side", "metaworld/disassemble",
            "metaworld/shelf-place", "metaworld/reach")  # the paper's Table 2, in its order
SUITE_NAMES = {"adroit": "Adroit", "dexart": "DexArt", "metaworld": "MetaWorld"}
FORMATS = ("latex", "markdown", "csv")
TASK_STD_NOTE = "± is the sample std over seeds (ddof=1)"
STD_NOTE = (f"{TASK_STD_NOTE} for a task, and the mean over tasks of the per-task std "
            "for a group; group values are means over tasks of the per-task means")
PAPER_TASK_NOTE = "The paper's per-task means ± std over 3 seeds"
PAPER_STD_NOTE = ("Group values are means over tasks of the paper's per-task means; ± is the mean over tasks of "
                  "the per-task std, which reproduces the paper's Table 1 except DP3+MBA MetaWorld Easy and Medium, "
                  "DP+MBA MetaWorld Easy and the two +MBA averages, where the PDF differs from its own per-task numbers")

SUMMARY_COLUMNS = ("task", "suite", "group", "policy", "profile", "seed", "top5_pct", "final_pct", "best_pct",
                   "best_epoch", "n_evals", "epochs", "wall_time_s", "code_version", "suite_version")


# ---------------------------------------------------------------- loading
def paper_results():
    """The paper's per-task numbers (percent), shipped with the package: task id, policy, mean, std."""
    import pandas as pd

    with importlib.resources.files("mbabench").joinpath("data/sim_results.csv").open() as f:
        raw = pd.read_csv(f)
    return pd.DataFrame({"task": raw["suite"] + "/" + raw["task"], "group": raw["group"], "policy": raw["method"],
                         "mean": raw["mean"].astype(float), "std": raw["std"].astype(float)})


def summarize_run(folder: Path) -> dict:
    """One summary row from a finished run folder; metrics recomputed from its evaluation rows."""
    result = RunResult.read(folder)
    evals = read_table(folder, C.RUN_EVALS)
    if len(evals):
        evals = evals.sort_values("epoch", kind="stable")
        rates = evals["success_rate"].to_numpy(dtype=float)
        top5, final = top_k_mean(rates, 5), float(rates[-1])
        best_i = int(np.argmax(rates))  # first occurrence of the max
        best, best_epoch, n_evals = float(rates[best_i]), int(evals["epoch"].iloc[best_i]), len(rates)
    else:  # a run without its log (copied result.json only): trust the result file
        top5, final, best = result.top5_success, result.final_success, result.best_success
        best_epoch, n_evals = result.best_epoch, result.n_evals
    suite = result.task.split("/")[0]
    group = _task_groups().get(result.task, suite)
    return dict(task=result.task, suite=suite, group=group, policy=result.policy, profile=result.profile,
                seed=int(result.seed), top5_pct=100 * top5, final_pct=100 * final, best_pct=100 * best,
                best_epoch=best_epoch, n_evals=n_evals, epochs=int(result.epochs),
                wall_time_s=float(result.wall_time_s), code_version=result.code_version,
                suite_version=int(result.suite_version))


def _task_groups() -> dict[str, str]:
    return {t.id: t.group for t in all_tasks()}


def run_folders(results: Path) -> list[Path]:
    return sorted(p.parent for p in Path(results).rglob(C.RUN_RESULT))


def summarize(results: Path | str, profile: str | None = None):
    """summary DataFrame: one row per finished (task, policy, profile, seed) under `results`."""
    import pandas as pd

    results = Path(results)
    if not results.is_dir():
        raise MbabenchError(f"results folder not found: {results}")
    rows = [summarize_run(f) for f in run_folders(results)]
    if not rows:
        raise MbabenchError(f"no finished run (result.json) under {results}")
    df = pd.DataFrame(rows, columns=list(SUMMARY_COLUMNS))
    profiles = sorted(df["profile"].unique())
    if profile is not None:
        df = df[df["profile"] == profile]
        if df.empty:
            raise MbabenchError(f"no finished '{profile}' run under {results}; found profile(s) {', '.join(profiles)}")
    elif len(profiles) > 1:
        raise MbabenchError(f"{results} holds runs of several profiles ({', '.join(profiles)}): pick one with --profile")
    return df.sort_values(["task", "policy", "seed"]).reset_index(drop=True)


# ---------------------------------------------------------------- statistics
def mean_std_ci(values) -> tuple[float, float, int, float, float]:
    """(mean, sample std, n, 95% CI low, high) of per-seed scores; std/CI are NaN when n < 2."""
    from scipy import stats

    v = np.asarray(values, dtype=float)
    n = len(v)
    if n == 0:
        return (math.nan,) * 2 + (0,) + (math.nan,) * 2
    mean = float(v.mean())
    if n < 2:
        return mean, math.nan, n, math.nan, math.nan
    std = float(v.std(ddof=1))
    half = float(stats.t.ppf(0.975, n - 1)) * std / math.sqrt(n)
    return mean, std, n, mean - half, mean + half


def group_members(group: str) -> list[str]:
    tasks = all_tasks()
    return [t.id for t in tasks] if group == ALL else [t.id for t in tasks if t.group == group]


AGGREGATE_COLUMNS = ("level", "key", "policy", "mean", "std", "n_seeds", "n_seeds_expected", "ci95_low",
                     "ci95_high", "n_tasks", "n_tasks_expected")


def aggregate(summary):
    """Per task x policy and per group x policy statistics of the top-5 success (see the module docstring)."""
    import pandas as pd

    expected_seeds = sorted(summary["seed"].unique())
    rows = []
    per_task = {}
    for (task, policy), g in summary.groupby(["task", "policy"], sort=True):
        mean, std, n, lo, hi = mean_std_ci(g["top5_pct"])
        per_task[task, policy] = (mean, std, dict(zip(g["seed"], g["top5_pct"])))
        rows.append(dict(level="task", key=task, policy=policy, mean=mean, std=std, n_seeds=n,
                         n_seeds_expected=len(expected_seeds), ci95_low=lo, ci95_high=hi, n_tasks=1, n_tasks_expected=1))
    for group in (*GROUPS, ALL):
        members = group_members(group)
        for policy in METHODS:
            have = [per_task[t, policy] for t in members if (t, policy) in per_task]
            if not have:
                continue
            means = [m for m, _, _ in have]
            stds = [s for _, s, _ in have if not math.isnan(s)]
            # The CI treats seeds as replicates: only seeds every present task has count.
            common = set.intersection(*(set(d) for _, _, d in have))
            seed_means = [np.mean([d[s] for _, _, d in have]) for s in sorted(common)]
            _, _, _, lo, hi = mean_std_ci(seed_means)
            rows.append(dict(level="group", key=group, policy=policy, mean=float(np.mean(means)),
                             std=float(np.mean(stds)) if len(stds) == len(have) else math.nan,
                             n_seeds=min(len(d) for _, _, d in have), n_seeds_expected=len(expected_seeds),
                             ci95_low=lo, ci95_high=hi, n_tasks=len(have), n_tasks_expected=len(members)))
    return pd.DataFrame(rows, columns=list(AGGREGATE_COLUMNS))


def paper_aggregate(like=None):
    """The paper's numbers in the aggregate layout (groups derived as for ours; the paper used 3 seeds).

    With `like` (our summary), a group of which we have only some tasks is averaged over those same
    tasks in the paper too, so that "ours - paper" compares like with like (the n-tasks marker shows it).
    """
    import pandas as pd

    paper = paper_results()
    ours_tasks = {p: set(g["task"]) for p, g in like.groupby("policy")} if like is not None else {}
    rows = [dict(level="task", key=r.task, policy=r.policy, mean=r.mean, std=r.std, n_seeds=3, n_seeds_expected=3,
                 ci95_low=math.nan, ci95_high=math.nan, n_tasks=1, n_tasks_expected=1) for r in paper.itertuples()]
    for group in (*GROUPS, ALL):
        members = set(group_members(group))
        for policy in METHODS:
            subset = members & ours_tasks.get(policy, set())
            g = paper[(paper["policy"] == policy) & paper["task"].isin(subset or members)]
            rows.append(dict(level="group", key=group, policy=policy, mean=float(g["mean"].mean()),
                             std=float(g["std"].mean()), n_seeds=3, n_seeds_expected=3, ci95_low=math.nan,
                             ci95_high=math.nan, n_tasks=len(g), n_tasks_expected=len(members)))
    return pd.DataFrame(rows, columns=list(AGGREGATE_COLUMNS))


# ---------------------------------------------------------------- table model
@dataclasses.dataclass
class Cell:
    """One table cell: a number (mean ± std, or a signed delta), a label, or missing ("—")."""

    mean: float | None = None
    std: float | None = None
    decimals: int = 1
    bold: bool = False
    note: str = ""  # "n=2" (fewer seeds than the others), "3/5 tasks" (a group with missing tasks)
    signed: bool = False  # a delta: always show the sign
    label: str | None = None

    @property
    def missing(self) -> bool:
        return self.label is None and (self.mean is None or math.isnan(self.mean))


def _fmt(x: float, decimals: int, signed: bool = False) -> str:
    """Half-up rounding, as the paper rounds (52.25 -> 52.3), not Python's round-half-even."""
    q = Decimal(repr(float(x))).quantize(Decimal(1).scaleb(-decimals), rounding=ROUND_HALF_UP)
    if q == 0:
        q = abs(q)
    return f"{q:+}" if signed else f"{q}"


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
        ra, rb = _fmt(a.mean, a.decimals), _fmt(b.mean, b.decimals)
        a.bold, b.bold = Decimal(ra) >= Decimal(rb), Decimal(rb) >= Decimal(ra)


def _index(agg_df) -> dict:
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
    header = [spans, [("Method", 1)] + [(_task_title(t), 1) for t in SHOWCASE]]
    caption = f"Task-level success rates (%) on {len(SHOWCASE)} showcased tasks, with and without MBA. {note}."
    return _method_row_tables("table2", caption, header, [rules], list(SHOWCASE), ours, paper, 1, 0)


def _task_title(task_id: str) -> str:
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
            label = Cell(label=f"mean ({title})" if key == group else _task_title(key))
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


# ---------------------------------------------------------------- rendering
def _tex_escape(s: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#"),
                 ("±", r"$\pm$"), ("Δ", r"$\Delta$"), ("−", "$-$"), ("—", "---")):
        s = s.replace(a, b)
    return s


def _cell_tex(c: Cell) -> str:
    if c.label is not None:
        return _tex_escape(c.label)
    if c.missing:
        return "---"
    body = _fmt(c.mean, c.decimals, c.signed)
    if c.std is not None:
        body += r"\pm" + _fmt(c.std, c.decimals)
    body = f"\\mathbf{{{body}}}" if c.bold else body
    note = f"^{{\\text{{{_tex_escape(c.note)}}}}}" if c.note else ""
    return f"${body}{note}$"


def to_latex(t: Table) -> str:
    """A booktabs table (needs \\usepackage{booktabs, amsmath}); bold = the better of each base/+MBA pair."""
    n = t.n_cols
    lines = [r"\begin{table*}[t]", r"\centering", r"\scriptsize" if n > 9 else r"\small",
             rf"\begin{{tabular}}{{l{'c' * (n - 1)}}}", r"\toprule"]
    for i, hrow in enumerate(t.header):
        cells = [_tex_escape(text) if span == 1 else rf"\multicolumn{{{span}}}{{c}}{{{_tex_escape(text)}}}"
                 for text, span in hrow]
        lines.append(" & ".join(cells) + r" \\")
        if i < len(t.rules_under):
            lines.append("".join(rf"\cmidrule(lr){{{a}-{b}}}" for a, b in t.rules_under[i]))
    lines.append(r"\midrule")
    for row in t.rows:
        if row == "rule":
            lines.append(r"\midrule")
        elif isinstance(row, tuple):
            lines.append(rf"\multicolumn{{{n}}}{{l}}{{\textit{{{_tex_escape(row[1])}}}}} \\")
        else:
            lines.append(" & ".join(_cell_tex(c) for c in row) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", rf"\caption{{{_tex_escape(t.caption)}}}",
              rf"\label{{tab:mbabench-{t.name}}}", r"\end{table*}"]
    return "\n".join(lines) + "\n"


def _cell_md(c: Cell) -> str:
    if c.label is not None:
        return c.label
    if c.missing:
        return "—"
    body = _fmt(c.mean, c.decimals, c.signed)
    if c.std is not None:
        body += " ± " + _fmt(c.std, c.decimals)
    body = f"**{body}**" if c.bold else body
    return f"{body} ({c.note})" if c.note else body


def to_markdown(t: Table) -> str:
    # Markdown has no column spans: a spanning header is prefixed to the names below it.
    names = [text for text, _ in t.header[-1]]
    if len(t.header) > 1:
        top = [text for text, span in t.header[0] for _ in range(span)]
        names = [f"{a} {b}".strip() if a else b for a, b in zip(top, names)]
    lines = [f"**{t.name}.** {t.caption}", "", "| " + " | ".join(names) + " |",
             "|" + "|".join([":--"] + ["--:"] * (len(names) - 1)) + "|"]
    for row in t.rows:
        if row == "rule":
            continue
        if isinstance(row, tuple):
            lines.append("| " + " | ".join([f"*{row[1]}*"] + [""] * (len(names) - 1)) + " |")
        else:
            lines.append("| " + " | ".join(_cell_md(c) for c in row) + " |")
    return "\n".join(lines) + "\n"


def to_csv(ours, paper, keys: list[str]) -> str:
    """Tidy numbers of one table: key, policy, ours (mean, std, n seeds, CI), paper (mean, std), delta."""
    import pandas as pd

    out = []
    o, p = _index(ours), _index(paper)
    for key in keys:
        for policy in METHODS:
            a, b = o.get((key, policy)), p.get((key, policy))
            row = {"key": key, "policy": policy}
            if ours is not None:
                row.update({f"ours_{k}": (a[k] if a is not None else math.nan) for k in
                            ("mean", "std", "n_seeds", "n_seeds_expected", "ci95_low", "ci95_high", "n_tasks", "n_tasks_expected")})
            if paper is not None:
                row.update(paper_mean=b["mean"] if b is not None else math.nan, paper_std=b["std"] if b is not None else math.nan)
            if ours is not None and paper is not None:
                row["delta"] = row["ours_mean"] - row["paper_mean"]
            out.append(row)
    return pd.DataFrame(out).to_csv(index=False, float_format="%.4g")


# ---------------------------------------------------------------- figure
def learning_curves(results: Path, summary, out_stem: Path) -> list[Path]:
    """Success rate vs epoch (mean over seeds, then over the group's tasks), one panel per group, base vs +MBA."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    from mbabench.results import RunKey

    frames = []
    for r in summary.itertuples():
        ev = read_table(RunKey(r.task, r.policy, r.profile, int(r.seed)).folder(results), C.RUN_EVALS)
        if len(ev):
            frames.append(pd.DataFrame({"group": r.group, "task": r.task, "policy": r.policy, "seed": r.seed,
                                        "epoch": ev["epoch"].to_numpy(), "success": 100 * ev["success_rate"].to_numpy()}))
    if not frames:
        return []
    df = pd.concat(frames, ignore_index=True)
    per_task = df.groupby(["group", "policy", "task", "epoch"], as_index=False)["success"].mean()
    curves = per_task.groupby(["group", "policy", "epoch"], as_index=False)["success"].mean()
    groups = [g for g in GROUPS if g in set(curves["group"])]
    fig, axes = plt.subplots(1, len(groups), figsize=(3.2 * len(groups), 2.8), squeeze=False)
    colors = {"dp3": "tab:blue", "dp3_mba": "tab:red", "dp": "tab:green", "dp_mba": "tab:orange"}
    for ax, g in zip(axes[0], groups):
        for policy in METHODS:
            c = curves[(curves["group"] == g) & (curves["policy"] == policy)]
            if len(c):
                ax.plot(c["epoch"], c["success"], color=colors[policy], linestyle="-" if "mba" in policy else "--",
                        marker="o", markersize=2.5, label=METHODS[policy])
        n = per_task[per_task["group"] == g]["task"].nunique()
        ax.set_title(f"{GROUPS[g]} ({n} task{'s' if n != 1 else ''})", fontsize=9)
        ax.set_xlabel("epoch")
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("success rate (%)")
    axes[0][-1].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    paths = []
    for ext in ("png", "pdf"):
        path = out_stem.with_suffix(f".{ext}")
        from mbabench.io import atomic_path

        with atomic_path(path, suffix=f".{ext}") as tmp:
            fig.savefig(tmp, dpi=150, format=ext)
        paths.append(path)
    plt.close(fig)
    return paths


# ---------------------------------------------------------------- entry point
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
    """Write summary/aggregate Parquet (into `results`), the three tables in `fmt` and the learning curves (into `out`)."""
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
    paper_idx = _index(paper) if (paper_only or compare_paper) else None
    ours_idx = _index(ours) if ours is not None else None
    tables = [table1(ours_idx, paper_idx, note), table2(ours_idx, paper_idx, task_note), appendix(ours_idx, paper_idx, note)]
    keys = {"table1": [*GROUPS, ALL], "table2": list(SHOWCASE),
            "appendix": [k for g in GROUPS for k in (*group_members(g), g)]}
    out.mkdir(parents=True, exist_ok=True)
    for t in tables:
        if fmt == "latex":
            path, text = out / f"{t.name}.tex", to_latex(t)
        elif fmt == "markdown":
            path, text = out / f"{t.name}.md", to_markdown(t)
        else:
            path = out / f"{t.name}.csv"
            text = to_csv(ours, paper if (paper_only or compare_paper) else None, keys[t.name])
        write_text(path, text)
        files.append(path)
    missing = 0
    if summary is not None:
        grid = summary["task"].nunique() * summary["policy"].nunique() * summary["seed"].nunique()
        missing = grid - len(summary)
        if figures:
            files += learning_curves(results, summary, out / "learning_curves")
    return Report(files=files, summary=summary, aggregate=agg, tables=tables, missing=missing)
