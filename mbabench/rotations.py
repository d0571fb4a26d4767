"""Rotation conversions for MBA's 9-d object poses (translation + 6D rotation).

The 6D rotation is the first two *rows* of the rotation matrix, as pytorch3d's
`matrix_to_rotation_6d` and the official MBA code define it; the inverse is Gram-Schmidt.
Quaternions are (w, x, y, z), MuJoCo's and SAPIEN's order. Every function is batched over
leading dimensions and accepts either numpy arrays or torch tensors (returning the same type).
"""

from __future__ import annotations

import numpy as np
import torch

Array = np.ndarray | torch.Tensor


def _lib(x: Array):
    return torch if isinstance(x, torch.Tensor) else np


def _stack(xs, axis, like):
    return torch.stack(xs, dim=axis) if isinstance(like, torch.Tensor) else np.stack(xs, axis=axis)


def _normalize(v: Array, eps: float = 1e-12) -> Array:
    if isinstance(v, torch.Tensor):
        return v / v.norm(dim=-1, keepdim=True).clamp_min(eps)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), eps)


def quaternion_to_matrix(q: Array) -> Array:
    """(..., 4) wxyz -> (..., 3, 3). The quaternion need not be unit; a zero one comes out as the identity
    (simulator body poses are unit; `suites.base.check_env` checks every suite's)."""
    q = _normalize(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ]
    m = _stack(rows, -1, q)
    return m.reshape(*q.shape[:-1], 3, 3)


def matrix_to_quaternion(m: Array) -> Array:
    """(..., 3, 3) -> (..., 4) wxyz with w >= 0 (numerically stable branch per element)."""
    lib = _lib(m)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # Four candidate |components|, pick the largest to divide by (Shepperd's method).
    cand = _stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1, m)
    cand = lib.sqrt(lib.clip(cand, 0, None)) if lib is np else torch.sqrt(torch.clamp(cand, min=0))
    q_by = [
        _stack([cand[..., 0] ** 2, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1, m),
        _stack([m[..., 2, 1] - m[..., 1, 2], cand[..., 1] ** 2, m[..., 1, 0] + m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0]], -1, m),
        _stack([m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] + m[..., 0, 1], cand[..., 2] ** 2, m[..., 2, 1] + m[..., 1, 2]], -1, m),
        _stack([m[..., 1, 0] - m[..., 0, 1], m[..., 2, 0] + m[..., 0, 2], m[..., 2, 1] + m[..., 1, 2], cand[..., 3] ** 2], -1, m),
    ]
    q_all = _stack(q_by, -2, m)  # (..., 4 candidates, 4)
    denom = 2 * cand[..., None]
    if lib is np:
        q_all = q_all / np.maximum(denom, 0.1)
        best = np.argmax(cand, axis=-1)
        q = np.take_along_axis(q_all, best[..., None, None].repeat(4, -1), axis=-2)[..., 0, :]
        q = np.where(q[..., :1] < 0, -q, q)
    else:
        q_all = q_all / torch.clamp(denom, min=0.1)
        best = torch.argmax(cand, dim=-1)
        idx = best[..., None, None].expand(*best.shape, 1, 4)
        q = torch.gather(q_all, -2, idx)[..., 0, :]
        q = torch.where(q[..., :1] < 0, -q, q)
    return _normalize(q)


def matrix_to_rotation_6d(m: Array) -> Array:
    """(..., 3, 3) -> (..., 6): the first two rows, flattened (pytorch3d's convention)."""
    return m[..., :2, :].reshape(*m.shape[:-2], 6)


def rotation_6d_to_matrix(d6: Array) -> Array:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt: robust to a network's non-orthonormal output."""
    lib = _lib(d6)
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = _normalize(a1)
    dot = (b1 * a2).sum(-1, keepdims=True) if lib is np else (b1 * a2).sum(-1, keepdim=True)
    b2 = _normalize(a2 - dot * b1)
    b3 = np.cross(b1, b2) if lib is np else torch.cross(b1, b2, dim=-1)
    return _stack([b1, b2, b3], -2, d6)


def quaternion_to_rotation_6d(q: Array) -> Array:
    return matrix_to_rotation_6d(quaternion_to_matrix(q))


def rotation_6d_to_quaternion(d6: Array) -> Array:
    return matrix_to_quaternion(rotation_6d_to_matrix(d6))


def pose7_to_pose9(pose: Array) -> Array:
    """(..., 7) xyz + wxyz quaternion -> (..., 9) xyz + 6D rotation: MBA's object-motion target."""
    rot = quaternion_to_rotation_6d(pose[..., 3:7])
    if isinstance(pose, torch.Tensor):
        return torch.cat([pose[..., :3], rot], dim=-1)
    return np.concatenate([pose[..., :3], rot], axis=-1).astype(pose.dtype, copy=False)


def pose9_to_pose7(pose: Array) -> Array:
    """(..., 9) -> (..., 7): back to xyz + wxyz for inspection and visualisation."""
    quat = rotation_6d_to_quaternion(pose[..., 3:9])
    if isinstance(pose, torch.Tensor):
        return torch.cat([pose[..., :3], quat], dim=-1)
    return np.concatenate([pose[..., :3], quat], axis=-1)
