"""Adroit scripted experts succeed on a fixed seed; their state comes from obs["sim_state"]."""

import numpy as np
import pytest

from mbabench import constants as C
from mbabench.errors import MbabenchError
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


def test_hammer_has_no_scripted_expert_yet():
    from mbabench.experts import resolve_expert

    with pytest.raises(MbabenchError, match="no scripted Adroit expert for hammer"):
        resolve_expert(get_task("adroit/hammer"), "adroit_scripted")
