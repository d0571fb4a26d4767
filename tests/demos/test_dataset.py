"""Training windows against DP3's numbers, the held-out split, MBA's motion alignment, action clipping."""

import numpy as np
import pytest

from mbabench import constants as C
from mbabench.demos.dataset import DemoDataset, clip_actions, downsample_mask, val_episode_mask, window_indices
from mbabench.demos.store import write_store


def _store(path, n_episodes=10, length=200, action_scale=1.0):
    """Episodes whose every key encodes (episode, frame): pose x = frame, pose y = episode, action[0] = frame."""
    eps = []
    for e in range(n_episodes):
        f = np.arange(length, dtype=np.float32)
        pose = np.zeros((length, 7), np.float32)
        pose[:, 0], pose[:, 1], pose[:, 3] = f, e, 1.0  # identity rotation (wxyz)
        action = np.zeros((length, 4), np.float32)
        action[:, 0], action[:, 1] = f, e
        action[:, 2] = action_scale * np.linspace(-1, 1, length)
        eps.append({"point_cloud": np.zeros((length, 4, 6), np.float32), "state": np.zeros((length, 9), np.float32),
                    "action": action, "object_pose": pose})
    return write_store(path, eps, {})


def test_window_and_split_counts_match_dp3(tmp_path):
    path = _store(tmp_path / "s.zarr")
    train = DemoDataset(path, with_object_motion=True)
    val = train.split_view("val")
    # 10 demos: DP3 holds one out (seed 42) and trains on 9 x (200 - 7) = 1737 windows (docs/protocol.md#data-layout-and-training-windows).
    assert len(train.episodes) == 9 and len(train) == 9 * 193 == 1737
    # DP3's get_val_mask draws the held-out episodes with np.random.default_rng(42).choice: episode 0 of 10,
    # episodes 8 and 77 of 100 (pinned here, so a change of seed or rule fails instead of moving both sides)
    assert val.episodes.tolist() == [0] and len(val) == 193
    assert set(train.episodes) | set(val.episodes) == set(range(10)) and not set(train.episodes) & set(val.episodes)
    # 100 demos: 2 held out, 98 left, DexArt's max_train_episodes=90 keeps 90.
    mask = val_episode_mask(100)
    assert np.flatnonzero(mask).tolist() == [8, 77] and downsample_mask(~mask, 90).sum() == 90 and not (downsample_mask(~mask, 90) & mask).any()
    # First and last window of an episode: DP3 pads one frame before and seven after.
    w = window_indices(np.array([200]), np.array([0]), 16, 1, 7)
    assert w.shape == (193, 16) and w[0].tolist() == [0] + list(range(15)) and w[-1].tolist() == list(range(191, 200)) + [199] * 7


def test_motion_targets_are_the_poses_at_the_frames_the_actions_lead_to(tmp_path):
    path = _store(tmp_path / "s.zarr", n_episodes=3, length=40)
    ds = DemoDataset(path, split="all", with_object_motion=True)
    for i in range(len(ds)):
        item = ds[i]
        act_frame = item[C.ACTION][:, 0].numpy()
        motion_x = item[C.OBJECT_MOTION][:, 0].numpy()
        # action[k] is taken at frame f and leads to f+1; the last pose repeats past the episode's end
        # (the released MBA code: poses at cur+1 ... cur+T, padded with the last frame).
        expected = np.minimum(np.arange(16) + (i % 33), 39)  # window i % 33 of its episode starts at frame i % 33 - 1
        assert motion_x.tolist() == expected.tolist(), i
        assert np.all(item[C.OBJECT_MOTION][:, 1].numpy() == item[C.ACTION][:, 1].numpy())  # same episode
        assert np.all(motion_x[act_frame < 39] == act_frame[act_frame < 39] + 1) or i % 33 == 0
    old = DemoDataset(path, split="all", with_object_motion=True, motion_lead=0)  # mba.motion_window=observed
    for i in (0, 5, 32):
        assert old[i][C.OBJECT_MOTION][:, 0].tolist() == old[i][C.ACTION][:, 0].tolist()


def test_first_window_motion_starts_at_frame_0(tmp_path):
    ds = DemoDataset(_store(tmp_path / "s.zarr", n_episodes=2, length=30), split="all", with_object_motion=True)
    item = ds[0]
    assert item[C.ACTION][:3, 0].tolist() == [0, 0, 1]  # the padded frame -1, then frames 0, 1
    assert item[C.OBJECT_MOTION][:3, 0].tolist() == [0, 1, 2]  # the poses those actions lead to


def test_actions_are_clipped_to_the_action_space_only_when_asked(tmp_path):
    a = np.array([[-2.2, 0.5, 10.0, -1.0]], np.float32)
    assert clip_actions(a, (-1.0, 1.0)).tolist() == [[-1.0, 0.5, 1.0, -1.0]]
    assert clip_actions(a, None) is a
    path = _store(tmp_path / "s.zarr", n_episodes=2, length=30, action_scale=5.0)
    raw = DemoDataset(path, split="all")
    clipped = DemoDataset(path, split="all", action_bounds=C.ACTION_BOUNDS)
    assert raw.fit_arrays()[C.ACTION][:, 2].max() == pytest.approx(5.0)
    assert clipped.fit_arrays()[C.ACTION][:, 2].max() == 1.0 and clipped.fit_arrays()[C.ACTION][:, 2].min() == -1.0
    assert float(clipped[20][C.ACTION][:, 2].abs().max()) <= 1.0


def test_a_one_episode_store_trains_but_has_no_validation_episode_and_says_so(tmp_path):
    from mbabench.errors import MbabenchError

    train = DemoDataset(_store(tmp_path / "one.zarr", n_episodes=1, length=30))
    assert len(train) > 0
    with pytest.raises(MbabenchError, match=r"its 1 episode\(s\) leave none for the val split .*generate at least 2"):
        train.split_view("val")
