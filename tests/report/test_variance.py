"""The variance decomposition recovers known components, the binomial noise is the stated formula, pairs never
cross demo sets, and the report adds the variance outputs only when a task has several demo sets and seeds."""

import math

import numpy as np
import pandas as pd
import pytest

from mbabench.report import build, paired_deltas, unpaired
from mbabench.report.aggregation import SUMMARY_COLUMNS
from mbabench.report.variance import decompose, episodes_var, fit_components, has_design

SD = {"demo": 8.0, "seed": 4.0, "residual": 3.0}  # points: shares 64 / 16 / 9 of 89


def _runs(n_tasks: int, n_demo: int, n_seed: int, sd: dict, seed: int = 7) -> pd.DataFrame:
    """Scores with known crossed demo-set and seed effects, each task its own levels and mean."""
    rng = np.random.default_rng(seed)
    rows = []
    for t in range(n_tasks):
        a, b = rng.normal(0, sd["demo"], n_demo), rng.normal(0, sd["seed"], n_seed)
        for d in range(n_demo):
            for s in range(n_seed):
                rows.append(dict(task=f"metaworld/t{t}", demo_seed=d, seed=s,
                                 y=40 + 5 * t + a[d] + b[s] + rng.normal(0, sd["residual"])))
    return pd.DataFrame(rows)


def test_known_components_are_recovered_by_the_pooled_fit():
    # three data sets of 10 tasks x 6 demo sets x 6 seeds: each component's mean estimate has ~12% relative SE
    fits = [fit_components(_runs(n_tasks=10, n_demo=6, n_seed=6, sd=SD, seed=k)) for k in range(3)]
    for comp, sd in SD.items():
        mean = np.mean([f[comp] for f in fits])
        assert 0.65 * sd**2 < mean < 1.35 * sd**2, (comp, fits)


def test_a_component_that_is_absent_gets_a_small_share():
    fitted = fit_components(_runs(n_tasks=8, n_demo=5, n_seed=5, sd={"demo": 10.0, "seed": 0.0, "residual": 2.0}))
    assert fitted["seed"] < 0.05 * fitted["demo"], fitted


def test_identical_scores_split_nothing():
    runs = _runs(1, 3, 3, SD).assign(y=0.0)
    assert fit_components(runs) == {"demo": 0.0, "seed": 0.0, "residual": 0.0}


def test_episode_noise_is_the_binomial_variance_of_the_top5_mean():
    # the five best of six evaluations at 50% over 20 episodes: 5 x 0.25/20 / 5² = 0.0025 -> 25 points²
    assert episodes_var([50, 50, 0, 50, 50, 50], "mbabench:100000+20") == pytest.approx(25.0)
    assert episodes_var([100, 100, 0], "dp3:unseeded+20") == pytest.approx(0.0)  # top-5 of 3: p = 1, 1, 0
    assert math.isnan(episodes_var([50], ""))


def _summary(effects: dict, tasks=("metaworld/dial-turn", "metaworld/bin-picking"), demo_seeds=(0, 1, 2),
             seeds=(0, 1, 2), seed: int = 3) -> pd.DataFrame:
    """A summary of cpu runs: per policy a base score plus demo-set and seed effects (points, rounded)."""
    rng = np.random.default_rng(seed)
    rows = []
    for task in tasks:
        demo = rng.normal(0, effects["demo"], len(demo_seeds))
        for policy, base in (("dp3", 30.0), ("dp3_mba", 45.0)):
            train = rng.normal(0, effects["seed"], len(seeds))
            for i, d in enumerate(demo_seeds):
                for j, s in enumerate(seeds):
                    top5 = float(np.clip(base + demo[i] + train[j] + rng.normal(0, effects["residual"]), 0, 100))
                    curve = [0.0, *([top5] * 5)]
                    rows.append(dict(task=task, suite="metaworld", group="very_hard", policy=policy, profile="cpu",
                                     seed=s, demo_seed=d, top5_pct=top5, final_pct=top5, trained_mean_pct=top5,
                                     best_pct=top5, best_epoch=16, n_evals=6, epochs=81, wall_time_s=60.0,
                                     code_version="test", suite_version=1, eval_set="mbabench:100000+20",
                                     motion_translation_cm=math.nan, motion_rotation_deg=math.nan,
                                     protocol="mbabench", eval_epochs=[0, 16, 32, 48, 64, 80],
                                     eval_success_pct=curve, hardware="cpu"))
    return pd.DataFrame(rows, columns=list(SUMMARY_COLUMNS))


def test_decompose_gives_per_task_and_pooled_rows_with_intervals():
    rows = decompose(_summary({"demo": 15.0, "seed": 1.0, "residual": 1.0}), n_boot=15)
    scores = {(r.task, r.quantity, r.policy) for r in rows.itertuples()}
    for task in ("metaworld/dial-turn", "metaworld/bin-picking", "pooled"):
        assert {(task, "top5", "dp3"), (task, "top5", "dp3_mba"), (task, "delta", "dp3_mba")} <= scores
    for r in rows.itertuples():
        shares = [r.demo_share, r.seed_share, r.residual_share]
        assert sum(shares) == pytest.approx(1.0) and all(0 <= s <= 1 for s in shares)
        for c in ("demo", "seed", "residual"):
            low, high = getattr(r, f"{c}_share_low"), getattr(r, f"{c}_share_high")
            assert 0 <= low <= high <= 1
        assert r.n_demo_sets == 3 and r.n_seeds == 3 and len(r.per_demo_mean) == 3 and r.n_bootstrap > 10
    top5 = rows[(rows["quantity"] == "top5") & (rows["task"] == "pooled")]
    assert (top5["demo_share"] > 0.5).all()  # the demo set dominates the top-5 by construction
    # the demo effect is shared by both policies of a task and cancels in the paired Δ
    delta = rows[(rows["quantity"] == "delta") & (rows["task"] == "pooled")].iloc[0]
    assert delta["demo_var"] < 0.1 * top5["demo_var"].min()


def test_pairs_never_cross_demo_sets():
    summary = _summary({"demo": 0.0, "seed": 0.0, "residual": 0.0}, tasks=("metaworld/dial-turn",),
                       demo_seeds=(0, 1), seeds=(0,))
    crossed = summary[((summary["policy"] == "dp3") & (summary["demo_seed"] == 0))
                      | ((summary["policy"] == "dp3_mba") & (summary["demo_seed"] == 1))]
    assert paired_deltas(crossed).empty  # the same task and seed, but trained on other demos: no pair
    summary.loc[(summary["policy"] == "dp3_mba") & (summary["demo_seed"] == 1), "top5_pct"] += 10
    (row,) = paired_deltas(summary).itertuples()
    assert row.n_seeds == 2 and row.delta == pytest.approx(15 + 10 / 2)  # (+15) on demo set 0, (+25) on set 1
    summary.loc[(summary["policy"] == "dp3") & (summary["demo_seed"] == 1), "eval_set"] = "mbabench:5+20"
    assert unpaired(summary) == ["metaworld/dial-turn seed 0 demo set 1: dp3 on mbabench:5+20, dp3_mba on "
                                 "mbabench:100000+20"]


def test_the_report_adds_the_decomposition_only_with_several_demo_sets(tmp_path, monkeypatch):
    one = _summary({"demo": 5.0, "seed": 5.0, "residual": 2.0}, demo_seeds=(0,))
    assert not has_design(one) and has_design(_summary({"demo": 5.0, "seed": 5.0, "residual": 2.0}))
    for name, summary in (("one", one), ("three", _summary({"demo": 5.0, "seed": 5.0, "residual": 2.0}))):
        (tmp_path / name).mkdir()
        summary.to_parquet(tmp_path / name / "summary.parquet")
    build(from_summary=tmp_path / "one" / "summary.parquet", out=tmp_path / "one" / "report", fmt="markdown")
    assert not (tmp_path / "one" / "report" / "variance.parquet").exists() and not (tmp_path / "one" / "report" / "variance.md").exists()
    assert "Demo set" not in (tmp_path / "one" / "report" / "runs.md").read_text()
    monkeypatch.setattr("mbabench.report.variance.N_BOOTSTRAP", 20)  # the report's default is slower than needed here
    rep = build(from_summary=tmp_path / "three" / "summary.parquet", out=tmp_path / "three" / "report",
                fmt=["markdown", "latex"])
    table = (tmp_path / "three" / "report" / "variance.md").read_text()
    assert "Pooled over 2 tasks" in table and "Δ DP3 → DP3+MBA" in table and "3 × 3 |" in table  # a full grid
    assert (tmp_path / "three" / "report" / "variance.png").exists() and (tmp_path / "three" / "report" / "variance.parquet").exists()
    assert "Demo set" in (tmp_path / "three" / "report" / "runs.md").read_text()
    assert "9 runs (training seeds × 3 demo sets" in (tmp_path / "three" / "report" / "table1.md").read_text()
    assert rep.missing == 0


def test_an_unfinished_grid_says_how_many_runs_the_fit_had():
    """An interim study's "2 × 3" must not read as six runs per demo set when demo set 1 has one so far."""
    from mbabench.report.stats_tables import _design_label

    assert _design_label({"n_demo_sets": 2, "n_seeds": 3, "n_runs": 6}, tasks=1) == "2 × 3"
    assert _design_label({"n_demo_sets": 2, "n_seeds": 3, "n_runs": 4}, tasks=1) == "2 × 3 (4 of 6)"
    assert _design_label({"n_demo_sets": 2, "n_seeds": 3, "n_runs": 8}, tasks=2) == "2 × 3 (8 of 12)"  # pooled
