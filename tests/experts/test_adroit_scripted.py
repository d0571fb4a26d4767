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


@pytest.mark.numerics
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


@pytest.mark.numerics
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


# The pen's MPC closes the loop through MPPI weights exp(-cost / 0.02): a last-bit difference in a BLAS
# or SIMD kernel (another CPU, OPENBLAS_CORETYPE) picks other samples a few steps later, and whether a
# given episode ends aligned is chaotic (attempt 13 of seed 0 succeeds on AVX-512 kernels and fails
# on Haswell's). Its success rate is measured with eval-expert (README); these tests hold what does
# not depend on the kernels: the cost ranks states, the actions are a function of the state, and the
# first steps turn the pen toward the target (the same to 3 decimals under every kernel tried).
PEN_TURNING_ATTEMPTS = (1, 2, 13)  # of seed 0: the pen starts misaligned (cos -0.65, -0.67) or half-aligned (0.83)


def _pen():
    from mbabench.experts import resolve_expert

    spec = get_task("adroit/pen")
    _, expert = resolve_expert(spec, "adroit_scripted")
    return spec, expert, make_env(spec, render=False)


def _alignment(expert) -> tuple[float, float]:
    """cos(pen axis, target axis) and the pen's height, in the expert's synced copy of the env."""
    sim, d = expert.sim, expert.d
    pen = d.site_xpos[sim.obj_t_site_id] - d.site_xpos[sim.obj_b_site_id]
    tar = d.site_xpos[sim.tar_t_site_id] - d.site_xpos[sim.tar_b_site_id]
    return float(pen @ tar / (np.linalg.norm(pen) * np.linalg.norm(tar))), float(d.xpos[sim.obj_body_id][2])


def test_pen_mpc_cost_prefers_an_aligned_pen_in_the_hand_to_a_turned_or_dropped_one():
    import mujoco

    from mbabench.demos.generate import episode_seed

    spec, expert, env = _pen()
    obs, _ = env.reset(seed=episode_seed(0, "adroit/pen", 0))
    expert.reset()
    expert._sync(obs)
    m, d = expert.m, expert.d
    state = np.empty(mujoco.mj_stateSize(m, expert.state_spec))
    mujoco.mj_getState(m, d, state, expert.state_spec)
    qpos = slice(1, 1 + m.nq)  # FULLPHYSICS: time, qpos, qvel, ...
    dropped, turned = state.copy(), state.copy()
    dropped[qpos][m.jnt_qposadr[m.joint("OBJTz").id]] -= 0.2
    turned[qpos][m.jnt_qposadr[m.joint("OBJRx").id]] += 1.5
    aligned, low, off = expert._costs(np.stack([state, dropped, turned]))
    cos, _ = _alignment(expert)
    assert aligned + 0.3 < min(low, off), (aligned, low, off, cos)  # measured 0.38 vs 1.18 and 0.86
    env.close()


def test_pen_mpc_actions_are_a_function_of_the_state():
    """Two experts given the same observation act alike, bit for bit, in one process."""
    from mbabench.demos.generate import episode_seed
    from mbabench.experts import resolve_expert

    spec, expert, env = _pen()
    obs, _ = env.reset(seed=episode_seed(0, "adroit/pen", 1))
    other = resolve_expert(spec, "adroit_scripted")[1]
    expert.reset()
    other.reset()
    np.testing.assert_array_equal(expert.act(obs), other.act(obs))
    env.close()


@pytest.mark.numerics
def test_pen_mpc_turns_the_pen_toward_the_target_and_keeps_it_in_hand():
    """Over its first 10 steps the MPC turns a misaligned pen by a wide margin (measured: +0.4 to +1.0 in
    cos on these attempts, an aligned one to >= 0.99) without dropping it."""
    from mbabench.demos.generate import episode_seed

    spec, expert, env = _pen()
    for attempt in PEN_TURNING_ATTEMPTS:
        obs, _ = env.reset(seed=episode_seed(0, "adroit/pen", attempt))
        expert.reset()
        expert._sync(obs)
        start, _ = _alignment(expert)
        for _ in range(10):
            obs, *_ = env.step(expert.act(obs))
        expert._sync(obs)
        cos, z = _alignment(expert)
        assert (cos - start > 0.25 or cos > 0.95) and z > expert.Z_MIN, (attempt, start, cos, z)
    env.close()
