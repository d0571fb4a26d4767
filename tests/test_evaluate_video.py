"""What an evaluation shows besides its score: videos and predicted object motion, which change nothing."""

import numpy as np
import pytest
import torch

from mbabench.evaluate import evaluate
from mbabench.profiles import EvalConfig
from mbabench.tasks import get_task


def _smoke(policy_id):
    from mbabench.policies import build_policy
    from mbabench.profiles import resolve_profile

    torch.manual_seed(0)
    policy = build_policy(policy_id, 4, 9, resolve_profile("smoke"))
    lo_hi = lambda d: np.stack([-np.ones(d), np.ones(d)]).astype(np.float32)  # noqa: E731
    policy.fit_normalizer({"action": lo_hi(4), "agent_pos": lo_hi(9), "point_cloud": lo_hi(3), "object_motion": lo_hi(9)})
    return policy.eval()


def _frames(path):
    import imageio.v3 as iio

    return iio.imread(path, plugin="FFMPEG")


def test_video_and_motion_on_the_toy_env(toy_env, tmp_path):
    spec = get_task("metaworld/drawer-open")
    config = EvalConfig(episodes=3, max_steps=16, video_size=64)
    plain = evaluate(_smoke("dp3_mba"), spec, config)
    filmed = evaluate(_smoke("dp3_mba"), spec, config, video_episodes=2, video_dir=tmp_path, video_prefix="x_")
    assert filmed.episodes == plain.episodes and filmed.motion_translation_error == plain.motion_translation_error
    assert [p.name for p in filmed.videos] == ["x_episode00.mp4", "x_episode01.mp4"]
    assert _frames(filmed.videos[0]).shape == (17, 64, 64, 3)  # the reset frame + 16 steps
    # 16 steps = 2 chunks per episode, each with the 16 x 9 predicted and actual motion
    assert [(r["episode"], r["chunk"], r["step"]) for r in plain.motion] == [(e, c, 8 * c) for e in range(3) for c in range(2)]
    assert len(plain.motion[0]["pred_motion"]) == 16 * 9
    assert np.isfinite(plain.motion_translation_error) and np.isfinite(plain.motion_rotation_error_deg)
    base = evaluate(_smoke("dp3"), spec, config)
    assert base.motion == [] and np.isnan(base.motion_translation_error)  # no object head, no motion


def test_rendering_video_does_not_change_what_metaworld_policies_see_or_score(tmp_path):
    pytest.importorskip("metaworld")
    spec = get_task("metaworld/drawer-open")
    config = EvalConfig(episodes=2, max_steps=16)
    plain = evaluate(_smoke("dp3_mba"), spec, config)
    filmed = evaluate(_smoke("dp3_mba"), spec, config, video_episodes=2, video_dir=tmp_path)
    assert filmed.episodes == plain.episodes
    for a, b in zip(filmed.motion, plain.motion, strict=True):  # predictions follow the observations: identical
        for k in a:
            assert np.array_equal(a[k], b[k], equal_nan=True), k
    video = _frames(filmed.videos[1])
    assert video.shape == (17, 256, 256, 3) and video.std() > 10  # a rendered scene, not a blank frame
