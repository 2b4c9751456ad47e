"""Compiled box geometry of a keyframe: its converted boxes in the lidar frame and every camera, their near-plane
clipped outlines and image bounds, in three calls instead of a hundred numpy calls on arrays of a few dozen boxes.

Each kernel spells out the numpy reference's element-wise arithmetic in the same order, so the values are the
same bits as the reference computes on this machine:
`geometry.transforms.quaternion_to_matrix` / `matrix_to_quaternion`, `geometry.boxes3d.box_corners`,
`geometry.clipping.clip_box_edges_near`, `geometry.boxes2d.project_box_outline` and `keyframe._box_test`. The
reductions follow numpy's: its float64 sums over 3 or 4 values add in sequence, and so do `np.einsum`'s 3-term
contractions, except over contiguous operands, where it adds the first and last product first (`_dot3`). The products that numpy sends through matmul (BLAS,
whose rounding depends on its kernels) stay numpy calls between these kernels (`keyframe._box_geometry`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from pointglip_data.convert.kernels import image_bounds

# the devkit's corner order (geometry.boxes3d.CORNER_SIGNS): x = length / 2, y = width / 2, z = height / 2 signs
_SIGNS = np.array(
    [[1, 1, 1], [1, -1, 1], [1, -1, -1], [1, 1, -1], [-1, 1, 1], [-1, -1, 1], [-1, -1, -1], [-1, 1, -1]],
    dtype=np.float64,
)
# the 12 edges of a box as corner index pairs (geometry.clipping.BOX_EDGES)
_EDGES = np.array(
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]], dtype=np.int64
)
CLIP, DEVKIT = 0, 1  # outline modes: near-plane clipped corners and edge crossings (20 points), or the corners (8)
OUTLINE_POINTS = (20, 8)


@njit(cache=True, nogil=True, inline="always")
def _dot3(a0, a1, a2, b0, b1, b2):
    """a . b as `np.einsum` sums a 3-term contraction of contiguous operands: first and last product, then the
    middle one."""
    return (a0 * b0 + a2 * b2) + a1 * b1


@njit(cache=True, nogil=True, inline="always")
def _quaternion_to_matrix(q, out):
    """`quaternion_to_matrix` of one quaternion q (4,) wxyz into out (3, 3) (normalised first)."""
    n = np.sqrt(((q[0] * q[0] + q[1] * q[1]) + q[2] * q[2]) + q[3] * q[3])
    w, x, y, z = q[0] / n, q[1] / n, q[2] / n, q[3] / n
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    out[0, 0] = 1 - 2 * (yy + zz)
    out[0, 1] = 2 * (xy - wz)
    out[0, 2] = 2 * (xz + wy)
    out[1, 0] = 2 * (xy + wz)
    out[1, 1] = 1 - 2 * (xx + zz)
    out[1, 2] = 2 * (yz - wx)
    out[2, 0] = 2 * (xz - wy)
    out[2, 1] = 2 * (yz + wx)
    out[2, 2] = 1 - 2 * (xx + yy)


@njit(cache=True, nogil=True, inline="always")
def _maximum(a, b):
    """np.maximum of two floats: NaN wins."""
    return a if (a >= b or a != a) else b


@njit(cache=True, nogil=True, inline="always")
def _matrix_to_quaternion(m, out):
    """`matrix_to_quaternion` of one rotation matrix m (3, 3) into out (4,): Shepperd's method, w >= 0."""
    tr = (m[0, 0] + m[1, 1]) + m[2, 2]
    # np.argmax over (tr, m00, m11, m22): the first maximum, or the first NaN
    k = 0
    best = tr
    if best == best:
        for i, c in enumerate((m[0, 0], m[1, 1], m[2, 2])):
            if c != c:
                k = i + 1
                break
            if c > best:
                best = c
                k = i + 1
    if k == 0:
        s = np.sqrt(_maximum(1.0 + tr, 1e-300)) * 2
        q0, q1, q2, q3 = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif k == 1:
        s = np.sqrt(_maximum(((1.0 + m[0, 0]) - m[1, 1]) - m[2, 2], 1e-300)) * 2
        q0, q1, q2, q3 = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif k == 2:
        s = np.sqrt(_maximum(((1.0 + m[1, 1]) - m[0, 0]) - m[2, 2], 1e-300)) * 2
        q0, q1, q2, q3 = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = np.sqrt(_maximum(((1.0 + m[2, 2]) - m[0, 0]) - m[1, 1], 1e-300)) * 2
        q0, q1, q2, q3 = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    n = np.sqrt(((q0 * q0 + q1 * q1) + q2 * q2) + q3 * q3)
    q0, q1, q2, q3 = q0 / n, q1 / n, q2 / n, q3 / n
    if q0 < 0:
        q0, q1, q2, q3 = q0 * -1, q1 * -1, q2 * -1, q3 * -1
    out[0], out[1], out[2], out[3] = q0, q1, q2, q3


@njit(cache=True, nogil=True)
def box_poses(translation, rotation, R, t):
    """Box centres (M, 3) and quaternions (M, 4) wxyz in the global frame -> their centres in each of F frames
    (rotation R (F, 3, 3), translation t (F, 3)) (F, M, 3), as `apply_transform` per frame, and their rotation
    matrices (M, 3, 3) (`quaternion_to_matrix`), for the frames' matmul R[f] @ R_box."""
    f, m = R.shape[0], translation.shape[0]
    centers = np.empty((f, m, 3))
    for a in range(f):
        for j in range(m):
            p0, p1, p2 = translation[j, 0], translation[j, 1], translation[j, 2]
            for i in range(3):
                centers[a, j, i] = (p0 * R[a, i, 0] + p1 * R[a, i, 1] + p2 * R[a, i, 2]) + t[a, i]
    matrices = np.empty((m, 3, 3))
    for j in range(m):
        _quaternion_to_matrix(rotation[j], matrices[j])
    return centers, matrices


@njit(cache=True, nogil=True)
def box_outlines(centers, matrices, size, z_near, mode):
    """Boxes in F frames (centres (F, M, 3), rotation matrices (F, M, 3, 3), sizes w l h (M, 3)) -> their
    quaternions (F, M, 4) (`matrix_to_quaternion`), `_box_test` of frame 0's corners (corner 0 (M, 3), edges
    (M, 3, 3), squared edge lengths (M, 3), centre (M, 3), bounding radius (M,)), and the outline of every box
    in frames 1.. (the cameras, C = F - 1) as `project_box_outline` takes it before projecting: points
    (C, M, k, 3) and valid (C, M, k), k = 20 (mode CLIP: corners, then the near-plane crossing of each edge at
    z_near) or 8 (DEVKIT: the corners, valid where z > 0).

    The corners are `box_corners` of each frame's centre and quaternion (its matrix rebuilt from the
    quaternion, as the reference does)."""
    f, m = centers.shape[0], centers.shape[1]
    k = OUTLINE_POINTS[mode]
    quats = np.empty((f, m, 4))
    points = np.zeros((max(f - 1, 0), m, k, 3))
    valid = np.zeros((max(f - 1, 0), m, k), dtype=np.bool_)
    p1 = np.empty((m, 3))
    axes = np.empty((m, 3, 3))
    sq = np.empty((m, 3))
    centre = np.empty((m, 3))
    radius = np.empty(m)
    rot = np.empty((3, 3))
    corners = np.empty((8, 3))
    for a in range(f):
        for j in range(m):
            _matrix_to_quaternion(matrices[a, j], quats[a, j])
            _quaternion_to_matrix(quats[a, j], rot)
            half = (0.5 * size[j, 1], 0.5 * size[j, 0], 0.5 * size[j, 2])
            for c in range(8):
                l0, l1, l2 = _SIGNS[c, 0] * half[0], _SIGNS[c, 1] * half[1], _SIGNS[c, 2] * half[2]
                for i in range(3):
                    # `box_corners`' einsum sums these in sequence (its operands' layout makes it so)
                    corners[c, i] = ((rot[i, 0] * l0 + rot[i, 1] * l1) + rot[i, 2] * l2) + centers[a, j, i]
            if a == 0:
                _box_test_of(corners, size[j], j, p1, axes, sq, centre, radius)
                continue
            out, ok = points[a - 1, j], valid[a - 1, j]
            for c in range(8):
                out[c, 0], out[c, 1], out[c, 2] = corners[c, 0], corners[c, 1], corners[c, 2]
                ok[c] = corners[c, 2] >= z_near if mode == CLIP else corners[c, 2] > 0
            if mode == CLIP:
                for e in range(12):
                    ia, ib = _EDGES[e, 0], _EDGES[e, 1]
                    za, zb = corners[ia, 2], corners[ib, 2]
                    crosses = (za - z_near) * (zb - z_near) < 0
                    s = (z_near - za) / (zb - za) if crosses else 0.0
                    for i in range(3):
                        out[8 + e, i] = corners[ia, i] + s * (corners[ib, i] - corners[ia, i])
                    if crosses:
                        out[8 + e, 2] = z_near
                    ok[8 + e] = crosses
    return quats, p1, axes, sq, centre, radius, points, valid


@njit(cache=True, nogil=True, inline="always")
def _box_test_of(corners, size, j, p1, axes, sq, centre, radius):
    """Row j of `_box_test` for one box's corners (8, 3) and size (3,)."""
    for i in range(3):
        p1[j, i] = corners[0, i]
    for e, c in enumerate((4, 1, 3)):  # the edges from corner 0: length, width, height
        for i in range(3):
            axes[j, e, i] = corners[c, i] - corners[0, i]
        sq[j, e] = _dot3(axes[j, e, 0], axes[j, e, 1], axes[j, e, 2], axes[j, e, 0], axes[j, e, 1], axes[j, e, 2])
    for i in range(3):  # `corners.mean(axis=1)`: numpy's pairwise sum of 8 (the corners are its inner axis there)
        c = corners[:, i]
        centre[j, i] = (((c[0] + c[1]) + (c[2] + c[3])) + ((c[4] + c[5]) + (c[6] + c[7]))) / 8
    radius[j] = 0.5 * np.sqrt((size[0] * size[0] + size[1] * size[1]) + size[2] * size[2]) + 1e-6


@njit(cache=True, nogil=True)
def box_bounds(uvw, valid, z, widths, heights):
    """Projected outlines uvw (C, M, k, 3) (K @ point per camera), their validity (C, M, k) and depths z (C, M, k)
    in images widths (C,) x heights (C,) -> image-clipped bounds xyxy (C, M, 4), ok (C, M) (the image meets the
    frame with a positive area), behind (C, M) (no valid point) and the nearest valid depth (C, M) (inf if none).

    The divide and validity are `project_box_outline`'s, the bounds `image_bounds`'."""
    c, m, k = valid.shape
    uv = np.zeros((c * m, k, 2))
    ok_points = np.empty((c * m, k), dtype=np.bool_)
    w = np.empty(c * m)
    h = np.empty(c * m)
    behind = np.empty((c, m), dtype=np.bool_)
    near_z = np.empty((c, m))
    for a in range(c):
        for j in range(m):
            row = a * m + j
            w[row], h[row] = widths[a], heights[a]
            near = np.inf
            seen = False
            for p in range(k):
                u = uvw[a, j, p, 0] / uvw[a, j, p, 2]
                v = uvw[a, j, p, 1] / uvw[a, j, p, 2]
                good = valid[a, j, p] and np.isfinite(u) and np.isfinite(v)
                ok_points[row, p] = good
                if good:
                    uv[row, p, 0], uv[row, p, 1] = u, v
                    near = min(near, z[a, j, p])
                    seen = True
            behind[a, j] = not seen
            near_z[a, j] = near
    xyxy, ok = image_bounds(uv, ok_points, w, h)
    for row in range(c * m):
        ok[row] = ok[row] and xyxy[row, 2] - xyxy[row, 0] > 0 and xyxy[row, 3] - xyxy[row, 1] > 0
    return xyxy.reshape((c, m, 4)), ok.reshape((c, m)), behind, near_z
