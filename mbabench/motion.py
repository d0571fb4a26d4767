"""Predicted vs actual object motion: how far MBA's object head was from what the object then did.

MBA's object head predicts, for every chunk, the object's pose at the `horizon` frames of the action
window shifted by the policy's motion lead (`mbabench.demos.dataset`: with `mba.motion_window=future`,
the default, `object_motion[j]` is the pose at the frame `action[j]` leads to, lead 1; with
`observed` the pose at `action[j]`'s observation time, lead 0). A chunk predicted when the newest
observation is env step `t` (0 = the reset observation) covers the times
`t - (n_obs_steps - 1) + lead + j`, j = 0 ... horizon - 1. The evaluator keeps the object's actual
pose at every step of the episode and compares:

* times before 0 take the pose at 0, as the training windows pad the start (and as the evaluator
  repeats the first observation);
* times after the episode's last step have no actual pose and are left out (training pads them with
  the last frame; an evaluation cannot know what the object would have done);
* translation error = Euclidean distance of the positions (metres, the point-cloud frame);
  rotation error = geodesic angle between the rotations (degrees), the predicted 6D rotation turned
  into a rotation matrix by Gram-Schmidt, as `mbabench.rotations` does everywhere.

The whole window counts (the frames at and before `t` included), because that is the quantity the
object head is trained on; the per-step errors are in the motion log for other choices.
"""

from __future__ import annotations

import numpy as np

from mbabench.rotations import pose7_to_pose9, quaternion_to_matrix, rotation_6d_to_matrix


def motion_lead(policy) -> int:
    """Frames between an action and the pose its motion target is (0 or 1; 0 for a policy without MBA)."""
    from mbabench.demos.dataset import MOTION_LEAD

    return MOTION_LEAD.get(getattr(getattr(policy, "config", None), "motion_window", "observed"), 0)


def window_times(step: int, n_obs_steps: int, horizon: int, lead: int = 0) -> np.ndarray:
    """(horizon,) env times of the frames of a chunk predicted at env step `step`."""
    return step - (n_obs_steps - 1) + lead + np.arange(horizon)


def actual_window(track: np.ndarray, step: int, n_obs_steps: int, horizon: int,
                  lead: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The actual poses (horizon, 7) over a chunk's window and which of them are known (horizon,) bool.

    `track` (L, 7) holds the object pose at env times 0 ... L-1 (xyz + wxyz). Unknown rows are NaN.
    """
    times = window_times(step, n_obs_steps, horizon, lead)
    valid = times < len(track)
    out = np.full((horizon, 7), np.nan)
    out[valid] = track[np.clip(times[valid], 0, None)]
    return out, valid


def pose_errors(pred9: np.ndarray, actual7: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame translation error (m) and rotation error (deg): (..., 9) predicted vs (..., 7) actual."""
    pred9, actual7 = np.asarray(pred9, dtype=np.float64), np.asarray(actual7, dtype=np.float64)
    trans = np.linalg.norm(pred9[..., :3] - actual7[..., :3], axis=-1)
    r_pred = rotation_6d_to_matrix(pred9[..., 3:9])
    r_act = quaternion_to_matrix(actual7[..., 3:7])
    # angle of R_pred^T R_act from its trace; clipped against rounding just outside [-1, 1]
    trace = np.einsum("...ji,...ji->...", r_pred, r_act)
    rot = np.degrees(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)))
    return trans, rot


def chunk_record(pred9: np.ndarray, track: np.ndarray, step: int, n_obs_steps: int, lead: int = 0) -> dict:
    """One motion-log row body for a chunk: predicted and actual 9-d motion (flattened, NaN where
    unknown) and the per-frame errors (NaN where unknown)."""
    horizon = len(pred9)
    actual7, valid = actual_window(track, step, n_obs_steps, horizon, lead)
    trans = np.full(horizon, np.nan)
    rot = np.full(horizon, np.nan)
    if valid.any():
        trans[valid], rot[valid] = pose_errors(pred9[valid], actual7[valid])
    actual9 = np.full((horizon, 9), np.nan)
    if valid.any():
        actual9[valid] = pose7_to_pose9(actual7[valid])
    return {"step": int(step), "pred_motion": np.asarray(pred9, dtype=np.float64).reshape(-1).tolist(),
            "actual_motion": actual9.reshape(-1).tolist(), "translation_error": trans.tolist(),
            "rotation_error_deg": rot.tolist()}


def mean_errors(records: list[dict]) -> tuple[float, float]:
    """Mean translation (m) and rotation (deg) error over every known frame of every chunk (NaN if none)."""
    if not records:
        return float("nan"), float("nan")
    trans = np.concatenate([np.asarray(r["translation_error"], dtype=np.float64) for r in records])
    rot = np.concatenate([np.asarray(r["rotation_error_deg"], dtype=np.float64) for r in records])
    if not np.isfinite(trans).any():
        return float("nan"), float("nan")
    return float(np.nanmean(trans)), float(np.nanmean(rot))
