"""The privileged scripted DexArt expert: it solves a task with the env's thresholds, on state only."""

from __future__ import annotations

import numpy as np
import pytest

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.tasks import get_task

pytest.importorskip("sapien")
pytest.importorskip("mani_skill")

from mbabench.experts import dexart_scripted  # noqa: E402
from mbabench.suites.dexart import make_env  # noqa: E402


def _run(task: str, seed: int, steps: int, protocol: str = "mbabench"):
    spec = get_task(f"dexart/{task}")
    env = make_env(spec, seed=seed, render=False, protocol=protocol)
    expert = dexart_scripted.load_expert(spec)
    obs, _ = env.reset(seed=seed)
    expert.reset()
    infos = []
    for _ in range(steps):
        action = expert.act(obs)
        assert action.shape == (22,) and action.dtype == np.float32 and np.all(np.abs(action) <= 1)
        obs, _, terminated, truncated, info = env.step(action)
        infos.append(info)
        if terminated or truncated:
            break
    env.close()
    return infos, terminated


@pytest.mark.numerics
def test_scripted_expert_opens_a_toilet_lid_with_the_upstream_threshold():
    infos, terminated = _run("toilet", seed=2, steps=160)
    assert infos[-1]["success"] and terminated, f"best progress {max(i['progress'] for i in infos):.3f}"
    assert infos[-1]["progress"] > 0.95 and infos[-1]["stage"] == 3


@pytest.mark.numerics
def test_scripted_expert_lifts_a_bucket_by_its_handle_with_the_upstream_thresholds():
    infos, _ = _run("bucket", seed=0, steps=100)
    best = max(infos, key=lambda i: min(i["progress"] / 0.7, i["lift"] / 0.25))
    assert any(i["success"] for i in infos), f"best progress {best['progress']:.3f}, lift {best['lift']:.3f}"
    lifted = [i for i in infos if i["success"]]
    assert all(i["progress"] > 0.7 and i["lift"] > 0.25 for i in lifted)


def test_a_hand_that_does_nothing_does_not_succeed():
    """The same 160 steps with zero palm velocity and open fingers: the lid stays shut (the test above
    is not passing because of the env alone)."""
    spec = get_task("dexart/toilet")
    env = make_env(spec, seed=0, render=False)
    env.reset(seed=0)
    action = np.concatenate([np.zeros(6), -np.ones(16)]).astype(np.float32)
    assert not any(env.step(action)[4]["success"] for _ in range(160))
    env.close()


def test_finger_action_inverts_the_envs_linear_map():
    from mbabench.suites.dexart import robot as R

    q = dexart_scripted.CURL
    np.testing.assert_allclose(R.recover(dexart_scripted.finger_action(q), dexart_scripted.FINGER_LO,
                                         dexart_scripted.FINGER_HI), q, atol=1e-12)


def test_palm_rotation_from_the_state_matches_the_simulator():
    spec = get_task("dexart/laptop")
    env = make_env(spec, seed=3, render=False)
    obs, _ = env.reset(seed=3)
    action = np.zeros(22, dtype=np.float32)
    action[3:6] = (0.6, -0.4, 0.8)  # spin the palm about a skew axis
    for _ in range(10):
        obs, *_ = env.step(action)
    state = dexart_scripted.State.parse(obs[C.FULL_STATE], spec.agent_pos_dim, np.asarray(env.setting.robot_base))
    np.testing.assert_allclose(state.palm_rot, env.palm_rot, atol=1e-4)
    np.testing.assert_allclose(state.palm + env.setting.robot_base, env.palm_pos, atol=1e-5)
    env.close()


def test_original_assets_and_checkpoints_are_refused(monkeypatch, tmp_path):
    spec = get_task("dexart/laptop")
    with pytest.raises(MbabenchError, match="no checkpoint"):
        dexart_scripted.load_expert(spec, tmp_path)
    monkeypatch.setenv("MBABENCH_DEXART_ASSETS", str(tmp_path))
    with pytest.raises(MbabenchError, match="procedural objects only"):
        dexart_scripted.load_expert(spec)
