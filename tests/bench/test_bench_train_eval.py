"""`bench train` (plain vs fast short runs) and `bench eval` (batched vs one by one) on toy data."""

import pytest

from mbabench.bench.eval import bench_eval
from mbabench.bench.train import bench_train
from mbabench.train import train_run

FAST = {"training.num_epochs": "1", "eval.episodes": "2", "eval.max_steps": "8", "eval.video_episodes": "0"}


def test_bench_train_runs_both_paths(toy_demos, toy_env):
    res = bench_train("metaworld/drawer-open", ("dp3",), "smoke", steps=2, episodes=1, demos=toy_demos, device="cpu",
                      overrides={"eval.max_steps": "8", "eval.video_episodes": "0"})
    (row,) = res["rows"]
    assert row["policy"] == "dp3" and row["wall_s_speedup"] == pytest.approx(row["wall_s_plain"] / row["wall_s_fast"])
    from mbabench.memory import peak_rss_bytes

    assert 0 < row["peak_rss_mb_plain"] and 0 < row["peak_rss_mb_fast"] <= peak_rss_bytes() / 2**20 + 1
    for path in ("plain", "fast"):  # each path trained the steps asked for, and the per-step time is of those
        assert row[f"steps_{path}"] == 2 and row[f"s_per_step_{path}"] == pytest.approx(row[f"train_s_{path}"] / 2)
    assert (row["precision_plain"], row["fast_path_plain"]) == ("fp32", False)  # the reference really is fp32 eager
    assert row["fast_path_fast"] is True


def test_bench_eval_batched_equals_one_by_one(toy_demos, toy_env, tmp_path):
    run = train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path, demos=toy_demos, overrides=FAST, progress=False)
    res = bench_eval(run, episodes=3, modes=("batched", "sequential"), device="cpu")
    batched, sequential = res["modes"]["batched"], res["modes"]["sequential"]
    assert sequential["same_episodes_as_batched"]  # outcome and length of every episode
    # the returns are continuous: episodes with other scenes or actions would not agree even at 0% success
    assert len(set(batched["returns"])) == 3  # three different scenes
    assert sequential["returns"] == pytest.approx(batched["returns"], abs=1e-3)
    assert sequential["max_return_diff_vs_batched"] < 1e-3
