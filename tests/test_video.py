"""Rollout videos: the MP4 decodes with the right frames and size, projection conventions, overlays."""

import numpy as np
import pytest

from mbabench.suites.base import VideoFrame
from mbabench.video import EpisodeRecorder, draw_frame, project, write_mp4


def _decode(path):
    import imageio.v3 as iio

    return iio.imread(path, plugin="FFMPEG")


def test_mp4_decodes_with_the_expected_frames_and_size(tmp_path):
    frames = [np.full((64, 64, 3), 10 * k, dtype=np.uint8) for k in range(12)]
    path = write_mp4(frames, tmp_path / "videos" / "a.mp4")
    video = _decode(path)
    assert video.shape == (12, 64, 64, 3)
    assert abs(int(video[5].mean()) - 50) <= 3  # lossy, but the content survives
    assert sorted(p.name for p in (tmp_path / "videos").iterdir()) == ["a.mp4"]  # no temp file left


def test_projection_pinhole_conventions():
    K = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
    uv, front = project(np.array([[0, 0, 1.0], [0.1, 0.2, 1.0], [0, 0, -1.0]]), K, np.eye(4))
    assert np.allclose(uv[:2], [[50, 50], [60, 70]]) and front.tolist() == [True, True, False]


def test_overlay_draws_the_step_success_and_both_paths():
    rgb = np.zeros((128, 128, 3), dtype=np.uint8)
    K = np.array([[64.0, 0, 64], [0, 64.0, 64], [0, 0, 1]])
    rec = EpisodeRecorder(n_obs_steps=2)
    for t in range(5):
        rec.add_frame(VideoFrame(rgb, K, np.eye(4)), [0.02 * t, 0, 1, 1, 0, 0, 0], success=t >= 3)
    pred = np.zeros((4, 9))
    pred[:, 1] = np.linspace(0, 0.3, 4)  # straight down the image
    pred[:, 2] = 1.0
    rec.add_chunk(0, pred)
    frames = rec.render()
    assert len(frames) == 5 and frames[0].shape == (128, 128, 3)
    magenta = (frames[2][..., 0] > 150) & (frames[2][..., 2] > 150) & (frames[2][..., 1] < 120)
    green = (frames[4][..., 1] > 120) & (frames[4][..., 0] < 120)
    assert magenta[70:84, 60:68].any() and green[60:68, 60:74].any()
    assert not np.array_equal(frames[2][:18], frames[4][:18])  # the bar changes with step and success
    plain = draw_frame(rgb, 0, False)
    assert plain[20:].max() == 0  # nothing drawn below the bar without a prediction


@pytest.mark.parametrize("task,module", [("metaworld/drawer-open", "metaworld"), ("adroit/door", "gymnasium_robotics"),
                                         ("dexart/faucet", "mani_skill")])
def test_video_frame_projects_the_point_cloud_onto_its_own_colours(task, module):
    pytest.importorskip(module)
    from mbabench.errors import MbabenchError
    from mbabench.suites import make_env

    try:
        env = make_env(task)
    except MbabenchError as e:  # SAPIEN without a Vulkan device (scripts/install-vulkan.sh); any other error fails
        if "found no Vulkan device" not in str(e):
            raise
        pytest.skip(str(e))
    try:
        obs, _ = env.reset(seed=0)
        frame = env.video_frame(256)
        assert frame.rgb.shape == (256, 256, 3) and frame.rgb.dtype == np.uint8
        xyz, rgb = obs["point_cloud"][:, :3], obs["point_cloud"][:, 3:]
        uv, front = project(xyz, frame.intrinsics, frame.extrinsics)
        assert front.all() and (uv > 0).all() and (uv < 256).all()

        def colour_error(uv):
            px = np.clip(np.floor(uv).astype(int), 0, 255)
            return np.abs(frame.rgb[px[:, 1], px[:, 0]].astype(float) - rgb).mean()

        # each point lands on a pixel of its own colour; the mirrored projection does not
        assert colour_error(uv) < 12 < colour_error(256 - uv)
        again, _ = env.reset(seed=0)
        assert all(np.array_equal(obs[k], again[k]) for k in obs)  # rendering video changed nothing
    finally:
        env.close()
