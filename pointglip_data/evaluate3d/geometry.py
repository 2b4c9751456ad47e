"""The detection metric's box geometry over whole arrays, in the devkit's floating-point order.

The devkit computes these one box at a time with pyquaternion; the formulas here evaluate the same expressions in
the same order (rotation matrix from pyquaternion's quaternion product, yaw from its first column), so results agree
to the last bit or within an ulp.
"""

from __future__ import annotations

import numpy as np

_UNIT_TOLERANCE = 1e-14  # pyquaternion normalises a quaternion whose squared norm is off by more than this


def normalise_quaternions(q: np.ndarray) -> np.ndarray:
    """(N, 4) (w, x, y, z) -> unit quaternions, leaving near-unit ones untouched (pyquaternion's `_normalise`)."""
    q = np.asarray(q, dtype=np.float64)
    ss = np.einsum("ij,ij->i", q, q)
    off = np.abs(1.0 - ss) >= _UNIT_TOLERANCE
    if off.any():
        q = q.copy()
        q[off] /= np.sqrt(ss[off])[:, None]
    return q


def rotation_matrices(q: np.ndarray) -> np.ndarray:
    """(N, 4) (w, x, y, z) -> (N, 3, 3) rotation matrices, pyquaternion's `q_matrix @ q_bar_matrix.T` sub-block."""
    w, x, y, z = normalise_quaternions(q).T
    qm = np.stack(
        [
            np.stack([w, -x, -y, -z], -1),
            np.stack([x, w, -z, y], -1),
            np.stack([y, z, w, -x], -1),
            np.stack([z, -y, x, w], -1),
        ],
        axis=1,
    )
    qb = np.stack(
        [
            np.stack([w, -x, -y, -z], -1),
            np.stack([x, w, z, -y], -1),
            np.stack([y, -z, w, x], -1),
            np.stack([z, y, -x, w], -1),
        ],
        axis=1,
    )
    return np.matmul(qm, np.swapaxes(qb, 1, 2))[:, 1:, 1:]


def quaternion_yaw(q: np.ndarray) -> np.ndarray:
    """(N, 4) global-frame (w, x, y, z) -> (N,) yaw in radians: the angle of the box's x axis in the xy plane."""
    w, x, y, z = normalise_quaternions(q).T
    r00 = ((x * x + w * w) + -z * z) + -y * y
    r10 = ((y * x + z * w) + w * z) + x * y
    return np.arctan2(r10, r00)


def yaw_diff(yaw_gt: np.ndarray, yaw_pred: np.ndarray, period: np.ndarray | float) -> np.ndarray:
    """|smallest angle from yaw_pred to yaw_gt| modulo `period` (2 pi, or pi for symmetric classes), in [0, pi]."""
    diff = np.mod(yaw_gt - yaw_pred + period / 2, period) - period / 2
    diff = np.where(diff > np.pi, diff - 2 * np.pi, diff)
    return np.abs(diff)


def center_distance(a_xy: np.ndarray, b_xy: np.ndarray) -> np.ndarray:
    """(N, 2), (N, 2) -> (N,) bird's-eye distance between box centres, metres."""
    d = a_xy - b_xy
    return np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])


def scale_iou(size_a: np.ndarray, size_b: np.ndarray) -> np.ndarray:
    """(N, 3), (N, 3) sizes -> (N,) IoU of the two boxes aligned at one centre and orientation."""
    m = np.minimum(size_a, size_b)
    inter = m[:, 0] * m[:, 1] * m[:, 2]
    va = size_a[:, 0] * size_a[:, 1] * size_a[:, 2]
    vb = size_b[:, 0] * size_b[:, 1] * size_b[:, 2]
    return inter / (va + vb - inter)


def centres_in_boxes(points: np.ndarray, center: np.ndarray, size: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """(K, 3) points and K boxes (centre, w l h, quaternion), pairwise -> (K,) bool: point k inside box k.

    The devkit's `points_in_box`: corner 0 as origin, the three edges from it as axes, bounds inclusive.
    """
    R = rotation_matrices(rotation)
    w, l, h = size[:, 0], size[:, 1], size[:, 2]
    # corners 0, 1, 3, 4 of Box.corners(): (+l/2, +w/2, +h/2), (+l/2, -w/2, +h/2), (+l/2, +w/2, -h/2), (-l/2, ...)
    local = np.stack(
        [
            np.stack([l / 2, w / 2, h / 2], -1),
            np.stack([l / 2, -(w / 2), h / 2], -1),
            np.stack([l / 2, w / 2, -(h / 2)], -1),
            np.stack([-(l / 2), w / 2, h / 2], -1),
        ],
        axis=2,
    )  # (K, 3, 4)
    corners = np.matmul(R, local) + center[:, :, None]
    p1 = corners[:, :, 0]
    axes = (corners[:, :, 3] - p1, corners[:, :, 1] - p1, corners[:, :, 2] - p1)  # i (x), j (y), k (z)
    v = points - p1
    inside = np.ones(len(points), dtype=bool)
    for a in axes:
        av = np.einsum("ij,ij->i", a, v)
        inside &= (av >= 0) & (av <= np.einsum("ij,ij->i", a, a))
    return inside
