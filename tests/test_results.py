"""Results schema: run folders named by key, top-k metric, atomic logs."""

import dataclasses

import pytest

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.io import write_json
from mbabench.results import RunKey, RunResult, append_evals, read_table, running_top_k, top_k_mean


def test_run_folder_is_named_by_key(tmp_path):
    key = RunKey("metaworld/hammer", "dp3_mba", "smoke", 2)
    assert key.folder(tmp_path) == tmp_path / "metaworld" / "hammer" / "dp3_mba" / "smoke" / "seed2"
    assert str(key) == "metaworld/hammer/dp3_mba/smoke/seed2"


def test_top5_on_a_known_sequence():
    rates = [0.0, 0.1, 0.5, 0.3, 0.9, 0.2, 0.8, 0.4]
    assert top_k_mean(rates) == pytest.approx((0.9 + 0.8 + 0.5 + 0.4 + 0.3) / 5)
    assert top_k_mean([0.2, 0.4]) == pytest.approx(0.3)  # fewer than 5 evaluations
    run = running_top_k(rates)
    assert run[0] == 0.0 and run[4] == pytest.approx((0.9 + 0.5 + 0.3 + 0.1 + 0.0) / 5)
    assert run[-1] == pytest.approx(top_k_mean(rates))
    with pytest.raises(MbabenchError):
        top_k_mean([])


def test_running_top5_on_a_known_sequence():
    """DP3's LargestKRecorder after each evaluation: the mean of the (up to) 5 best so far."""
    rates = [0.1, 0.5, 0.3, 0.9, 0.2, 0.4, 0.8]
    assert running_top_k(rates, 5) == pytest.approx([0.1, 0.3, 0.3, 0.45, 0.4, 0.46, 0.58])


def test_eval_log_appends_and_validates_columns(tmp_path):
    row = dict(epoch=0, step=10, success_rate=0.5, n_episodes=2, mean_return=1.0, top5_so_far=0.5, eval_time_s=1.0, protocol="mbabench", val_action_mse=0.01)
    append_evals(tmp_path, [row])
    append_evals(tmp_path, [{**row, "epoch": 1}])
    df = read_table(tmp_path, C.RUN_EVALS)
    assert list(df.epoch) == [0, 1]
    with pytest.raises(MbabenchError, match="wrong columns"):
        append_evals(tmp_path, [{"epoch": 2}])


def test_result_round_trip_and_corrupt_file(tmp_path):
    r = RunResult("metaworld/reach", "dp3", "smoke", 0, 0.5, 0.4, 0.6, 3, 4, 5, 12.0, "0.1.0", 1)
    r.write(tmp_path)
    assert RunResult.read(tmp_path) == r
    (tmp_path / C.RUN_RESULT).write_text("{not json")
    with pytest.raises(MbabenchError, match="corrupt JSON"):
        RunResult.read(tmp_path)
    # results written before `hardware` was recorded still read (the study's early runs); a missing
    # metric does not
    old = {k: v for k, v in dataclasses.asdict(r).items() if k != "hardware"}
    write_json(tmp_path / C.RUN_RESULT, old)
    assert RunResult.read(tmp_path) == r and r.hardware == ""
    write_json(tmp_path / C.RUN_RESULT, {k: v for k, v in old.items() if k != "top5_success"})
    with pytest.raises(MbabenchError, match="missing field.s. top5_success"):
        RunResult.read(tmp_path)


def test_code_version_is_dirty_when_the_package_or_the_task_registry_changed(tmp_path, monkeypatch):
    """A result made with an edited tasks.yaml (episode lengths, success rules) cannot be re-made from the
    commit it names, so its code version says `.dirty`; untracked files do not count."""
    import subprocess

    from mbabench import __version__, results

    def git(*args):
        subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=tmp_path, check=True,
                       capture_output=True)

    (tmp_path / "mbabench").mkdir()
    (tmp_path / "mbabench" / "results.py").write_text("# the package\n")
    (tmp_path / "tasks.yaml").write_text("tasks: {}\n")
    (tmp_path / "README.md").write_text("not code\n")
    git("init", "-q")
    git("add", ".")
    git("commit", "-qm", "c")
    monkeypatch.setattr(results, "__file__", str(tmp_path / "mbabench" / "results.py"))
    clean = results.code_version()
    assert clean.startswith(f"{__version__}+") and not clean.endswith(".dirty")
    (tmp_path / "README.md").write_text("edited, outside the package\n")
    (tmp_path / "mbabench" / "new.py").write_text("untracked\n")
    assert results.code_version() == clean
    (tmp_path / "tasks.yaml").write_text("tasks: {edited: 1}\n")
    assert results.code_version() == clean + ".dirty"
    git("checkout", "-q", "tasks.yaml")
    (tmp_path / "mbabench" / "results.py").write_text("# edited\n")
    assert results.code_version() == clean + ".dirty"
