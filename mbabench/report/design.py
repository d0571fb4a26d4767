"""Study design from numbers alone: which tasks a rule on the paper's results selects, and the power a
paired design has to see an effect, so a study's size is argued before any run (results/README.md).

The power model is the simplest one that matches how the report tests a pair: each task has a true gain
Δ_t ~ N(effect, τ²), each training seed observes Δ_t plus N(0, σ_seed²) noise, the per-task estimate is the
mean over seeds, and the test (two-sided, over tasks) is the Wilcoxon signed-rank test the report uses, with
the one-sample t test beside it. τ is backed out of the spread of observed per-task means, which holds both
parts: sd_tasks² = τ² + σ_seed² / seeds.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mbabench.report.aggregation import paper_results

BASE, MBA = "dp3", "dp3_mba"


def headroom_tasks(max_base: float = 90.0, floor: float = 10.0, suite: str = "metaworld") -> list[str]:
    """Tasks of `suite` where the paper's DP3 scores at most `max_base` % (room to improve) and its DP3 or
    DP3+MBA scores above `floor` % (not at the floor at the paper's scale), in the paper's order."""
    paper = paper_results()
    wide = paper[paper["task"].str.startswith(f"{suite}/")].pivot_table(index="task", columns="policy", values="mean",
                                                                          sort=False)
    keep = (wide[BASE] <= max_base) & ((wide[BASE] > floor) | (wide[MBA] > floor))
    return [t for t in wide.index if keep[t]]


def paper_gains(tasks: list[str]) -> np.ndarray:
    """The paper's DP3 -> DP3+MBA difference (points) on each task."""
    wide = paper_results().pivot_table(index="task", columns="policy", values="mean")
    return np.array([wide.loc[t, MBA] - wide.loc[t, BASE] for t in tasks], dtype=float)


def observed_spread(summary) -> tuple[float, float]:
    """(SD over tasks of the per-task mean paired Δ, root-mean-square over tasks of the seed-to-seed SD of Δ)
    of the DP3 pair in a report summary: the two numbers the power model needs."""
    pairs = summary[summary["policy"].isin([BASE, MBA])].pivot_table(index=["task", "seed"], columns="policy",
                                                                       values="top5_pct")
    delta = (pairs[MBA] - pairs[BASE]).dropna().groupby(level="task")
    return float(delta.mean().std(ddof=1)), float(np.sqrt((delta.std(ddof=1) ** 2).mean()))


@dataclasses.dataclass(frozen=True)
class Power:
    tasks: int
    effect: float
    wilcoxon: float
    t_test: float


def simulate_power(tasks: int, effect: float, sd_tasks: float, sd_seed: float, seeds: int = 3, alpha: float = 0.05,
                   sims: int = 4000, seed: int = 0) -> Power:
    """The share of simulated studies of `tasks` tasks whose two-sided tests reject 'no gain' at `alpha`."""
    from scipy import stats

    tau2 = max(sd_tasks**2 - sd_seed**2 / seeds, 0.0)
    rng = np.random.default_rng(seed)
    true = rng.normal(effect, np.sqrt(tau2), size=(sims, tasks))
    observed = true + rng.normal(0.0, sd_seed, size=(sims, tasks, seeds)).mean(axis=2)
    w = stats.wilcoxon(observed, axis=1).pvalue
    t = stats.ttest_1samp(observed, 0.0, axis=1).pvalue
    return Power(tasks, effect, float(np.mean(w < alpha)), float(np.mean(t < alpha)))
