"""Rigid transforms and (w, x, y, z) quaternions, batched over leading dimensions."""

from __future__ import annotations

import numpy as np


def normalize_quaternions(q: np.ndarray) -> np.ndarray:
    """Return `q` (..., 4) scaled to unit norm (float64)."""
    q = np.asarray(q, dtype=np.float64)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from quaternions (..., 4) in (w, x, y, z) order, normalised first.

    Same convention and values as `pyquaternion.Quaternion(q).rotation_matrix`, which the nuScenes devkit uses.
    """
    w, x, y, z = np.moveaxis(normalize_quaternions(q), -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    m = np.stack(
        [
            1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
            2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
            2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
        ],
        axis=-1,
    )  # fmt: skip
    return m.reshape(m.shape[:-1] + (3, 3))


def matrix_to_quaternion(rot: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4), (w, x, y, z) with w >= 0, from rotation matrices (..., 3, 3)."""
    rot = np.asarray(rot, dtype=np.float64)
    m = rot.reshape(-1, 3, 3)
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    # Shepperd's method: pick the largest of 4 candidate denominators for numerical stability.
    cand = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    k = np.argmax(cand, axis=1)
    q = np.empty((m.shape[0], 4))
    s0 = np.sqrt(np.maximum(1.0 + tr, 1e-300)) * 2
    s1 = np.sqrt(np.maximum(1.0 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2], 1e-300)) * 2
    s2 = np.sqrt(np.maximum(1.0 + m[:, 1, 1] - m[:, 0, 0] - m[:, 2, 2], 1e-300)) * 2
    s3 = np.sqrt(np.maximum(1.0 + m[:, 2, 2] - m[:, 0, 0] - m[:, 1, 1], 1e-300)) * 2
    q0 = np.stack(
        [0.25 * s0, (m[:, 2, 1] - m[:, 1, 2]) / s0, (m[:, 0, 2] - m[:, 2, 0]) / s0, (m[:, 1, 0] - m[:, 0, 1]) / s0], 1
    )
    q1 = np.stack(
        [(m[:, 2, 1] - m[:, 1, 2]) / s1, 0.25 * s1, (m[:, 0, 1] + m[:, 1, 0]) / s1, (m[:, 0, 2] + m[:, 2, 0]) / s1], 1
    )
    q2 = np.stack(
        [(m[:, 0, 2] - m[:, 2, 0]) / s2, (m[:, 0, 1] + m[:, 1, 0]) / s2, 0.25 * s2, (m[:, 1, 2] + m[:, 2, 1]) / s2], 1
    )
    q3 = np.stack(
        [(m[:, 1, 0] - m[:, 0, 1]) / s3, (m[:, 0, 2] + m[:, 2, 0]) / s3, (m[:, 1, 2] + m[:, 2, 1]) / s3, 0.25 * s3], 1
    )
    for i, qi in enumerate((q0, q1, q2, q3)):
        sel = k == i
        q[sel] = qi[sel]
    q = normalize_quaternions(q)
    q[q[:, 0] < 0] *= -1
    return q.reshape(rot.shape[:-2] + (4,))


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of quaternions (..., 4), (w, x, y, z); rotating by b first, then a."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def yaw_to_quaternion(yaw: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) for rotations by `yaw` radians about +z."""
    yaw = np.asarray(yaw, dtype=np.float64)
    half = 0.5 * yaw
    zero = np.zeros_like(half)
    return np.stack([np.cos(half), zero, zero, np.sin(half)], axis=-1)


def make_transform(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """4x4 transforms (..., 4, 4) from quaternions (..., 4) or matrices (..., 3, 3) and translations (..., 3)."""
    rotation = np.asarray(rotation, dtype=np.float64)
    translation = np.asarray(translation, dtype=np.float64)
    rot = quaternion_to_matrix(rotation) if rotation.shape[-1] == 4 else rotation
    batch = np.broadcast_shapes(rot.shape[:-2], translation.shape[:-1])
    T = np.zeros(batch + (4, 4))
    T[..., :3, :3] = rot
    T[..., :3, 3] = translation
    T[..., 3, 3] = 1.0
    return T


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4), exact for rotation + translation (no general matrix inverse)."""
    T = np.asarray(T, dtype=np.float64)
    rot_t = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = rot_t
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rot_t, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def apply_matrix(M: np.ndarray, points: np.ndarray) -> np.ndarray:
    """`points @ M.T` for points (N, 3) and a 3x3 `M`, without BLAS.

    (N, 3) x (3, 3) products are where multi-threaded BLAS is at its worst (tens of times slower than plain
    element-wise arithmetic when cores are busy, as in parallel conversion), so they are spelled out.
    """
    p = np.asarray(points, dtype=np.float64)
    M = np.asarray(M, dtype=np.float64)
    return p[:, 0:1] * M[:, 0] + p[:, 1:2] * M[:, 1] + p[:, 2:3] * M[:, 2]


def apply_transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map points (N, 3) by the 4x4 transform `T`; returns (N, 3) float64."""
    return apply_matrix(T[:3, :3], points) + T[:3, 3]
