"""Rotation conversions: round trips in numpy and torch, and pytorch3d's 6D convention."""

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from mbabench import rotations as R


def _random_quats(n, seed=0):
    q = Rotation.random(n, random_state=seed).as_quat()  # xyzw
    return np.concatenate([q[:, 3:], q[:, :3]], axis=1)  # wxyz


def test_quaternion_matrix_matches_scipy():
    q = _random_quats(64)
    m = R.quaternion_to_matrix(q)
    ref = Rotation.from_quat(np.concatenate([q[:, 1:], q[:, :1]], axis=1)).as_matrix()
    np.testing.assert_allclose(m, ref, atol=1e-10)


def test_round_trips_numpy_and_torch():
    q = _random_quats(128, seed=1)
    q = np.where(q[:, :1] < 0, -q, q)
    for x in (q, torch.from_numpy(q)):
        back = R.rotation_6d_to_quaternion(R.quaternion_to_rotation_6d(x))
        back = back.numpy() if isinstance(back, torch.Tensor) else back
        np.testing.assert_allclose(back, q, atol=1e-6)
        m = R.quaternion_to_matrix(x)
        np.testing.assert_allclose(np.asarray(R.matrix_to_quaternion(m)), q, atol=1e-6)


def test_6d_is_first_two_rows_and_gram_schmidt_repairs_noise():
    m = R.quaternion_to_matrix(_random_quats(8, seed=2))
    d6 = R.matrix_to_rotation_6d(m)
    np.testing.assert_allclose(d6[:, :3], m[:, 0, :])
    np.testing.assert_allclose(d6[:, 3:], m[:, 1, :])
    noisy = d6 * 1.7 + 0.01 * np.random.default_rng(0).normal(size=d6.shape)
    rec = R.rotation_6d_to_matrix(noisy)
    np.testing.assert_allclose(rec @ np.swapaxes(rec, -1, -2), np.broadcast_to(np.eye(3), rec.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(rec), 1.0, atol=1e-9)
    np.testing.assert_allclose(rec, m, atol=0.05)


def test_pose_7_9_round_trip_batched():
    rng = np.random.default_rng(3)
    pose = np.concatenate([rng.normal(size=(4, 5, 3)), _random_quats(20, seed=3).reshape(4, 5, 4)], axis=-1).astype(np.float32)
    pose[..., 3:] = np.where(pose[..., 3:4] < 0, -pose[..., 3:], pose[..., 3:])
    p9 = R.pose7_to_pose9(pose)
    assert p9.shape == (4, 5, 9) and p9.dtype == np.float32
    np.testing.assert_allclose(R.pose9_to_pose7(p9), pose, atol=1e-5)
    t9 = R.pose7_to_pose9(torch.from_numpy(pose))
    np.testing.assert_allclose(t9.numpy(), p9, atol=1e-6)
