"""Rotation helpers for particle sets: exponential map, uniform sampling on SO(3), averaging, angles.

Matrices are (..., 3, 3) float64 and rotate column vectors; rotation vectors are (..., 3) axis * angle in radians.
Quaternions are (w, x, y, z), the convention of `pointglip_data.geometry`.
"""

from __future__ import annotations

import numpy as np

from pointglip_data.geometry.transforms import matrix_to_quaternion, quaternion_to_matrix


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from rotation vectors (..., 3): R = cos(a) I + sin(a) [k]x + (1 - cos(a)) k k^T,
    with unit axis k and angle a (exact at angle 0)."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    # sin(a)/a and (1-cos(a))/a^2 by their series near 0 so tiny noise steps stay exact.
    small = angle < 1e-6
    a = np.where(small, 1.0, angle)
    sinc = np.where(small, 1.0 - angle**2 / 6.0, np.sin(a) / a)[..., 0]
    cosc = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(a)) / a**2)[..., 0]
    cos = np.cos(angle)[..., 0]
    x, y, z = np.moveaxis(rotvec, -1, 0)
    sx, sy, sz = sinc * x, sinc * y, sinc * z
    cxy, cxz, cyz = cosc * x * y, cosc * x * z, cosc * y * z
    m = np.stack(
        [
            cos + cosc * x * x, cxy - sz, cxz + sy,
            cxy + sz, cos + cosc * y * y, cyz - sx,
            cxz - sy, cyz + sx, cos + cosc * z * z,
        ],
        axis=-1,
    )  # fmt: skip
    return m.reshape(rotvec.shape[:-1] + (3, 3))


def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """`n` rotation matrices (n, 3, 3) drawn uniformly from SO(3) (Shoemake's method on unit quaternions)."""
    u1, u2, u3 = rng.random((3, n))
    q = np.stack(
        [
            np.sqrt(u1) * np.cos(2 * np.pi * u3),
            np.sqrt(1 - u1) * np.sin(2 * np.pi * u2),
            np.sqrt(1 - u1) * np.cos(2 * np.pi * u2),
            np.sqrt(u1) * np.sin(2 * np.pi * u3),
        ],
        axis=-1,
    )
    return quaternion_to_matrix(q)


def perturb_rotations(rot: np.ndarray, sigma_rad: float, rng: np.random.Generator) -> np.ndarray:
    """Left-multiply rotations (P, 3, 3) by Exp(w), w ~ N(0, sigma^2 I3): noise about the object's own origin."""
    from pointglip_data.pose.kernels import perturb  # compiled: the (P, 3, 3) temporaries cost more than the maths

    return perturb(rot, rng.normal(0.0, sigma_rad, size=(rot.shape[0], 3)))


def mean_rotation(rot: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted mean rotation (3, 3) of rotations (P, 3, 3): the top eigenvector of sum w q q^T (Markley 2007)."""
    q = matrix_to_quaternion(rot)
    w = np.full(len(q), 1.0 / len(q)) if weights is None else np.asarray(weights, dtype=np.float64)
    M = np.einsum("p,pi,pj->ij", w, q, q)
    _, vecs = np.linalg.eigh(M)
    return quaternion_to_matrix(vecs[:, -1])


def rotation_angle(rot_a: np.ndarray, rot_b: np.ndarray) -> np.ndarray:
    """Angle in radians (...,) of the relative rotation a^T b between rotations (..., 3, 3)."""
    rel = np.swapaxes(rot_a, -1, -2) @ rot_b
    cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def axis_angle_between(axis_a: np.ndarray, axis_b: np.ndarray, *, flip_symmetric: bool) -> np.ndarray:
    """Angle (...,) between unit axes (..., 3); with `flip_symmetric` an axis and its negation count as equal."""
    cos = np.sum(axis_a * axis_b, axis=-1)
    if flip_symmetric:
        cos = np.abs(cos)
    return np.arccos(np.clip(cos, -1.0, 1.0))


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """4x4 `T_world_from_cam` for a camera at `eye` looking at `target` (camera x right, y down, z forward)."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking straight down the up axis: any perpendicular x will do
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T
