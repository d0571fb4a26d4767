"""A bad input is refused before anything on disk is touched: `--no-resume` with missing demos or a
bad device, a missing encoder, a corrupt run folder or study file are one-line errors, and the
earlier run's files are still there."""

import pytest
import torch

from mbabench import constants as C
from mbabench import results
from mbabench.errors import MbabenchError
from mbabench.tasks import get_task
from mbabench.train import train_run

FAST = {"training.num_epochs": "1", "eval.rollout_every": "1", "eval.episodes": "1", "eval.max_steps": "8"}
KEPT = (C.RUN_CHECKPOINT, C.RUN_TRAIN_LOG, C.RUN_EVALS, C.RUN_RESULT)


def test_no_resume_with_missing_demos_keeps_the_finished_run(toy_demos, toy_env, tmp_path):
    folder = train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path / "runs", demos=toy_demos, overrides=FAST,
                       progress=False)
    before = {name: (folder / name).read_bytes() for name in KEPT}
    with pytest.raises(MbabenchError, match="holds a finished run .* add --overwrite"):
        train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path / "runs", demos=toy_demos,
                  overrides=FAST, resume=False, progress=False)
    assert {name: (folder / name).read_bytes() for name in KEPT} == before
    with pytest.raises(MbabenchError, match="mbabench generate-demos --tasks metaworld/drawer-open"):
        train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path / "runs", demos=tmp_path / "no-demos",
                  overrides=FAST, resume=False, overwrite=True, progress=False)
    assert {name: (folder / name).read_bytes() for name in KEPT} == before
    for bad, match in ((dict(device="tpu"), "unknown device 'tpu'"),
                       (dict(overrides={**FAST, "dp3.n_action_steps": "100"}), "dp3.n_action_steps .100. must be <=")):
        with pytest.raises(MbabenchError, match=match):
            train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path / "runs", demos=toy_demos,
                      resume=False, overwrite=True, progress=False, **{"overrides": FAST, **bad})
        assert {name: (folder / name).read_bytes() for name in KEPT} == before


def test_a_negative_seed_is_a_one_line_error(tmp_path):
    with pytest.raises(MbabenchError, match="--seed must be between 0 and 4294967295, got -1"):
        train_run("metaworld/drawer-open", "dp3", -1, "smoke", out=tmp_path / "runs", demos=tmp_path, progress=False)


def test_a_corrupt_run_folder_is_a_one_line_error(toy_demos, toy_env, tmp_path):
    from mbabench.checkpoint import load_ema_policy

    folder = train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path / "runs", demos=toy_demos, overrides=FAST,
                       progress=False)
    torch.save({"model": {"nope": torch.zeros(1)}, "ema": {}}, folder / C.RUN_CHECKPOINT)
    with pytest.raises(MbabenchError, match="not a checkpoint of this run's dp3 policy") as e:
        load_ema_policy(folder, torch.device("cpu"))
    assert len(str(e.value).splitlines()) == 1 and len(str(e.value)) < 400
    results.write_json(folder / C.RUN_CONFIG, {})
    with pytest.raises(MbabenchError, match="not a run configuration"):
        load_ema_policy(folder, torch.device("cpu"))
    (folder / C.RUN_RESULT).unlink()  # resuming it: the config cannot be compared
    with pytest.raises(MbabenchError, match="not a run configuration .no profile."):
        train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path / "runs", demos=toy_demos, overrides=FAST,
                  progress=False)


def test_expert_training_checks_its_inputs_before_clearing_a_fresh_start(tmp_path):
    from mbabench.experts import ppo
    from mbabench.experts.settings import resolve_settings
    from mbabench.experts.vrl3 import training as vrl3

    door, laptop = get_task("adroit/door"), get_task("dexart/laptop")
    out = tmp_path / "vrl3"
    out.mkdir()
    (out / vrl3.LOG).write_text("an earlier run's log")
    with pytest.raises(MbabenchError, match="encoder weights not found"):
        vrl3.train(door, out, resolve_settings(door, "smoke", {"vrl3.encoder_weights": tmp_path / "none.pt"}), resume=False,
                   device="cpu")
    assert (out / vrl3.LOG).read_text() == "an earlier run's log"
    with pytest.raises(MbabenchError, match="is a file, not a folder"):
        vrl3.train(door, out / vrl3.LOG, resolve_settings(door, "smoke"), device="cpu")
    out = tmp_path / "ppo"
    out.mkdir()
    (out / ppo.CHECKPOINT).write_text("an earlier checkpoint")
    with pytest.raises(MbabenchError, match="unknown device 'tpu'"):
        ppo.train(laptop, out, resolve_settings(laptop, "smoke"), resume=False, device="tpu")
    assert (out / ppo.CHECKPOINT).read_text() == "an earlier checkpoint"


def test_a_binary_study_file_is_a_one_line_error(tmp_path):
    from mbabench.sweep.study import load_study

    path = tmp_path / "bin.yaml"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(MbabenchError, match="is not text") as e:
        load_study(str(path))
    assert len(str(e.value).splitlines()) == 1
