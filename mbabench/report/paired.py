"""Paired comparisons of each policy with its +MBA version: per (task, seed), per task, over tasks.

A pair is (base, +MBA) = (DP3, DP3+MBA), (DP, DP+MBA), or a plug-in and its variant (flow, flow_mba), found
in the results by name (`default_pairs`); `mbabench report --pairs A:B` pairs any two policies instead, with
the same statistics (the frames' `mba` column then holds B, the policy compared with the base A). Runs are
matched on PAIR_KEY. Ours: Δ(task, seed) = top-5 of the +MBA run
minus top-5 of the base run of the same task, training seed and demo set (never two runs trained on
different demos: with several demo sets a task has a pair per seed and demo set), both evaluated on the same episodes (the same
fixed reset seeds `eval.seed_base + k` and count, read from each run's config.json; a pair evaluated
differently is left out and listed by `unpaired`); a task's Δ is the mean over the seeds both policies finished, with a
bootstrap interval over those seeds (from 3 of them). Over tasks: the mean of the per-task Δ, a bootstrap interval over
tasks, wins / ties / losses under two tie rules (every difference counts: Δ = 0 is the only tie; and
|Δ| ≤ TIE_POINTS points is a tie) and the Wilcoxon signed-rank test of the per-task Δ.

The paper publishes per-task means and stds only, not per-seed numbers, so its per-task Δ is the
difference of the two means and has no interval; the over-tasks statistics are the same machinery.

A Δ between two policies that have not learned a task says nothing about MBA, however it comes out: at
a short budget an untrained policy can already score (the CPU study's sweep-into: 0–20% at epoch 0,
and no policy above that later). So each task of ours also carries how far each policy's mean after
epoch 0 is above its own epoch-0 (untrained) score, averaged over the paired seeds, and `at_floor` when
neither is more than the tie margin above it. The statistics over tasks do not drop those tasks (that
would choose the sample after seeing it); the tables and the console name them.
"""

from __future__ import annotations

import math

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.report.aggregation import PAIRS, method_name, paper_results, policy_order, with_demo_seed
from mbabench.report.stats import DECIMALS, TIE_POINTS, bootstrap_ci, outcome, over_tasks

PAIRED_COLUMNS = ("source", "base", "mba", "task", "group", "n_seeds", "delta", "delta_std", "ci95_low", "ci95_high",
                  "outcome", "outcome_tol", "base_over_untrained", "mba_over_untrained", "at_floor")
# The run metric Δ is taken on: DP3's top-5 (the paper's), and two checks that it is not an artifact of it.
METRICS = {"top5_pct": "top-5 (DP3's metric)", "final_pct": "final evaluation",
           "trained_mean_pct": "mean over the evaluations after epoch 0"}
PRIMARY_METRIC = "top5_pct"
PAIRED_SUMMARY_COLUMNS = ("source", "base", "mba", "scope", "n_tasks", "delta_mean", "ci95_low", "ci95_high", "wins",
                          "ties", "losses", "tie_points", "wins_tol", "ties_tol", "losses_tol", "wilcoxon_stat",
                          "wilcoxon_p", "wilcoxon_n")
ALL_TASKS = "all tasks"  # scope of a summary row over every task the source has
SAME_TASKS = "our tasks"  # scope of the paper's summary row restricted to the tasks we ran


# The columns a run of one policy is matched on with a run of the other: the same task, training seed and
# demo set (two runs trained on different demos are never a pair).
PAIR_KEY = ("task", "seed", "demo_seed")


def pair_name(base: str, mba: str) -> str:
    return f"{method_name(base)} → {method_name(mba)}"


def default_pairs(policies) -> list[tuple[str, str]]:
    """Every base with its +MBA variant among `policies` (dp3 → dp3_mba, flow → flow_mba, ...), built-ins first."""
    present = set(policies)
    return [(p, p + C.MBA_SUFFIX) for p in policy_order(present) if p + C.MBA_SUFFIX in present]


def parse_pairs(text: str) -> list[tuple[str, str]]:
    """`A:B[,C:D]` -> [(A, B), (C, D)]: B against A (Δ = B − A), e.g. `dp3:flow`."""
    pairs = []
    for item in (s.strip() for s in text.split(",")):
        a, sep, b = item.partition(":")
        a, b = a.strip(), b.strip()
        if not sep or not a or not b or ":" in b:
            raise MbabenchError(f"--pairs {item!r}: expected BASE:OTHER, e.g. dp3:dp3_mba or dp3:flow")
        if a == b:
            raise MbabenchError(f"--pairs {item!r}: a policy paired with itself")
        pairs.append((a, b))
    if not pairs:
        raise MbabenchError("--pairs is empty: give BASE:OTHER[,BASE:OTHER]")
    return list(dict.fromkeys(pairs))


def check_pairs(summary, pairs) -> None:
    """Refuse a pair naming a policy with no finished run in the summary (a typo would otherwise vanish)."""
    have = set(summary["policy"])
    missing = sorted({p for pair in pairs for p in pair} - have)
    if missing:
        raise MbabenchError(f"--pairs: no finished runs of {', '.join(missing)} (the results hold {', '.join(policy_order(have))})")


def pairs_in(deltas) -> list[tuple[str, str]]:
    """The pairs a deltas frame holds, in its order."""
    return list(dict.fromkeys(zip(deltas["base"], deltas["mba"])))


def is_mba_pairing(pairs) -> bool:
    """Whether every pair is a base and its +MBA variant (the captions then say 'MBA against its base')."""
    return all(b == a + C.MBA_SUFFIX for a, b in pairs)


def paired_deltas(summary, tie: float = TIE_POINTS, metric: str = PRIMARY_METRIC, pairs=None):
    """Ours, per task and pair: Δ of `metric` (a summary column, METRICS) over the seeds both policies
    finished (tasks where one is missing are left out). `pairs` (base, other): default `default_pairs`."""
    import numpy as np
    import pandas as pd

    rows = []
    learned = over_untrained(summary)
    for base, mba in default_pairs(summary["policy"]) if pairs is None else pairs:
        both = _pairs(summary, base, mba, metric)
        both = both[both["same_eval"].astype(bool)].dropna(subset=["base", "mba"])
        if both.empty:
            continue
        groups = summary.drop_duplicates("task").set_index("task")["group"]
        for task, g in both.groupby(level=PAIR_KEY[0], sort=True):
            d = np.round((g["mba"] - g["base"]).to_numpy(dtype=float), DECIMALS)  # 89 − 82, not 6.999999999999986
            mean = float(d.mean())
            low, high = bootstrap_ci(d)
            gain = {p: float(np.mean([learned.get((p, *k), math.nan) for k in g.index])) for p in (base, mba)}
            floor = None if any(math.isnan(x) for x in gain.values()) else bool(max(gain.values()) <= tie)
            rows.append(dict(source="ours", base=base, mba=mba, task=task, group=groups[task], n_seeds=len(d),
                             delta=mean, delta_std=float(np.std(d, ddof=1)) if len(d) > 1 else math.nan,
                             ci95_low=low, ci95_high=high, outcome=outcome(mean), outcome_tol=outcome(mean, tie),
                             base_over_untrained=gain[base], mba_over_untrained=gain[mba], at_floor=floor))
    return pd.DataFrame(rows, columns=list(PAIRED_COLUMNS))


def over_untrained(summary) -> dict:
    """(policy, task, seed, demo seed) -> the run's mean success after epoch 0 (`trained_mean_pct`) minus its
    epoch-0 score, in points (NaN when the run has no epoch-0 evaluation or none after it): how much training
    moved it at all."""
    out = {}
    for r in with_demo_seed(summary).itertuples():
        epochs = list(r.eval_epochs)
        out[(r.policy, *(getattr(r, c) for c in PAIR_KEY))] = (
            round(float(r.trained_mean_pct - r.eval_success_pct[epochs.index(0)]), DECIMALS)
            if 0 in epochs else math.nan)  # NaN trained mean: NaN
    return out


def floor_rows(deltas):
    """Ours' rows (task, pair) where neither policy rose above its untrained score (`at_floor`; None = unknown)."""
    if "at_floor" not in deltas:
        return deltas.iloc[:0]
    return deltas[(deltas["source"] == "ours") & (deltas["at_floor"] == True)]  # noqa: E712


def at_floor(deltas) -> list[str]:
    """Ours' tasks at the floor, for the console: "DP3 → DP3+MBA: metaworld/x"."""
    return [f"{pair_name(r.base, r.mba)}: {r.task}" for r in floor_rows(deltas).itertuples()]


def _pairs(summary, base: str, mba: str, metric: str = PRIMARY_METRIC):
    """(task, seed, demo seed) -> base and +MBA `metric`, their evaluation sets, and whether those match (unknown
    counts as a match). The join is on all three: a pair never crosses demo sets."""
    import pandas as pd

    cols = [metric, "eval_set"]
    summary = with_demo_seed(summary)
    a = summary[summary["policy"] == base].set_index(list(PAIR_KEY))[cols]
    b = summary[summary["policy"] == mba].set_index(list(PAIR_KEY))[cols]
    both = a.add_suffix("_base").join(b.add_suffix("_mba"), how="inner").rename(
        columns={f"{metric}_base": "base", f"{metric}_mba": "mba"})
    sa, sb = both["eval_set_base"].fillna(""), both["eval_set_mba"].fillna("")
    both["same_eval"] = (sa == sb) | (sa == "") | (sb == "")
    return both if len(both) else pd.DataFrame(columns=["base", "mba", "eval_set_base", "eval_set_mba", "same_eval"])


def unpaired(summary, pairs=None) -> list[str]:
    """The (task, seed, demo seed) pairs left out because the two runs were scored on different evaluation episodes."""
    out = []
    for base, mba in default_pairs(summary["policy"]) if pairs is None else pairs:
        both = _pairs(summary, base, mba)
        for (task, seed, demo), r in both[~both["same_eval"].astype(bool)].iterrows():
            out.append(f"{task} seed {seed}{f' demo set {demo}' if demo else ''}: {base} on {r['eval_set_base']}, {mba} on {r['eval_set_mba']}")
    return out


def paper_deltas(tie: float = TIE_POINTS, pairs=PAIRS):
    """The paper's per-task Δ: difference of its published means (3 seeds; no per-seed values, so no interval),
    for those of `pairs` the paper has (its two)."""
    import pandas as pd

    paper = paper_results()
    rows = []
    for base, mba in (p for p in pairs if p in PAIRS):
        a = paper[paper["policy"] == base].set_index("task")
        b = paper[paper["policy"] == mba].set_index("task")
        for task in sorted(set(a.index) & set(b.index)):
            d = float(b.loc[task, "mean"] - a.loc[task, "mean"])
            rows.append(dict(source="paper", base=base, mba=mba, task=task, group=a.loc[task, "group"], n_seeds=3,
                             delta=d, delta_std=math.nan, ci95_low=math.nan, ci95_high=math.nan,
                             outcome=outcome(d), outcome_tol=outcome(d, tie), base_over_untrained=math.nan,
                             mba_over_untrained=math.nan, at_floor=None))
    return pd.DataFrame(rows, columns=list(PAIRED_COLUMNS))


def paired_summary(deltas, tie: float = TIE_POINTS, same_tasks_as=None):
    """One row per (source, pair) over all its tasks; with `same_tasks_as` (our deltas), the paper's
    pairs also over exactly the tasks we have for that pair (scope SAME_TASKS), to compare like with like."""
    import pandas as pd

    rows = []
    for (source, base, mba), g in deltas.groupby(["source", "base", "mba"], sort=False):
        rows.append(dict(source=source, base=base, mba=mba, scope=ALL_TASKS, **over_tasks(g["delta"], tie)))
        if source == "paper" and same_tasks_as is not None:
            ours = same_tasks_as[(same_tasks_as["base"] == base) & (same_tasks_as["mba"] == mba)]
            if len(ours):
                sub = g[g["task"].isin(set(ours["task"]))]
                rows.append(dict(source=source, base=base, mba=mba, scope=SAME_TASKS, **over_tasks(sub["delta"], tie)))
    return pd.DataFrame(rows, columns=list(PAIRED_SUMMARY_COLUMNS))


SENSITIVITY_COLUMNS = ("metric", *PAIRED_SUMMARY_COLUMNS)


def metric_sensitivity(deltas_by_metric: dict, tie: float = TIE_POINTS):
    """Ours over tasks, per pair, with Δ taken on each of METRICS (`deltas_by_metric`: `paired_deltas` on each):
    whether the finding depends on DP3's top-5 (which, with few evaluations, can pick the untrained policy's
    epoch-0 score)."""
    import pandas as pd

    frames = []
    for metric, deltas in deltas_by_metric.items():
        rows = paired_summary(deltas, tie)
        if len(rows):
            frames.append(rows.assign(metric=metric))
    if not frames:
        return pd.DataFrame(columns=list(SENSITIVITY_COLUMNS))
    return pd.concat(frames, ignore_index=True)[list(SENSITIVITY_COLUMNS)]
