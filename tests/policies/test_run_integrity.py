"""Run-folder integrity: refused runs leave nothing, a kill before the first checkpoint duplicates no
log row, the EMA weights are the ones evaluated, `eval` takes `--set eval.*` and refuses 0 episodes."""

import subprocess
import sys

import pytest
import torch

import mbabench.evaluate
from mbabench import constants as C
from mbabench import results
from mbabench.checkpoint import load_ema_policy
from mbabench.errors import MbabenchError
from mbabench.evaluate import EvalOutcome, evaluate, evaluate_run
from mbabench.io import torch_load
from mbabench.profiles import EvalConfig
from mbabench.tasks import get_task
from mbabench.train import train_run

FAST = {"training.num_epochs": "2", "eval.rollout_every": "1", "eval.episodes": "1", "eval.max_steps": "8"}
TASK = "metaworld/drawer-open"


def _folder(out, policy="dp3", seed=0):
    return results.run_dir(out, TASK, policy, "smoke", seed)


def test_a_run_refused_before_its_first_epoch_leaves_nothing_behind(toy_demos, toy_env, tmp_path):
    with pytest.raises(MbabenchError, match="training.num_epochs must be an integer >= 1, got 0"):
        train_run(TASK, "dp3", 0, "smoke", out=tmp_path / "runs", demos=toy_demos,
                  overrides={**FAST, "training.num_epochs": "0"}, progress=False)
    assert not (_folder(tmp_path / "runs") / C.RUN_CONFIG).exists()
    # A config.json left by a run that died before checkpointing does not block the next plain train.
    folder = _folder(tmp_path / "runs")
    folder.mkdir(parents=True, exist_ok=True)
    (folder / C.RUN_CONFIG).write_text('{"task": "%s", "policy": "dp3", "seed": 0, "profile": {"name": "smoke"}}' % TASK)
    assert results.is_done(train_run(TASK, "dp3", 0, "smoke", out=tmp_path / "runs", demos=toy_demos, overrides=FAST,
                                      progress=False))


def test_killed_during_the_epoch_0_evaluation_resumes_without_a_duplicate_row(toy_demos, toy_env, tmp_path, monkeypatch):
    real = mbabench.evaluate.evaluate

    def killed(*a, **kw):
        raise KeyboardInterrupt  # the moment: train_log.parquet has epoch 0, checkpoint.pt does not exist yet

    monkeypatch.setattr(mbabench.evaluate, "evaluate", killed)
    with pytest.raises(KeyboardInterrupt):
        train_run(TASK, "dp3", 0, "smoke", out=tmp_path, demos=toy_demos, overrides=FAST, progress=False)
    folder = _folder(tmp_path)
    assert results.read_table(folder, C.RUN_TRAIN_LOG)["epoch"].tolist() == [0]
    assert not (folder / C.RUN_CHECKPOINT).exists()
    monkeypatch.setattr(mbabench.evaluate, "evaluate", real)
    train_run(TASK, "dp3", 0, "smoke", out=tmp_path, demos=toy_demos, overrides=FAST, progress=False)
    assert results.read_table(folder, C.RUN_TRAIN_LOG)["epoch"].tolist() == [0, 1]
    assert results.read_table(folder, C.RUN_EVALS)["epoch"].tolist() == [0, 1]


def test_the_ema_weights_are_the_ones_evaluated(toy_demos, toy_env, tmp_path, monkeypatch):
    seen = []
    real = mbabench.evaluate.evaluate

    def spy(policy, *a, **kw):
        seen.append([p.detach().clone() for p in policy.parameters()])
        return real(policy, *a, **kw)

    monkeypatch.setattr(mbabench.evaluate, "evaluate", spy)
    folder = train_run(TASK, "dp3_mba", 0, "smoke", out=tmp_path, demos=toy_demos, overrides=FAST, progress=False)
    ckpt = torch_load(folder / C.RUN_CHECKPOINT)
    ema = ckpt["ema"]["shadow_params"]
    model = [v for k, v in ckpt["model"].items() if not k.endswith(("_scale", "_offset", "fitted"))]
    assert len(seen) == 2 and len(seen[-1]) == len(ema)
    assert all(torch.equal(a, b) for a, b in zip(seen[-1], ema))  # the last evaluation saw the EMA ...
    assert not all(torch.equal(a, b) for a, b in zip(seen[-1], model))  # ... not the raw weights
    loaded, *_ = load_ema_policy(folder, torch.device("cpu"))  # and `mbabench eval` loads the same
    assert all(torch.equal(a, b) for a, b in zip(loaded.parameters(), seen[-1]))


def test_eval_takes_set_eval_fields_and_refuses_zero_episodes(toy_demos, toy_env, tmp_path):
    folder = train_run(TASK, "dp3", 0, "smoke", out=tmp_path, demos=toy_demos, overrides=FAST, progress=False)
    assert evaluate_run(folder, device="cpu", overrides={"eval.protocol": "dp3"}).protocol == "dp3"
    assert len(evaluate_run(folder, device="cpu", overrides={"eval.episodes": "3"}).episodes) == 3
    for n in (0, -1):
        with pytest.raises(MbabenchError, match=f"episodes must be >= 1, got {n}"):
            evaluate_run(folder, episodes=n, device="cpu")
    with pytest.raises(MbabenchError, match=r"only \(eval\.\*\), not training.lr"):
        evaluate_run(folder, device="cpu", overrides={"training.lr": "1"})


def test_evaluate_refuses_zero_episodes_instead_of_running_the_default(toy_env):
    class Never:
        obs_keys, n_obs_steps, n_action_steps = ("agent_pos",), 2, 8

    with pytest.raises(MbabenchError, match="episodes must be >= 1, got 0"):
        evaluate(Never(), get_task(TASK), EvalConfig(episodes=5), episodes=0)


def test_cli_eval_set_protocol_and_zero_episodes(toy_demos, toy_env, tmp_path):
    folder = train_run(TASK, "dp3", 0, "smoke", out=tmp_path, demos=toy_demos, overrides=FAST, progress=False)
    r = subprocess.run([sys.executable, "-m", "mbabench", "eval", "--run", str(folder), "--episodes", "0"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == ["error: episodes must be >= 1, got 0"]
    r = subprocess.run([sys.executable, "-m", "mbabench", "eval", "--run", str(folder), "--set", "eval.protocol=nope"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "eval.protocol must be one of mbabench, dp3" in r.stderr
