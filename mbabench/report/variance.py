"""Where a score's spread comes from: the demo set, the training seed, and the evaluation episodes.

Where a task has runs on several demo sets (`generate-demos --seed`) crossed with several training seeds,
each run's score is modelled as

    y[d, s] = μ + a[d] + b[s] + e[d, s],   a ~ N(0, σ²_demo),  b ~ N(0, σ²_seed),  e ~ N(0, σ²_residual)

(one run per demo set x seed cell, so the interaction is inside the residual), and the three variances are
estimated by REML with statsmodels' MixedLM: a single group holding every run, the demo set and the seed as
crossed variance components. It is fitted per task to each policy's top-5 and to the paired Δ (the +MBA run
minus the base run of the same demo set and seed), and pooled over tasks with the task as a fixed effect and
the demo set and the seed nested in the task (one σ² each, shared by the tasks: a pooled figure, in points²).

Intervals are a parametric bootstrap: N_BOOTSTRAP data sets simulated from the fitted model (fixed seed),
each refitted the same way; the 2.5 and 97.5 percentiles of each component and each share. With 3 demo sets
and 3 seeds a variance has 2 degrees of freedom, so these intervals are wide, and honestly so.

The evaluation episodes' own noise is shown beside the fit, not inside it: an evaluation of n episodes at
success rate p has binomial variance p(1 - p) / n. A top-5 averages the k = min(5, evaluations) best
evaluations; treating those as independent binomial draws at their observed rates gives
Var(top-5) ≈ Σ p_i (1 - p_i) / n / k² (it ignores that the 5 are the best of more, and that every evaluation
replays the same fixed reset seeds). For a paired Δ the two runs' variances are added (their episodes are
drawn by different policies). In the fit this noise is part of the residual (and of the other components,
once per run); the side-by-side figure says how much of the residual it can explain.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from mbabench.report.aggregation import METHODS, PAIRS, with_demo_seed
from mbabench.report.stats import BOOTSTRAP_SEED

N_BOOTSTRAP = 200  # parametric-bootstrap refits per fit (15-35 ms each for 3 x 3 runs: ~1 min for two tasks)
COMPONENTS = ("demo", "seed", "residual")
POOLED = "pooled"  # the task column of a fit over every task
VARIANCE_COLUMNS = ("level", "task", "quantity", "policy", "base", "n_demo_sets", "n_seeds", "n_runs", "mean",
                    "demo_var", "demo_low", "demo_high", "seed_var", "seed_low", "seed_high",
                    "residual_var", "residual_low", "residual_high", "demo_share", "demo_share_low", "demo_share_high",
                    "seed_share", "seed_share_low", "seed_share_high", "residual_share", "residual_share_low",
                    "residual_share_high", "episodes_var", "demo_seeds", "per_demo_mean", "n_bootstrap")
# quantity: "top5" (a policy's top-5, base = "") or "delta" (the paired Δ of `policy` = +MBA over `base`);
# *_var in points², shares of their sum; per_demo_mean: the mean over seeds on each demo set of `demo_seeds`.


def has_design(summary) -> bool:
    """Whether some task of some policy has runs on ≥ 2 demo sets and ≥ 2 training seeds (else nothing to split)."""
    summary = with_demo_seed(summary)
    sizes = summary.groupby(["task", "policy"]).agg(d=("demo_seed", "nunique"), s=("seed", "nunique"))
    return bool(((sizes["d"] >= 2) & (sizes["s"] >= 2)).any())


def episodes_var(success_pct, eval_set: str) -> float:
    """The binomial variance (points²) of a run's top-5 from its evaluations' success rates (see the module
    docstring); NaN when its episode count is unknown."""
    n = episode_count(eval_set)
    rates = sorted((float(x) / 100 for x in success_pct), reverse=True)[:5]
    if not rates or not n:
        return math.nan
    return float(1e4 * sum(p * (1 - p) / n for p in rates) / len(rates) ** 2)


def episode_count(eval_set: str) -> int | None:
    """"mbabench:100000+20" -> 20 (`results.eval_set_label`'s format); None when not recorded."""
    try:
        return int(str(eval_set).split(" ")[0].rsplit("+", 1)[1])
    except (IndexError, ValueError):
        return None


def decompose(summary, n_boot: int | None = None, seed: int = BOOTSTRAP_SEED):
    """One row per (task or POOLED) x (each policy's top-5, each pair's Δ) with ≥ 2 demo sets and ≥ 2 seeds;
    `n_boot` bootstrap refits per row (default N_BOOTSTRAP)."""
    import pandas as pd

    n_boot = N_BOOTSTRAP if n_boot is None else n_boot

    rows = []
    for quantity, policy, base, runs in _quantities(with_demo_seed(summary)):
        tasks = [t for t, g in runs.groupby("task") if g["demo_seed"].nunique() >= 2 and g["seed"].nunique() >= 2]
        for task in tasks:
            rows.append(_row("task", task, quantity, policy, base, runs[runs["task"] == task], n_boot, seed))
        if len(tasks) >= 2:
            rows.append(_row(POOLED, POOLED, quantity, policy, base, runs[runs["task"].isin(tasks)], n_boot, seed))
    return pd.DataFrame(rows, columns=list(VARIANCE_COLUMNS))


def _quantities(summary):
    """(quantity, policy, base, runs with columns task, demo_seed, seed, y, episodes_var) per policy and pair."""
    import pandas as pd

    summary = summary.assign(episodes_var=[episodes_var(c, e) for c, e in zip(summary["eval_success_pct"],
                                                                             summary["eval_set"])])
    keys = ["task", "demo_seed", "seed"]
    for policy in [p for p in METHODS if p in set(summary["policy"])]:
        runs = summary[summary["policy"] == policy]
        yield "top5", policy, "", runs[[*keys, "episodes_var"]].assign(y=runs["top5_pct"].to_numpy(float))
    for base, mba in PAIRS:
        cols = [*keys, "top5_pct", "episodes_var"]
        both = pd.merge(summary.loc[summary["policy"] == base, cols], summary.loc[summary["policy"] == mba, cols],
                        on=keys, suffixes=("_b", "_m"))  # the same task, demo set and seed (paired.PAIR_KEY)
        if len(both):
            yield "delta", mba, base, both[keys].assign(y=both["top5_pct_m"] - both["top5_pct_b"],
                                                        episodes_var=both["episodes_var_m"] + both["episodes_var_b"])


def _row(level: str, task: str, quantity: str, policy: str, base: str, runs, n_boot: int, seed: int) -> dict:
    fitted = fit_components(runs)
    boot = bootstrap_components(runs, fitted, n_boot, seed)
    row = dict(level=level, task=task, quantity=quantity, policy=policy, base=base,
               n_demo_sets=int(runs["demo_seed"].nunique()), n_seeds=int(runs["seed"].nunique()), n_runs=len(runs),
               mean=float(runs["y"].mean()), episodes_var=float(runs["episodes_var"].mean()),
               n_bootstrap=int(len(boot)))
    total = sum(fitted[c] for c in COMPONENTS)
    for i, c in enumerate(COMPONENTS):
        row[f"{c}_var"] = fitted[c]
        row[f"{c}_share"] = fitted[c] / total if total > 0 else math.nan
        values = boot[:, i] if len(boot) else np.array([math.nan])
        shares = boot[:, i] / boot.sum(axis=1) if len(boot) else np.array([math.nan])
        row[f"{c}_low"], row[f"{c}_high"] = _interval(values)
        row[f"{c}_share_low"], row[f"{c}_share_high"] = _interval(shares)
    per_demo = runs.groupby("demo_seed")["y"].mean()
    row["demo_seeds"], row["per_demo_mean"] = [int(d) for d in per_demo.index], [float(v) for v in per_demo]
    return row


def _interval(values) -> tuple[float, float]:
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if not len(values):
        return math.nan, math.nan
    low, high = np.percentile(values, [2.5, 97.5])
    return float(low), float(high)


def _design(runs):
    """MixedLM's inputs: fixed effects (an intercept, or one per task), and the demo and seed components,
    each level a task's own (nested in the task), as statsmodels' VCSpec."""
    import pandas as pd
    from statsmodels.regression.mixed_linear_model import VCSpec

    tasks = runs["task"].astype(str)
    exog = pd.get_dummies(tasks).to_numpy(float)  # one column per task: an intercept when there is one task
    names, levels, mats = [], [], []
    for comp, col in (("demo", "demo_seed"), ("seed", "seed")):
        cells = pd.get_dummies(tasks + "|" + runs[col].astype(str))
        names.append(comp)
        levels.append(list(cells.columns))
        mats.append([cells.to_numpy(float)])
    return exog, VCSpec(names, levels, mats)


def fit_components(runs, y=None, design=None) -> dict[str, float]:
    """REML estimates (points²) of the demo-set, seed and residual variances of `runs` (or of `y` on the same
    design); all 0 when every run scored the same (nothing to split)."""
    from statsmodels.regression.mixed_linear_model import MixedLM

    y = runs["y"].to_numpy(float) if y is None else y
    exog, vc = design if design is not None else _design(runs)
    if np.ptp(y - exog @ np.linalg.lstsq(exog, y, rcond=None)[0]) < 1e-9:
        return dict.fromkeys(COMPONENTS, 0.0)
    with warnings.catch_warnings():  # boundary fits (a component at 0) are expected with 3 levels: not a failure
        warnings.simplefilter("ignore")
        model = MixedLM(y, exog, groups=np.zeros(len(y)), exog_vc=vc)
        try:
            result = model.fit(reml=True)
        except (np.linalg.LinAlgError, ValueError):
            return dict.fromkeys(COMPONENTS, math.nan)
    vcomp = dict(zip(model.exog_vc.names, np.asarray(result.vcomp, dtype=float)))
    return dict(demo=vcomp["demo"], seed=vcomp["seed"], residual=float(result.scale))


def bootstrap_components(runs, fitted: dict[str, float], n_boot: int, seed: int):
    """(n_boot, 3) refitted components of data simulated from `fitted` (a parametric bootstrap); empty when the
    fit failed or there was nothing to split."""
    if n_boot <= 0 or any(not math.isfinite(fitted[c]) for c in COMPONENTS) or sum(fitted.values()) <= 0:
        return np.empty((0, len(COMPONENTS)))
    design = _design(runs)
    exog, vc = design
    mean = exog @ np.linalg.lstsq(exog, runs["y"].to_numpy(float), rcond=None)[0]
    z_demo, z_seed = vc.mats[0][0], vc.mats[1][0]
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_boot):
        y = (mean + z_demo @ rng.normal(0, math.sqrt(fitted["demo"]), z_demo.shape[1])
             + z_seed @ rng.normal(0, math.sqrt(fitted["seed"]), z_seed.shape[1])
             + rng.normal(0, math.sqrt(fitted["residual"]), len(mean)))
        refit = fit_components(runs, y, design)
        out.append([refit[c] for c in COMPONENTS])
    out = np.asarray(out, dtype=float)
    return out[np.isfinite(out).all(axis=1)]
