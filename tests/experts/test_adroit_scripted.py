"""Adroit scripted experts succeed on a fixed seed; eval-expert scores deterministically; bad input is one line."""

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from mbabench import constants as C
from mbabench.cli import app
from mbabench.errors import MbabenchError
from mbabench.experts import resolve_expert
from mbabench.expert_eval import evaluate_expert
from mbabench.suites import make_env
from mbabench.suites.adroit import set_sim_state
from mbabench.tasks import get_task


@pytest.mark.parametrize("task", ["adroit/door"])
def test_scripted_expert_succeeds_on_a_fixed_seed(task):
    res = evaluate_expert(get_task(task), "adroit_scripted", episodes=1, seed=0)
    (ep,) = res.episodes
    assert ep["success"] == 1.0 and ep["passes_filter"], ep


def test_sim_state_round_trips_into_a_copy_of_the_env():
    spec = get_task("adroit/door")
    env = make_env(spec, render=False)
    obs, _ = env.reset(seed=3)
    for _ in range(5):
        obs, *_ = env.step(np.zeros(spec.action_dim, np.float32))
    copy = make_env(spec, render=False)
    copy.reset(seed=99)  # another door position
    set_sim_state(copy.sim, spec.name, obs[C.SIM_STATE])
    np.testing.assert_allclose(copy.sim_state(), obs[C.SIM_STATE])
    import mujoco

    mujoco.mj_kinematics(env.model, env.data)  # after mj_step the positions are one sub-step stale
    np.testing.assert_allclose(copy.data.site_xpos, env.data.site_xpos, atol=1e-9)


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
                                             ("ppo", "the ppo expert is a dexart expert, not a adroit one"),
                                             ("scripted", "metaworld expert")])
def test_bad_expert_is_a_one_line_error(expert, message):
    with pytest.raises(MbabenchError, match=message):
        resolve_expert(get_task("adroit/door"), expert)


def test_bad_expert_through_the_cli_exits_non_zero():
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "mbabench", "eval-expert", "--task", "adroit/door", "--expert", "ppo"],
                          capture_output=True, text=True)
    assert proc.returncode != 0
    assert "dexart expert" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
