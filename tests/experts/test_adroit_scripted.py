"""Adroit scripted experts succeed on a fixed seed; their state comes from obs["sim_state"]."""

from pathlib import Path

import numpy as np
import pytest

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.expert_eval import evaluate_expert
from mbabench.suites import make_env
from mbabench.suites.adroit import set_sim_state
from mbabench.tasks import get_task


@pytest.mark.parametrize("task", ["adroit/door", "adroit/hammer"])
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


def test_scripted_expert_refuses_a_checkpoint():
    from mbabench.experts.adroit_scripted import load_expert

    with pytest.raises(MbabenchError, match="takes no checkpoint"):
        load_expert(get_task("adroit/hammer"), Path("some/checkpoint.pt"))


def test_hammer_expert_drives_the_nail_in_on_every_board_height():
    """The board's height is the hammer task's only randomness: the lowest and highest boards both succeed."""
    spec = get_task("adroit/hammer")
    env = make_env(spec, render=False)
    from mbabench.experts import resolve_expert

    _, expert = resolve_expert(spec, "adroit_scripted")
    init = env.get_env_state()
    for z in (0.1, 0.25):  # the ends of the reset's U(0.1, 0.25)
        board = init["board_pos"].copy()
        board[2] = z
        state = {"qpos": init["qpos"], "qvel": init["qvel"], "board_pos": board}
        obs, _ = env.reset(seed=0, options={"initial_state_dict": state})
        assert env.get_env_state()["board_pos"][2] == z
        expert.reset()
        for _ in range(spec.episode_length):
            obs, _, _, _, info = env.step(expert.act(obs))
        assert info["success"], z
    env.close()


# Attempt 13 of seed 0 (eval-expert episode 13): first aligned at step 6, aligned at the end, passes DP3's filter.
PEN_SUCCESS_ATTEMPT = 13


def _episode(task: str, seed: int) -> dict:
    """One adroit_scripted episode from reset seed `seed`; its last info and the goal sub-steps."""
    from mbabench.experts import resolve_expert
    from mbabench.suites.adroit import goal_substeps

    spec = get_task(task)
    _, expert = resolve_expert(spec, "adroit_scripted")
    env = make_env(spec, render=False)
    obs, _ = env.reset(seed=seed)
    expert.reset()
    infos = []
    for _ in range(spec.episode_length):
        obs, _, terminated, truncated, info = env.step(expert.act(obs))
        infos.append(info)
        if terminated or truncated:
            break
    env.close()
    return {"success": infos[-1]["success"], "substeps": goal_substeps(infos), "steps": len(infos)}


def test_pen_mpc_succeeds_on_a_fixed_seed():
    """Pen's MPC succeeds on a known seed (about 20 s on a shared core); its rate is measured with eval-expert."""
    from mbabench.demos.generate import episode_seed

    ep = _episode("adroit/pen", episode_seed(0, "adroit/pen", PEN_SUCCESS_ATTEMPT))
    assert ep["success"] and ep["substeps"] >= 10, ep
