"""Predicted vs actual object motion on hand-made trajectories with known errors."""

import numpy as np
import pytest

from mbabench.motion import actual_window, chunk_record, mean_errors, pose_errors, window_times
from mbabench.rotations import matrix_to_quaternion, pose7_to_pose9


def _rot_z(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def _track(n=30):
    """The object slides 1 cm per step along x with the identity rotation."""
    return np.array([[0.01 * t, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0] for t in range(n)])


def test_window_times_follow_the_training_alignment():
    # a chunk predicted at step 4 with 2 observation frames covers times 3 ... 18
    assert window_times(4, 2, 16).tolist() == list(range(3, 19))
    actual, valid = actual_window(_track(), 0, 2, 16)
    assert valid.all() and actual[0, 0] == 0.0 and actual[1, 0] == 0.0 and actual[2, 0] == pytest.approx(0.01)
    _, valid = actual_window(_track(30), 20, 2, 16)  # times 19 ... 34, the episode has 0 ... 29
    assert valid.sum() == 11 and not valid[11:].any()


def test_known_offset_and_rotation_give_known_errors():
    track = _track()
    # predicted = actual shifted by 2 cm in z and turned 90° about z: every known frame is off by 0.02 m and 90°
    actual, valid = actual_window(track, 4, 2, 16)
    pred = pose7_to_pose9(actual)
    pred[:, 2] += 0.02
    pred[:, 3:9] = _rot_z(90)[:2].reshape(6)
    rec = chunk_record(pred, track, 4, 2)
    assert np.allclose(rec["translation_error"], 0.02) and np.allclose(rec["rotation_error_deg"], 90.0)
    # a chunk near the end: only its 11 known frames count, the rest are NaN
    actual, _ = actual_window(track, 20, 2, 16)
    late = pose7_to_pose9(np.nan_to_num(actual, nan=0.0))
    late[:, 3:9] = np.eye(3)[:2].reshape(6)
    late[:, 1] += 0.05
    rec2 = chunk_record(late, track, 20, 2)
    assert np.isnan(rec2["translation_error"][11:]).all() and np.allclose(rec2["translation_error"][:11], 0.05)
    assert len(rec2["pred_motion"]) == len(rec2["actual_motion"]) == 16 * 9
    # pooled over the 16 + 11 known frames
    trans, rot = mean_errors([rec, rec2])
    assert trans == pytest.approx((16 * 0.02 + 11 * 0.05) / 27)
    assert rot == pytest.approx(16 * 90.0 / 27)


def test_rotation_error_is_the_geodesic_angle_about_any_axis():
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    a = np.radians(30.0)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K  # Rodrigues
    base = _rot_z(40)
    actual = np.concatenate([[0.1, 0.2, 0.3], matrix_to_quaternion(base)])
    pred = np.concatenate([[0.1, 0.2, 0.3], (R @ base)[:2].reshape(6)])
    trans, rot = pose_errors(pred, actual)
    assert trans == pytest.approx(0.0) and rot == pytest.approx(30.0, abs=1e-6)
    # a network's non-orthonormal 6D output is Gram-Schmidt'ed: scaling the rows changes nothing
    pred[3:] *= 3.0
    assert pose_errors(pred, actual)[1] == pytest.approx(30.0, abs=1e-6)


def test_no_chunks_means_no_error():
    assert all(np.isnan(mean_errors([])))


def test_the_compared_window_follows_the_policys_motion_lead():
    from mbabench.motion import motion_lead
    from mbabench.policies.mba import MBAConfig

    assert window_times(4, 2, 16, lead=1).tolist() == list(range(4, 20))  # mba.motion_window=future
    actual, valid = actual_window(_track(), 0, 2, 16, lead=1)
    assert valid.all() and actual[0].tolist() == _track()[0].tolist() and actual[1].tolist() == _track()[1].tolist()

    class Policy:
        config = MBAConfig()

    assert motion_lead(Policy()) == 1 and motion_lead(object()) == 0
    Policy.config = MBAConfig(motion_window="observed")
    assert motion_lead(Policy()) == 0
