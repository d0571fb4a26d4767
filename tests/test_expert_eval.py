"""mbabench eval-expert: deterministic scores on demo generation's seeds, a known score, one-line errors."""

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from mbabench.cli import app
from mbabench.errors import MbabenchError
from mbabench.expert_eval import evaluate_expert
from mbabench.experts import resolve_expert
from mbabench.tasks import get_task


@pytest.mark.numerics
def test_eval_expert_is_deterministic_and_writes_one_row_per_episode(tmp_path):
    runner = CliRunner()
    args = ["eval-expert", "--task", "adroit/door", "--expert", "adroit_scripted", "--episodes", "2", "--seed", "5"]
    first = runner.invoke(app, args + ["--out", str(tmp_path / "a.parquet")], catch_exceptions=False)
    second = runner.invoke(app, args + ["--out", str(tmp_path / "b.parquet")], catch_exceptions=False)
    assert first.exit_code == 0 and second.exit_code == 0, first.output
    a, b = pd.read_parquet(tmp_path / "a.parquet"), pd.read_parquet(tmp_path / "b.parquet")
    assert len(a) == 2 and list(a["episode"]) == [0, 1]
    pd.testing.assert_frame_equal(a.drop(columns="wall_s"), b.drop(columns="wall_s"))
    assert "success 100% (2/2, seed 5)" in first.output


def test_eval_expert_of_a_do_nothing_expert_scores_zero(monkeypatch):
    class Idle:
        needs_render = False

        def reset(self):
            pass

        def act(self, obs):
            return np.zeros(28, np.float32)

    monkeypatch.setattr("mbabench.experts.resolve_expert", lambda spec, expert=None: ("idle", Idle()))
    res = evaluate_expert(get_task("adroit/door"), episodes=2, seed=0)
    assert res.success_rate == 0.0 and res.expert == "idle"
    assert all(e["first_success_step"] == -1 and e["steps"] == 100 for e in res.episodes)


@pytest.mark.parametrize("expert, message", [("nonsense", "unknown expert 'nonsense'"),
                                             ("ppo", "the ppo expert is for dexart tasks, not adroit ones"),
                                             ("scripted", "for metaworld tasks")])
def test_bad_expert_is_a_one_line_error(expert, message):
    with pytest.raises(MbabenchError, match=message):
        resolve_expert(get_task("adroit/door"), expert)


def test_bad_expert_through_the_cli_exits_non_zero():
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "mbabench", "eval-expert", "--task", "adroit/door", "--expert", "ppo"],
                          capture_output=True, text=True)
    assert proc.returncode != 0
    assert "for dexart tasks" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_negative_seed_is_a_one_line_error_before_anything_is_built():
    runner = CliRunner()
    for args in (["eval-expert", "--task", "dexart/laptop", "--expert", "dexart_scripted", "--seed", "-1"],
                 ["generate-demos", "--tasks", "adroit/door", "--seed", "-1", "--out", "unused"]):
        res = runner.invoke(app, args)
        assert isinstance(res.exception, MbabenchError) and str(res.exception) == "--seed must be between 0 and 2147483647, got -1"


def test_dp3_rule_scores_a_last_step_success_half_on_adroit(monkeypatch):
    """An episode whose flag turns on at its very last step: success under our end-of-episode rule,
    0.5 under DP3's Adroit rule (the mean of the last two flags)."""
    spec = get_task("adroit/door")

    class LastStepEnv:
        def reset(self, seed=None):
            self.t = 0
            return {}, {}

        def step(self, action):
            self.t += 1
            return {}, 0.0, False, False, {"success": self.t == spec.episode_length}

        def close(self):
            pass

    class Idle:
        def reset(self):
            pass

        def act(self, obs):
            return np.zeros(28, np.float32)

    monkeypatch.setattr("mbabench.experts.resolve_expert", lambda spec, expert=None: ("idle", Idle()))
    monkeypatch.setattr("mbabench.suites.make_env", lambda spec, render=True: LastStepEnv())
    res = evaluate_expert(spec, episodes=2, seed=0)
    assert [e["success"] for e in res.episodes] == [1.0, 1.0]
    assert [e["success_dp3"] for e in res.episodes] == [0.5, 0.5]
    assert evaluate_expert(get_task("metaworld/reach"), episodes=1, seed=0).episodes[0]["success_dp3"] == 1.0  # any step
