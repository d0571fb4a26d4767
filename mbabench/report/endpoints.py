"""A study's pre-registered endpoints: the paired statistics over named task sets instead of over every task.

A study file may label its grids (`label: headroom`, `label: controls`); the labels name task sets, and the
first one is the primary. Per pair and source (ours; the paper's Δ on exactly the tasks we have), this
module computes the over-tasks statistics (mean Δ, bootstrap CI, W / T / L, Wilcoxon) on each set, on each
MetaWorld group within the primary set, and on the primary set without its floor tasks (a sensitivity:
the primary endpoint keeps them); and ours on the primary set with Δ taken on the other run metrics (the
final evaluation, the mean after epoch 0: `paired.METRICS`), the secondary endpoints. It also asks whether our per-task Δ rank the tasks as the paper's do:
Spearman's ρ with a two-sided permutation p-value (scipy's `permutation_test`, fixed seed).
"""

from __future__ import annotations

import math

import numpy as np

from mbabench.report.aggregation import GROUPS
from mbabench.report.paired import METRICS, PAIRED_SUMMARY_COLUMNS, floor_rows
from mbabench.report.stats import BOOTSTRAP_SEED, TIE_POINTS, over_tasks

N_PERMUTATIONS = 10_000
CORRELATION_COLUMNS = ("base", "mba", "scope", "n_tasks", "spearman_rho", "permutation_p")
WITHOUT_FLOOR = "without floor tasks"


def _scopes(task_sets: dict[str, list[str]], ours, groups: dict[str, str]) -> list[tuple[str, list[str]]]:
    """(scope name, tasks): every set, each MetaWorld group within the primary set, the primary set off the floor."""
    primary_name, primary = next(iter(task_sets.items()))
    scopes = list(task_sets.items())
    for g in GROUPS:
        members = [t for t in primary if groups.get(t) == g]
        if members and len(members) < len(primary):
            scopes.append((f"{primary_name}: {g.replace('_', ' ')}", members))
    floor = set(floor_rows(ours)["task"])
    if floor & set(primary):
        scopes.append((f"{primary_name}, {WITHOUT_FLOOR}", [t for t in primary if t not in floor]))
    return scopes


def metric_scope(primary: str, metric: str) -> str:
    """The scope name of a secondary endpoint: the primary set, Δ on another run metric."""
    return f"{primary}, {METRICS[metric]}"


def endpoint_rows(deltas, task_sets: dict[str, list[str]], tie: float = TIE_POINTS, metric_deltas=None):
    """One row per (pair, scope, source) with the statistics over the scope's tasks that have ours;
    `metric_deltas` ({metric: ours' per-task Δ on it}) adds ours over the primary set on each metric."""
    import pandas as pd

    rows = []
    primary_name, primary = next(iter(task_sets.items()))
    for (base, mba), ours in deltas[deltas["source"] == "ours"].groupby(["base", "mba"], sort=False):
        paper = deltas[(deltas["source"] == "paper") & (deltas["base"] == base) & (deltas["mba"] == mba)]
        groups = dict(zip(paper["task"], paper["group"])) | dict(zip(ours["task"], ours["group"]))
        for scope, tasks in _scopes(task_sets, ours, groups):
            have = [t for t in tasks if t in set(ours["task"])]
            if not have:
                continue
            for source, frame in (("ours", ours), ("paper", paper)):
                sub = frame[frame["task"].isin(have)]
                if len(sub):
                    rows.append(dict(source=source, base=base, mba=mba, scope=scope, **over_tasks(sub["delta"], tie)))
        for metric, other in (metric_deltas or {}).items():
            sub = other[(other["base"] == base) & (other["mba"] == mba) & other["task"].isin(primary)]
            if len(sub):
                rows.append(dict(source="ours", base=base, mba=mba, scope=metric_scope(primary_name, metric),
                                 **over_tasks(sub["delta"], tie)))
    return pd.DataFrame(rows, columns=list(PAIRED_SUMMARY_COLUMNS))


def spearman_permutation(x, y, n_resamples: int = N_PERMUTATIONS, seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """Spearman's ρ of two paired samples and its two-sided permutation p (NaN below 3 pairs or without spread)."""
    from scipy import stats

    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return math.nan, math.nan
    res = stats.permutation_test((x, y), lambda a, b: stats.spearmanr(a, b).statistic, permutation_type="pairings",
                                 n_resamples=n_resamples, alternative="two-sided", rng=np.random.default_rng(seed))
    return float(res.statistic), float(res.pvalue)


def correlation_rows(deltas, task_sets: dict[str, list[str]]):
    """Per pair and task set: does our per-task Δ rank the tasks as the paper's does?"""
    import pandas as pd

    rows = []
    for (base, mba), ours in deltas[deltas["source"] == "ours"].groupby(["base", "mba"], sort=False):
        paper = deltas[(deltas["source"] == "paper") & (deltas["base"] == base) & (deltas["mba"] == mba)]
        both = ours.set_index("task")[["delta"]].merge(paper.set_index("task")[["delta"]], left_index=True, right_index=True,
                                                      suffixes=("", "_paper"))
        for scope, tasks in task_sets.items():
            sub = both[both.index.isin(tasks)]
            rho, p = spearman_permutation(sub["delta_paper"], sub["delta"])
            rows.append(dict(base=base, mba=mba, scope=scope, n_tasks=len(sub), spearman_rho=rho, permutation_p=p))
    return pd.DataFrame(rows, columns=list(CORRELATION_COLUMNS))
