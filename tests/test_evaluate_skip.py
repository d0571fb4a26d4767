"""Skipping the frames a policy never reads changes nothing but the evaluation's time."""

import numpy as np
import pytest
import torch

from mbabench.evaluate import evaluate
from mbabench.profiles import EvalConfig
from mbabench.tasks import get_task


def _recording_smoke_policy(policy_id):
    """A smoke-size untrained policy that keeps a copy of every observation batch it is given."""
    from mbabench.policies import build_policy
    from mbabench.profiles import resolve_profile

    torch.manual_seed(0)
    policy = build_policy(policy_id, 4, 9, resolve_profile("smoke"))
    lo_hi = lambda d: np.stack([-np.ones(d), np.ones(d)]).astype(np.float32)  # noqa: E731
    policy.fit_normalizer({"action": lo_hi(4), "agent_pos": lo_hi(9), "point_cloud": lo_hi(3), "object_motion": lo_hi(9)})
    policy.eval()
    seen, predict = [], policy.predict_action

    def recording(obs, generator=None):
        seen.append({k: v.clone() for k, v in obs.items()})
        return predict(obs, generator)

    policy.predict_action = recording
    return policy, seen


@pytest.mark.parametrize("policy_id, protocol", [("dp3_mba", "mbabench"), ("dp", "dp3")])
def test_skipping_unread_frames_on_metaworld_changes_no_observation_score_or_motion(policy_id, protocol, monkeypatch):
    pytest.importorskip("metaworld")
    from mbabench.suites import mujoco_camera

    renders = []
    render = mujoco_camera.OffscreenCamera.render
    monkeypatch.setattr(mujoco_camera.OffscreenCamera, "render", lambda self, data: (renders.append(1), render(self, data)))
    spec = get_task("metaworld/drawer-open")
    # 20 steps: two whole chunks of 8 and a cut one of 4; 2 episodes side by side
    config = EvalConfig(episodes=2, max_steps=20, protocol=protocol)
    outcomes, inputs, counts = [], [], []
    built = []
    if protocol == "dp3":  # unseeded resets: give the k-th env of each evaluation the same first placement
        import mbabench.evaluate
        from mbabench.suites import make_env

        def seeded_env(spec, **kw):
            built.append(1)
            return make_env(spec, seed=len(built), **kw)

        monkeypatch.setattr(mbabench.evaluate, "make_env", seeded_env)
    for skip in (False, True):
        built.clear()
        torch.manual_seed(0)  # the dp3 protocol's policy noise comes from torch's global RNG
        policy, seen = _recording_smoke_policy(policy_id)
        renders.clear()
        outcomes.append(evaluate(policy, spec, config, skip_unread_frames=skip))
        inputs.append(seen)
        counts.append(len(renders))
    full, skipped = outcomes
    assert skipped.episodes == full.episodes  # success, return, steps of every episode
    assert [r["steps"] for r in full.episodes] == [20, 20]
    assert len(inputs[0]) == len(inputs[1]) == 3  # one policy call per chunk
    for a, b in zip(*inputs, strict=True):
        assert a.keys() == b.keys()
        for k in a:
            assert torch.equal(a[k], b[k]), k
    for a, b in zip(full.motion, skipped.motion, strict=True):
        for k in a:
            assert np.array_equal(a[k], b[k], equal_nan=True), k
    # per env: reset + every step (20) vs reset + the 2 read steps of each whole chunk (the cut
    # chunk's 4 steps come before the last 2 of its 8, so none of them is rendered)
    assert counts == [2 * 21, 2 * (1 + 2 + 2)]


def test_async_vector_env_evaluates_the_same_episodes_as_sync():
    """`eval.vector=async` (one process per env, frames skipped there too) must score exactly like
    sync; it used to hang forever building its GL contexts in forked children."""
    pytest.importorskip("metaworld")
    import dataclasses

    spec = get_task("metaworld/drawer-open")
    sync = EvalConfig(episodes=2, max_steps=20)
    outcomes, inputs = [], []
    for config in (sync, dataclasses.replace(sync, vector="async")):
        policy, seen = _recording_smoke_policy("dp3")
        outcomes.append(evaluate(policy, spec, config))
        inputs.append(seen)
    assert outcomes[1].episodes == outcomes[0].episodes
    for a, b in zip(*inputs, strict=True):
        for k in a:
            assert torch.equal(a[k], b[k]), k
