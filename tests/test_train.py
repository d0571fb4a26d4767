"""The trainer: resume reproduces the exact next losses, logs and result.json, clear errors."""

import pandas as pd
import pytest
import torch

import mbabench.train
from mbabench import constants as C
from mbabench import results
from mbabench.errors import MbabenchError
from mbabench.train import train_run

FAST = {"training.num_epochs": "3", "eval.rollout_every": "2", "eval.episodes": "1", "eval.max_steps": "8"}


def test_resume_reproduces_the_exact_next_losses(toy_demos, toy_env, tmp_path, monkeypatch):
    full = train_run("metaworld/drawer-open", "dp3_mba", 0, "smoke", out=tmp_path / "a", demos=toy_demos, overrides=FAST, progress=False)

    saves = []
    real_save = mbabench.train._save_checkpoint

    def crash_after_second_save(path, state):
        real_save(path, state)
        saves.append(state["epoch"])
        if len(saves) == 2:
            raise KeyboardInterrupt  # killed right after the epoch-1 checkpoint

    monkeypatch.setattr(mbabench.train, "_save_checkpoint", crash_after_second_save)
    monkeypatch.setattr(results, "code_version", lambda: "0.1.0+aaaaaaa")  # started under one commit ...
    monkeypatch.setattr(mbabench.train, "hardware_label", lambda dev: "GPU A")  # ... on one machine
    with pytest.raises(KeyboardInterrupt):
        train_run("metaworld/drawer-open", "dp3_mba", 0, "smoke", out=tmp_path / "b", demos=toy_demos, overrides=FAST, progress=False)
    monkeypatch.setattr(mbabench.train, "_save_checkpoint", real_save)
    monkeypatch.setattr(results, "code_version", lambda: "0.1.0+bbbbbbb")  # ... resumed under another
    monkeypatch.setattr(mbabench.train, "hardware_label", lambda dev: "GPU B")  # ... on another
    interrupted = results.run_dir(tmp_path / "b", "metaworld/drawer-open", "dp3_mba", "smoke", 0)
    assert not results.is_done(interrupted)
    resumed = train_run("metaworld/drawer-open", "dp3_mba", 0, "smoke", out=tmp_path / "b", demos=toy_demos, overrides=FAST, progress=False)

    a = results.read_table(full, C.RUN_TRAIN_LOG)
    b = results.read_table(resumed, C.RUN_TRAIN_LOG)
    assert list(b["epoch"]) == [0, 1, 2]
    for col in ("loss", "loss_action", "loss_object", "lr", "step"):
        assert a[col].tolist() == b[col].tolist(), col
    ea, eb = results.read_table(full, C.RUN_EVALS), results.read_table(resumed, C.RUN_EVALS)
    assert ea["success_rate"].tolist() == eb["success_rate"].tolist() and ea["epoch"].tolist() == [0, 2]
    # continuous evaluation numbers too (an untrained toy policy's success is 0 either way)
    for col in ("mean_return", "val_action_mse"):
        assert ea[col].tolist() == eb[col].tolist(), col
    r = results.RunResult.read(resumed)
    assert r.n_evals == 2 and r.epochs == 3
    assert r.top5_success == pytest.approx(ea["success_rate"].mean())
    # The run says which code made it: config.json keeps the start, result.json names both.
    assert r.code_version == "0.1.0+aaaaaaa..bbbbbbb"
    assert results.read_json(resumed / C.RUN_CONFIG)["code_version"] == "0.1.0+aaaaaaa"
    assert results.RunResult.read(full).code_version == results.read_json(full / C.RUN_CONFIG)["code_version"]
    # ... and what it ran on, every sitting (its wall time sums over them)
    assert r.hardware == "GPU A; GPU B"
    from mbabench.devices import hardware_label, resolve_device

    assert results.RunResult.read(full).hardware == hardware_label(resolve_device("auto"))
    assert hardware_label(torch.device("cpu")) == f"cpu, {torch.get_num_threads()} thread" + ("" if torch.get_num_threads() == 1 else "s")


def test_logs_result_and_done_runs_are_not_retrained(toy_demos, toy_env, tmp_path, capsys):
    folder = train_run("metaworld/drawer-open", "dp3", 1, "smoke", out=tmp_path, demos=toy_demos, overrides=FAST, progress=False)
    assert folder == tmp_path / "metaworld" / "drawer-open" / "dp3" / "smoke" / "seed1"
    for name in (C.RUN_CONFIG, C.RUN_CHECKPOINT, C.RUN_TRAIN_LOG, C.RUN_EVALS, C.RUN_EPISODES, C.RUN_RESULT):
        assert (folder / name).exists(), name
    evals = results.read_table(folder, C.RUN_EVALS)
    assert evals["val_action_mse"].notna().all() and (evals["val_action_mse"] > 0).all()
    episodes = pd.read_parquet(folder / C.RUN_EPISODES)
    assert len(episodes) == 2 and set(episodes["epoch"]) == {0, 2}
    mtime = (folder / C.RUN_RESULT).stat().st_mtime
    capsys.readouterr()
    assert train_run("metaworld/drawer-open", "dp3", 1, "smoke", out=tmp_path, demos=toy_demos, overrides=FAST, progress=False) == folder
    assert (folder / C.RUN_RESULT).stat().st_mtime == mtime
    assert capsys.readouterr().err == f"notice: {folder} is finished; nothing trained (--no-resume --overwrite trains it again)\n"
    # The folder is named without the overrides: other settings must neither reuse the finished run...
    with pytest.raises(MbabenchError, match=r"the finished run used other settings \(training.lr: 0.0001 -> 0.1\)"):
        train_run("metaworld/drawer-open", "dp3", 1, "smoke", out=tmp_path, demos=toy_demos,
                  overrides={**FAST, "training.lr": "0.1"}, progress=False)
    (folder / C.RUN_RESULT).unlink()  # ...nor resume an unfinished one
    with pytest.raises(MbabenchError, match=r"the existing run used other settings \(training.lr: 0.0001 -> 0.1\)"):
        train_run("metaworld/drawer-open", "dp3", 1, "smoke", out=tmp_path, demos=toy_demos,
                  overrides={**FAST, "training.lr": "0.1"}, progress=False)


def test_missing_demos_names_the_generate_command(tmp_path):
    with pytest.raises(MbabenchError, match="mbabench generate-demos --tasks metaworld/hammer"):
        train_run("metaworld/hammer", "dp3", 0, "smoke", out=tmp_path / "runs", demos=tmp_path / "nodata", progress=False)


def test_unknown_policy_and_bad_override(tmp_path):
    with pytest.raises(MbabenchError, match="unknown policy"):
        train_run("metaworld/hammer", "dp4", 0, "smoke", out=tmp_path, demos=tmp_path)
    with pytest.raises(MbabenchError, match="unknown field"):
        train_run("metaworld/hammer", "dp3", 0, "smoke", out=tmp_path, demos=tmp_path, overrides={"training.epochs": "3"})


def test_cli_train_without_demos_exits_2_with_one_line(tmp_path, monkeypatch, capsys):
    import sys

    from mbabench import cli

    monkeypatch.setattr(sys, "argv", ["mbabench", "train", "--task", "metaworld/hammer", "--policy", "dp3", "--profile", "smoke",
                                      "--out", str(tmp_path / "runs"), "--demos", str(tmp_path / "none")])
    with pytest.raises(SystemExit) as e:
        cli.main()
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "generate-demos --tasks metaworld/hammer" in err and "Traceback" not in err


def test_open_loop_action_mse_compares_sampled_and_demo_actions_on_held_out_windows(toy_demos):
    """A policy that returns the demo's actions plus 0.5 scores 0.25 exactly; the held-out split is used."""
    import torch

    from mbabench.demos.dataset import DemoDataset
    from mbabench.demos.store import store_path
    from mbabench.train import open_loop_action_mse

    val = DemoDataset(store_path(toy_demos, "metaworld/drawer-open"), split="val")
    train = DemoDataset(store_path(toy_demos, "metaworld/drawer-open"), split="train")
    assert 0 < len(val) < len(train)
    view = train.split_view("val")  # what the trainer uses: the same split without re-reading the store
    assert view.store is train.store and (view.indices == val.indices).all() and len(train) > len(view)

    class Offset:
        def predict_action(self, batch, generator=None):
            return {"action_pred": batch[C.ACTION] + 0.5}

    assert open_loop_action_mse(Offset(), val, torch.device("cpu")) == pytest.approx(0.25)


def test_max_steps_per_epoch_caps_the_batches_of_every_epoch(toy_demos, toy_env, tmp_path):
    """`smoke` caps its epochs so that a full 100-demo store trains in seconds, not a full pass."""
    from mbabench.profiles import resolve_profile

    assert resolve_profile("smoke").training.max_steps_per_epoch == 8
    assert resolve_profile("paper").training.max_steps_per_epoch is None
    folder = train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path, demos=toy_demos,
                       overrides={**FAST, "training.max_steps_per_epoch": "2"}, progress=False)
    assert results.read_table(folder, C.RUN_TRAIN_LOG)["step"].tolist() == [2, 4, 6]


def test_a_demo_seed_trains_on_its_own_store_and_is_recorded_in_every_run_file(toy_demos, toy_env, tmp_path):
    import shutil

    import zarr

    from mbabench.demos.store import store_path
    from mbabench.io import read_json
    from mbabench.report.aggregation import summarize

    shutil.copytree(store_path(toy_demos, "metaworld/drawer-open"), store_path(toy_demos, "metaworld/drawer-open", 1))
    folder = train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path / "runs", demos=toy_demos,
                       overrides=FAST, progress=False, demo_seed=1)
    assert folder == tmp_path / "runs" / "metaworld" / "drawer-open" / "dp3" / "smoke" / "seed0-demo1"
    assert read_json(folder / C.RUN_CONFIG)["demo_seed"] == 1 and results.RunResult.read(folder).demo_seed == 1
    (row,) = summarize(tmp_path / "runs").itertuples()
    assert (row.seed, row.demo_seed) == (0, 1)
    with pytest.raises(MbabenchError, match="--seed 2"):  # demo set 2 was never generated: no fallback to another
        train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path / "runs", demos=toy_demos,
                  overrides=FAST, progress=False, demo_seed=2)
    zarr.open_group(str(store_path(toy_demos, "metaworld/drawer-open", 1)), mode="r+").attrs["seed"] = 5
    with pytest.raises(MbabenchError, match="holds the demos of seed 5, not demo set 1"):
        train_run("metaworld/drawer-open", "dp3", 1, "smoke", out=tmp_path / "runs", demos=toy_demos,
                  overrides=FAST, progress=False, demo_seed=1)


def test_a_non_finite_loss_stops_the_run_without_a_result(toy_demos, toy_env, tmp_path, monkeypatch):
    real = mbabench.train.build_task_policy

    def diverging(*args, **kwargs):  # a policy whose loss turns NaN, as a diverged run's does
        model = real(*args, **kwargs)
        compute = model.compute_loss
        model.compute_loss = lambda batch: {k: v * float("nan") for k, v in compute(batch).items()}
        return model

    monkeypatch.setattr(mbabench.train, "build_task_policy", diverging)
    with pytest.raises(MbabenchError, match=r"the training loss became nan in epoch 0 \(step \d+\); the run is stopped"):
        train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path / "runs", demos=toy_demos, progress=False)
    folder = results.run_dir(tmp_path / "runs", "metaworld/drawer-open", "dp3", "smoke", 0)
    assert not results.is_done(folder) and not (folder / C.RUN_TRAIN_LOG).exists()


def test_each_sitting_records_its_environment_and_an_older_config_still_resumes(toy_demos, toy_env, tmp_path, monkeypatch):
    """config.json lists the CPU, kernels and threads of every sitting; a folder written before they were
    recorded (no `environments` key) resumes, since only the profile is compared."""
    saves = []
    real_save = mbabench.train._save_checkpoint

    def crash_after_first_save(path, state):
        real_save(path, state)
        saves.append(state["epoch"])
        if len(saves) == 1:
            raise KeyboardInterrupt

    monkeypatch.setattr(mbabench.train, "_save_checkpoint", crash_after_first_save)
    with pytest.raises(KeyboardInterrupt):
        train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path, demos=toy_demos, overrides=FAST, progress=False)
    folder = results.run_dir(tmp_path, "metaworld/drawer-open", "dp3", "smoke", 0)
    config = results.read_json(folder / C.RUN_CONFIG)
    (first,) = config.pop("environments")
    assert first["torch_threads"] == torch.get_num_threads() and first["torch_cpu_capability"]
    results.write_json(folder / C.RUN_CONFIG, config)  # as the code before this record wrote it
    monkeypatch.setattr(mbabench.train, "_save_checkpoint", real_save)
    train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path, demos=toy_demos, overrides=FAST, progress=False)
    assert results.is_done(folder)
    assert [e["cpu"] for e in results.read_json(folder / C.RUN_CONFIG)["environments"]] == [first["cpu"]]
