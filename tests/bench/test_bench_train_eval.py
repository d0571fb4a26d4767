"""`bench train` (plain vs fast short runs) and `bench eval` (batched vs one by one) on toy data."""

from mbabench.bench.eval import bench_eval
from mbabench.bench.train import bench_train
from mbabench.train import train_run

FAST = {"training.num_epochs": "1", "eval.episodes": "2", "eval.max_steps": "8", "eval.video_episodes": "0"}


def test_bench_train_runs_both_paths(toy_demos, toy_env):
    res = bench_train("metaworld/drawer-open", ("dp3",), "smoke", steps=2, episodes=1, demos=toy_demos, device="cpu",
                      overrides={"eval.max_steps": "8", "eval.video_episodes": "0"})
    (row,) = res["rows"]
    assert row["policy"] == "dp3" and row["wall_s_plain"] > 0 and row["wall_s_fast"] > 0 and row["wall_s_speedup"] > 0


def test_bench_eval_batched_equals_one_by_one(toy_demos, toy_env, tmp_path):
    run = train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path, demos=toy_demos, overrides=FAST, progress=False)
    res = bench_eval(run, episodes=3, modes=("batched", "sequential"), device="cpu")
    assert res["modes"]["sequential"]["same_episodes_as_batched"]
    assert res["modes"]["batched"]["wall_vs_batched"] == 1.0
