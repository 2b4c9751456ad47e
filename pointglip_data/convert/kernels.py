"""Compiled kernels of the conversion hot path (numba, no Python per point).

Measured in tools/bench_convert.py: the per-camera projection, splat and culling cost several times more as
numpy passes over temporaries than as one compiled loop, because each point touches up to size_x * size_y
pixels and the arrays are small (three columns) or scattered (pixel windows).
"""

from __future__ import annotations

import numpy as np
from numba import njit

WEIGHTED, ZBUFFER = 0, 1


@njit(cache=True, nogil=True, inline="always")
def _splat_point(acc_w, acc_d, u, v, d, width, height, sx, sy, mode):  # noqa: ANN001, ANN202
    x0 = int(np.floor(u - sx / 2.0 + 0.5))
    y0 = int(np.floor(v - sy / 2.0 + 0.5))
    rx = sx / 2.0 + 0.5
    ry = sy / 2.0 + 0.5
    df = np.float32(d)
    for jy in range(sy):
        y = y0 + jy
        if y < 0 or y >= height:
            continue
        wy = 1.0 - abs(y + 0.5 - v) / ry
        for jx in range(sx):
            x = x0 + jx
            if x < 0 or x >= width:
                continue
            k = y * width + x
            if mode == WEIGHTED:
                w = np.float32(wy * (1.0 - abs(x + 0.5 - u) / rx))
                acc_w[k] += w
                acc_d[k] += w * df
            elif acc_w[k] == 0.0 or df < acc_d[k]:
                acc_w[k] = 1.0
                acc_d[k] = df


@njit(cache=True, nogil=True)
def _finish(acc_w, acc_d, width, height, mode):  # noqa: ANN001, ANN202
    if mode == WEIGHTED:
        for k in range(width * height):
            if acc_w[k] > 0.0:
                acc_d[k] = acc_d[k] / acc_w[k]


@njit(cache=True, nogil=True)
def splat_points(u, v, depth, width, height, sx, sy, mode, acc_w, out):  # noqa: ANN001, ANN201
    """Splat points u, v (pixels), depth (metres) into `out` (H * W float32, zeros: the map, 0 = empty), with
    `acc_w` (H * W float32 zeros) as the weight accumulator. Buffers come from numpy, which maps large arrays on
    huge pages: fresh per-call allocations in here cost ~1 ms of page faults per 1.44M-pixel map."""
    for i in range(u.shape[0]):
        _splat_point(acc_w, out, u[i], v[i], depth[i], width, height, sx, sy, mode)
    _finish(acc_w, out, width, height, mode)


@njit(cache=True, nogil=True, inline="always")
def _emit(
    xc,
    yc,
    zc,
    q,
    K,
    width,
    height,
    margin_x,
    margin_y,
    sx,
    sy,
    mode,
    uv_q,
    depth_q,
    acc_w,
    acc_d,
    out_uv,
    out_d,
    out_i,
    m,
):  # noqa: ANN001, ANN202, PLR0913
    """Project one camera-frame point; if it is in view, quantise, record and splat it. Returns the new count."""
    w = K[2, 0] * xc + K[2, 1] * yc + K[2, 2] * zc
    uw = K[0, 0] * xc + K[0, 1] * yc + K[0, 2] * zc
    # frustum test before dividing (w > 0 here): most points in front of a camera are outside its image
    if uw < -margin_x * w or uw >= (width + margin_x) * w:
        return m
    vw = K[1, 0] * xc + K[1, 1] * yc + K[1, 2] * zc
    if vw < -margin_y * w or vw >= (height + margin_y) * w:
        return m
    u = uw / w
    v = vw / w
    if u < -margin_x or u >= width + margin_x or v < -margin_y or v >= height + margin_y:
        return m
    d = zc
    if uv_q > 0:
        u = np.rint(u * uv_q) / uv_q
        v = np.rint(v * uv_q) / uv_q
    if depth_q > 0:
        d = np.rint(zc * depth_q) / depth_q
    out_uv[m, 0] = u
    out_uv[m, 1] = v
    out_d[m] = d
    out_i[m] = q
    _splat_point(acc_w, acc_d, u, v, d, width, height, sx, sy, mode)
    return m + 1


@njit(cache=True, nogil=True)
def project_densify_splat(
    points,
    i0,
    i1,
    i2,
    i3,
    W,
    R,
    t,
    K,
    min_depth,
    width,
    height,
    margin_x,
    margin_y,
    sx,
    sy,
    mode,
    uv_q,
    depth_q,
    max_depth,
    acc_w,
    out,
):  # noqa: ANN001, ANN201, PLR0913
    """One pass per camera: lidar-frame points (N, 3) and the Catmull-Rom points between ring pairs (i0..i3,
    weights W (k, 4)) -> camera (R, t) -> pixels (K) -> quantised -> splatted.

    Keeps points with camera depth in [min_depth, max_depth) whose pixel lies within the image plus the margins;
    uv are rounded to 1/uv_q px and depths to 1/depth_q m before splatting (0: exact). The projection is the
    devkit's arithmetic: K @ p, then divide by the third coordinate. The map is splatted into `out` (H * W float32
    zeros) with `acc_w` (H * W float32 zeros) for the weights, as in `splat_points`. Returns uv (n, 2), depth (n,)
    and row index (n,) of the kept points.

    Catmull-Rom points are affine combinations of their control points, so they are made in the camera frame from
    the transformed control points: each camera transforms the N original points once instead of all N + k * pairs
    densified ones. Output order: kept original points (row order), then kept new points (pair order, k per pair);
    new points get row index N + pair * k + j.
    """
    n = points.shape[0]
    pc = np.empty((n, 3), dtype=np.float64)
    for i in range(n):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        pc[i, 0] = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]
        pc[i, 1] = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]
        pc[i, 2] = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
    k = W.shape[0]
    cap = n + k * i1.shape[0]
    out_uv = np.empty((cap, 2), dtype=np.float64)
    out_d = np.empty(cap, dtype=np.float64)
    out_i = np.empty(cap, dtype=np.int64)
    acc_d = out
    m = 0
    for q in range(n):
        zc = pc[q, 2]
        if min_depth <= zc < max_depth:
            m = _emit(
                pc[q, 0],
                pc[q, 1],
                zc,
                q,
                K,
                width,
                height,
                margin_x,
                margin_y,
                sx,
                sy,
                mode,
                uv_q,
                depth_q,
                acc_w,
                acc_d,
                out_uv,
                out_d,
                out_i,
                m,
            )
    # Per point, the five half-space margins of the view (depth >= min_depth, u >= -mx, u < W + mx, v >= -my,
    # v < H + my), each linear in the point's camera coordinates. A Catmull-Rom point's margin is the same
    # combination of its control points' margins; with weights summing to 1 and negative weights summing to at
    # most 1/8 (t (1 - t) / 2), it is at most 1.125 max - 0.125 min of them. Pairs failing that bound for any
    # half-space have no point in view and are skipped without interpolating.
    lim = np.empty((n, 5), dtype=np.float64)
    for i in range(n):
        xc, yc, zc = pc[i, 0], pc[i, 1], pc[i, 2]
        w = K[2, 0] * xc + K[2, 1] * yc + K[2, 2] * zc
        uw = K[0, 0] * xc + K[0, 1] * yc + K[0, 2] * zc
        vw = K[1, 0] * xc + K[1, 1] * yc + K[1, 2] * zc
        lim[i, 0] = zc - min_depth
        lim[i, 1] = uw + margin_x * w
        lim[i, 2] = (width + margin_x) * w - uw
        lim[i, 3] = vw + margin_y * w
        lim[i, 4] = (height + margin_y) * w - vw
    for p in range(i1.shape[0]):
        a0, a1, a2, a3 = i0[p], i1[p], i2[p], i3[p]
        skip = False
        for c in range(5):
            l0, l1, l2, l3 = lim[a0, c], lim[a1, c], lim[a2, c], lim[a3, c]
            hi = max(max(l0, l1), max(l2, l3))
            lo = min(min(l0, l1), min(l2, l3))
            if 1.125 * hi - 0.125 * lo < 0.0:
                skip = True
                break
        if skip:
            continue
        z0, z1, z2, z3 = pc[a0, 2], pc[a1, 2], pc[a2, 2], pc[a3, 2]
        for j in range(k):
            zc = W[j, 0] * z0 + W[j, 1] * z1 + W[j, 2] * z2 + W[j, 3] * z3
            if zc < min_depth or zc >= max_depth:
                continue
            xc = W[j, 0] * pc[a0, 0] + W[j, 1] * pc[a1, 0] + W[j, 2] * pc[a2, 0] + W[j, 3] * pc[a3, 0]
            yc = W[j, 0] * pc[a0, 1] + W[j, 1] * pc[a1, 1] + W[j, 2] * pc[a2, 1] + W[j, 3] * pc[a3, 1]
            m = _emit(
                xc,
                yc,
                zc,
                n + p * k + j,
                K,
                width,
                height,
                margin_x,
                margin_y,
                sx,
                sy,
                mode,
                uv_q,
                depth_q,
                acc_w,
                acc_d,
                out_uv,
                out_d,
                out_i,
                m,
            )
    _finish(acc_w, acc_d, width, height, mode)
    return out_uv[:m].copy(), out_d[:m].copy(), out_i[:m].copy()


@njit(cache=True, nogil=True)
def visible_fractions(u, v, depth, boxes, near_z, margin, ok):  # noqa: ANN001, ANN201
    """Per box (M, 4 xyxy): the share of points inside it not nearer than near_z - margin; 0 with no points."""
    m = boxes.shape[0]
    inside = np.zeros(m, dtype=np.int64)
    visible = np.zeros(m, dtype=np.int64)
    for i in range(u.shape[0]):
        for j in range(m):
            if ok[j] and boxes[j, 0] <= u[i] <= boxes[j, 2] and boxes[j, 1] <= v[i] <= boxes[j, 3]:
                inside[j] += 1
                if depth[i] >= near_z[j] - margin:
                    visible[j] += 1
    out = np.zeros(m)
    for j in range(m):
        if inside[j] > 0:
            out[j] = visible[j] / inside[j]
    return out


@njit(cache=True, nogil=True)
def ring_pairs(r, a, g, nominal, max_gap):  # noqa: ANN001, ANN201
    """Control points of every bridged pair along rings sorted by (group g, azimuth a), ranges r.

    Returns (i0, i1, i2, i3) int64 arrays of sorted-order rows: the pair (i1, i2) and its neighbours; a pair is
    bridged if its azimuth gap is in (0, 2.5 * nominal] and its ranges differ by at most max_gap; each ring closes
    across +-pi; a neighbour across a range jump is replaced by the pair's own end.
    """
    n = r.shape[0]
    starts = np.empty(n, dtype=np.int64)
    ends = np.empty(n, dtype=np.int64)
    s = 0
    for i in range(n):
        if i == n - 1 or g[i + 1] != g[i]:
            for j in range(s, i + 1):
                starts[j] = s
                ends[j] = i
            s = i + 1
    out = np.empty((4, n), dtype=np.int64)
    m = 0
    for i1 in range(n):
        last = i1 == ends[i1]
        i2 = starts[i1] if last else i1 + 1
        if i2 == i1:
            continue
        gap = a[i2] + 2.0 * np.pi - a[i1] if last else a[i2] - a[i1]
        if gap <= 0.0 or gap > 2.5 * nominal or abs(r[i1] - r[i2]) > max_gap:
            continue
        i0 = ends[i1] if i1 == starts[i1] else i1 - 1
        i3 = starts[i2] if i2 == ends[i2] else i2 + 1
        if abs(r[i0] - r[i1]) > max_gap:
            i0 = i1
        if abs(r[i3] - r[i2]) > max_gap:
            i3 = i2
        out[0, m] = i0
        out[1, m] = i1
        out[2, m] = i2
        out[3, m] = i3
        m += 1
    return out[0, :m].copy(), out[1, :m].copy(), out[2, :m].copy(), out[3, :m].copy()


@njit(cache=True, nogil=True)
def count_points_in_boxes(points, p1, axes, sq, centre, radius, rows):  # noqa: ANN001, ANN201
    """Per box: how many of points[rows] pass the devkit's corner-vector test (see geometry.points_in_boxes)."""
    m = p1.shape[0]
    counts = np.zeros(m, dtype=np.int64)
    for b in range(m):
        r2 = radius[b] * radius[b]
        for ii in range(rows.shape[0]):
            i = rows[ii]
            dx = points[i, 0] - centre[b, 0]
            dy = points[i, 1] - centre[b, 1]
            dz = points[i, 2] - centre[b, 2]
            if dx * dx + dy * dy + dz * dz > r2:
                continue
            vx = points[i, 0] - p1[b, 0]
            vy = points[i, 1] - p1[b, 1]
            vz = points[i, 2] - p1[b, 2]
            inside = True
            for e in range(3):
                proj = axes[b, e, 0] * vx + axes[b, e, 1] * vy + axes[b, e, 2] * vz
                if proj < 0.0 or proj > sq[b, e]:
                    inside = False
                    break
            if inside:
                counts[b] += 1
    return counts
