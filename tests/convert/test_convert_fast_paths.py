"""The fast paths of convert hold the reference results: the splat against its per-pixel formula, buffer reuse,
the ring sort against numpy's, the projection's block culling against no culling, the PNG writer against OpenCV
and PIL, renderings made on the fly, the compressed sparse format."""

from __future__ import annotations

import dataclasses
import io
import json

import cv2
import numpy as np
import pytest
from PIL import Image

from pointglip_data.convert import ConvertConfig, class_map, convert_dataset, load_sparse
from pointglip_data.convert.box_kernels import CLIP, DEVKIT, box_bounds, box_outlines, box_poses
from pointglip_data.convert.encode import (
    RENDER_KEY,
    decode_depth_png,
    encode_depth_png,
    encode_png,
    encode_rendering_png,
    quantise_depth,
    render_depth,
)
from pointglip_data.convert.kernels import (
    _band_order,
    _box_outside,
    _view_halfspaces,
    accumulator_size,
    block_bounds,
    clean_points,
    clear_tiles,
    count_points_in_boxes,
    measure_seen_boxes,
    no_table,
    positive_median,
    project_densify,
    ring_order,
    splat_into,
    stream_aligned_zeros,
    tiles_size,
)
from pointglip_data.convert.keyframe import (
    DepthBuffers,
    SensorChain,
    _box_test,
    _interpolation_plan,
    output_camera,
    prepare_points,
    process_keyframe,
)
from pointglip_data.convert.render import read_rendering
from pointglip_data.convert.sparse import FORMAT_1, encode_sparse
from pointglip_data.convert.splat import splat_depth
from pointglip_data.geometry.boxes2d import convex_bounds_in_image, project_box_outline
from pointglip_data.geometry.boxes3d import box_corners
from pointglip_data.geometry.transforms import matrix_to_quaternion, quaternion_to_matrix
from pointglip_data.nuscenes import CAMERAS, open_dataset, transform_sensor_to_sensor


def reference_splat(uv, depth, width, height, sx, sy, mode):
    """The splat's definition, one pixel at a time in point order (float32 sums, as the kernel's)."""
    acc_w = np.zeros((height, width), np.float32)
    acc_d = np.zeros((height, width), np.float32)
    rx, ry = sx / 2.0 + 0.5, sy / 2.0 + 0.5
    for (u, v), d in zip(uv, depth):
        x0, y0 = int(np.floor(u - sx / 2.0 + 0.5)), int(np.floor(v - sy / 2.0 + 0.5))
        for y in range(y0, y0 + sy):
            for x in range(x0, x0 + sx):
                if not (0 <= x < width and 0 <= y < height):
                    continue
                if mode == "weighted":
                    w = np.float32((1.0 - abs(y + 0.5 - v) / ry) * (1.0 - abs(x + 0.5 - u) / rx))
                    acc_w[y, x] += w
                    acc_d[y, x] += w * np.float32(d)
                elif acc_w[y, x] == 0 or np.float32(d) < acc_d[y, x]:
                    acc_w[y, x], acc_d[y, x] = 1.0, np.float32(d)
    if mode == "weighted":
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(acc_w > 0, acc_d / acc_w, np.float32(0)).astype(np.float32)
    return acc_d


@pytest.mark.parametrize("mode", ["weighted", "zbuffer"])
@pytest.mark.parametrize("size", [(4, 4), (1, 1), (3, 5), (9, 2)])
@pytest.mark.parametrize("on_grid", [True, False])
@pytest.mark.parametrize("height", [23, 75])  # one band of rows shorter than BAND_ROWS; three, windows crossing
def test_splat_equals_its_definition_bit_for_bit(mode, size, on_grid, height):
    rng = np.random.default_rng(7)
    width = 41
    n = 4200  # above the count that switches the weighted splat to its weight table
    uv = rng.uniform([-4, -4], [width + 4, height + 4], size=(n, 2))
    if on_grid:
        uv = np.round(uv * 32) / 32
    depth = np.round(rng.uniform(1, 80, n) * 256) / 256
    got = splat_depth(uv, depth, width, height, *size, mode=mode)
    want = reference_splat(uv, depth, width, height, *size, mode)
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("size", [(4, 4), (3, 5)])
def test_streamed_maps_equal_the_definition_and_clear_to_zero(size):
    """A map whose rows start at 32-byte boundaries gets its whole tiles by non-temporal stores: the same
    values as the definition and as the same map one float off those boundaries (the plain stores), at the
    image's right edge (a tile cut short) too; clearing its tiles leaves zeros."""
    rng = np.random.default_rng(11)
    width, height, n = 72, 70, 4200  # 72 px: rows at multiples of 32 bytes, and a last tile of 8 px
    uv = np.round(rng.uniform([-4, -4], [width + 4, height + 4], size=(n, 2)) * 32) / 32
    depth = np.round(rng.uniform(1, 80, n) * 256) / 256
    want = reference_splat(uv, depth, width, height, *size, "weighted")
    aligned = stream_aligned_zeros(height, width)
    assert aligned.ctypes.data % 32 == 0
    off = stream_aligned_zeros(1, height * width + 1)[0, 1:].reshape(height, width)
    for out in (aligned, off):
        out[:] = 7.0  # the splat writes every tile it lists in full, whatever the map held there
        acc = np.zeros(accumulator_size(width, height), np.float32)
        tiles = np.empty(tiles_size(width, height), np.int32)
        u, v = np.ascontiguousarray(uv[:, 0]), np.ascontiguousarray(uv[:, 1])
        nt = splat_into(u, v, depth, width, height, *size, 0, acc, tiles, out.reshape(-1), no_table())
        written = np.zeros((height, (width + 31) // 32), bool)
        written.reshape(-1)[tiles[:nt]] = True
        mask = np.repeat(written, 32, axis=1)[:, :width]
        np.testing.assert_array_equal(np.where(mask, out, 0), want)
        assert not want[~mask].any()
        assert not acc.any()  # left zero for the next map
        clear_tiles(out.reshape(-1), tiles[:nt].copy(), width)
        assert not out[mask].any()


@pytest.mark.parametrize("band", [32, 7, 1])
@pytest.mark.parametrize("size", [(4, 4), (3, 9)])
def test_band_order_lists_the_points_of_each_band_in_input_order(band, size):
    """Each band of rows lists every point whose window meets it, in input order: points in runs along a row
    (as rings give them), windows crossing bands' edges and the image's, points off the image."""
    rng = np.random.default_rng(band)
    width, height = 64, 100
    runs = [np.linspace(rng.uniform(-10, 74), rng.uniform(-10, 74), rng.integers(1, 40)) for _ in range(60)]
    u = np.concatenate(runs)
    v = np.concatenate([np.full(len(r), rng.uniform(-10, 110)) + rng.normal(0, 0.3, len(r)) for r in runs])
    u, v = np.concatenate([u, rng.uniform(-10, 74, 300)]), np.concatenate([v, rng.uniform(-10, 110, 300)])
    sx, sy = size
    start, order = _band_order(u, v, width, height, sx, sy, band)
    x0, y0 = np.floor(u - sx / 2 + 0.5).astype(int), np.floor(v - sy / 2 + 0.5).astype(int)
    in_image = (x0 < width) & (x0 + sx > 0)
    nb = (height + band - 1) // band
    assert len(start) == nb + 1
    for b in range(nb):
        lo, hi = b * band, min((b + 1) * band, height)
        meets = in_image & (y0 < hi) & (y0 + sy > lo)
        np.testing.assert_array_equal(order[start[b] : start[b + 1]], np.flatnonzero(meets))


@pytest.mark.parametrize("size", [(4, 4), (3, 5)])
def test_sparse_splat_writes_every_tile_a_window_meets(size):
    """A few windows, each alone in its tiles: at tiles' and bands' edges, and the image's (the rest of the
    points, there to switch the splat to its weight table, fall off the image)."""
    rng = np.random.default_rng(3)
    width, height = 100, 75
    n_in = 60
    u = np.concatenate([rng.choice([31.0, 32.0, 33.0, 63.5, 64.0, 0.5, 99.5], n_in), np.full(4200, -50.0)])
    v = np.concatenate([rng.choice([0.5, 31.0, 32.0, 33.5, 63.0, 64.0, 74.5], n_in), np.full(4200, -50.0)])
    uv = np.round(np.stack([u + rng.uniform(-1, 1, len(u)), v + rng.uniform(-1, 1, len(v))], 1) * 32) / 32
    depth = np.round(rng.uniform(1, 80, len(u)) * 256) / 256
    got = splat_depth(uv, depth, width, height, *size, mode="weighted")
    np.testing.assert_array_equal(got, reference_splat(uv, depth, width, height, *size, "weighted"))


def test_reused_buffers_give_the_maps_of_fresh_ones(tiny_synth):
    reader = open_dataset(tiny_synth, "v1.0-synth")
    config = ConvertConfig(scale=0.25)
    classes = class_map(config.classes, reader.category_names)
    kfs = list(reader.keyframes())[:3]
    buffers = DepthBuffers()
    for kf in kfs + kfs[::-1]:  # reuse after maps of other keyframes, and of the same one
        points = reader.load_lidar(kf.lidar)
        reused = process_keyframe(kf, points, config, classes, buffers)
        fresh = process_keyframe(kf, points, config, classes)
        for a, b in zip(reused.views, fresh.views):
            np.testing.assert_array_equal(a.depth_map, b.depth_map)
            np.testing.assert_array_equal(a.uv, b.uv)


@pytest.mark.parametrize("kind", ["spread", "ties", "descending", "rotated", "clustered"])
def test_ring_order_is_numpys_lexsort(kind):
    rng = np.random.default_rng(len(kind))
    for n in (0, 1, 2, 33, 2500):
        groups = rng.integers(0, 40, n).astype(np.int64) * 3 - 7
        a = {
            "spread": rng.uniform(-np.pi, np.pi, n),
            "ties": rng.integers(0, 5, n).astype(np.float64),
            "descending": -np.sort(rng.uniform(-np.pi, np.pi, n)),
            "rotated": np.roll(np.sort(rng.uniform(-np.pi, np.pi, n)), n // 3),
            # most of a group within 1e-9 rad: crowded buckets take the merge sort
            "clustered": np.where(rng.random(n) < 0.7, rng.uniform(0, 1e-9, n), rng.uniform(-3, 3, n)),
        }[kind]
        np.testing.assert_array_equal(ring_order(groups, a), np.lexsort((a, groups)))


@pytest.mark.parametrize("kind", ["uniform", "log-spread", "few values", "all equal", "one ulp apart"])
def test_positive_median_is_numpys_median_bit_for_bit(kind):
    rng = np.random.default_rng(len(kind))
    for n in (1, 2, 3, 4, 5, 64, 4097, 34_000):
        x = {
            "uniform": rng.random(n) + 1e-12,
            "log-spread": np.exp(rng.normal(-6.0, 4.0, n)),
            # the two middle values often in different radix buckets, and at the extremes of the range
            "few values": rng.choice(np.array([5e-300, 0.003, 0.0031, 2.0, 1e300]), n),
            "all equal": np.full(n, 0.003),
            "one ulp apart": 0.003 + rng.integers(-3, 4, n) * np.spacing(0.003),
        }[kind]
        got = positive_median(x)
        assert np.float64(got).tobytes() == np.float64(np.median(x)).tobytes(), (kind, n)


def assert_tight_block_bounds(xyz, rows, pairs, point_box, pair_box):
    """Each block's row is the turn towards its first member and the exact bounds of its members in that frame:
    the points of a point block, the four control points of every pair of a pair block."""
    for box, members in (
        (point_box, [rows[b * 32 : (b + 1) * 32] for b in range(len(point_box))]),
        (pair_box, [np.stack([p[b * 32 : (b + 1) * 32] for p in pairs], 1).reshape(-1) for b in range(len(pair_box))]),
    ):
        assert len(box) == len(members)
        for row, idx in zip(box, members):
            x, y = xyz[idx[0], 0], xyz[idx[0], 1]
            r = np.sqrt(x * x + y * y)
            np.testing.assert_array_equal(row[:2], [x / r, y / r])
            c, s = row[0], row[1]
            q = np.stack([c * xyz[idx, 0] + s * xyz[idx, 1], c * xyz[idx, 1] - s * xyz[idx, 0], xyz[idx, 2]], 1)
            np.testing.assert_array_equal(row[2:5], q.min(axis=0))
            np.testing.assert_array_equal(row[5:8], q.max(axis=0))


def test_block_bounds_of_arbitrary_pairs():
    """The pair blocks grow a control point that a neighbouring pair shares once; pairs that share nothing, or
    share in other patterns (ring closures, an end standing in for a neighbour across a range jump), must still
    get the bounds of all four control points of every pair."""
    rng = np.random.default_rng(5)
    xyz = rng.normal(scale=20.0, size=(300, 3))
    rows = rng.permutation(300)
    i1 = np.sort(rng.choice(299, 150, replace=False))
    i2 = i1 + 1
    i0 = np.where(rng.random(150) < 0.3, i1, np.maximum(i1 - 1, 0))
    i3 = np.where(rng.random(150) < 0.3, i2, np.minimum(i2 + 1, 299))
    closes = rng.random(150) < 0.1  # a ring's first or last pair takes its neighbour from the other end
    i0[closes] = rng.integers(0, 300, closes.sum())
    for pairs in ((i0, i1, i2, i3), tuple(rng.integers(0, 300, (4, 77))), (i0[:1], i1[:1], i2[:1], i3[:1])):
        pairs = tuple(np.ascontiguousarray(p, dtype=np.int64) for p in pairs)
        assert_tight_block_bounds(xyz, rows, pairs, *block_bounds(xyz, rows, *pairs))


def test_points_in_boxes_by_strips_counts_every_point_that_passes():
    """The count buckets points into strips of x and tests only those a box's sphere meets: it must count
    exactly what testing every point gives, with ties in x, points on a line, empty inputs and a NaN box."""
    rng = np.random.default_rng(0)
    for trial in range(120):
        n, m = int(rng.integers(0, 2000)), int(rng.integers(0, 30))
        xyz = rng.normal(scale=rng.choice([0.5, 20.0, 80.0]), size=(n, 3))
        if trial % 7 == 0 and n:
            xyz[:, 0] = rng.choice([0.0, 1.0, 2.5], n)  # many points at the same x
        centres = rng.normal(scale=20.0, size=(m, 3))
        if m and n:
            centres[: m // 3] = xyz[rng.integers(0, n, m // 3)]  # boxes around points
        sizes = rng.uniform(0.1, 8.0, (m, 3))
        test = _box_test(box_corners(centres, sizes, rng.normal(size=(m, 4))).reshape(-1, 8, 3), sizes)
        if m > 2 and trial % 5 == 0:
            test[3][1] = np.nan  # a NaN sphere: every point goes to the box test
        rows = np.sort(rng.choice(n, int(rng.integers(0, n + 1)), replace=False)) if n else np.zeros(0, np.int64)
        rows = rows.astype(np.int64)
        p1, axes, sq, centre, radius = test
        want = np.zeros(m, dtype=np.int64)
        for b in range(m):
            d = xyz[rows] - centre[b]
            near = ~((d * d).sum(axis=1) > radius[b] * radius[b])
            proj = np.einsum("ej,nj->ne", axes[b], xyz[rows] - p1[b])
            want[b] = (near & ~((proj < 0.0) | (proj > sq[b])).any(axis=1)).sum()
        np.testing.assert_array_equal(count_points_in_boxes(xyz, *test, rows), want)


@pytest.mark.parametrize("mode", ["clip", "devkit"])
def test_box_kernels_give_the_numpy_box_geometry(mode):
    """The compiled box geometry (convert.box_kernels) against the numpy functions it replaces, for boxes in front
    of, behind, astride and beyond the cameras: the same quaternions, box tests, validity and culling flags, and
    the same bounds (bit for bit on the machine they were written on; here to 1e-12, since numpy's own sums may
    take another order on other SIMD hardware)."""
    rng = np.random.default_rng(3)
    for trial in range(40):
        f, m = 7, int(rng.integers(1, 60))
        R = quaternion_to_matrix(rng.normal(size=(f, 4)))
        t = rng.normal(scale=5.0, size=(f, 3))
        translation = rng.normal(scale=rng.choice([3.0, 30.0]), size=(m, 3))
        rotation = rng.normal(size=(m, 4))
        size = rng.uniform(0.2, 12.0, (m, 3))
        K = np.array([[rng.uniform(500, 1300), 0.0, 800.0], [0.0, rng.uniform(500, 1300), 450.0], [0.0, 0.0, 1.0]])
        Ks = np.stack([K * [[rng.uniform(0.5, 1.0)], [rng.uniform(0.5, 1.0)], [1.0]] for _ in range(f - 1)])
        widths, heights = rng.choice([800.0, 1600.0], f - 1), rng.choice([450.0, 900.0], f - 1)

        # the reference: numpy, frame by frame
        p = translation
        centers = np.stack(
            [(p[:, 0:1] * Ri[:, 0] + p[:, 1:2] * Ri[:, 1] + p[:, 2:3] * Ri[:, 2]) + ti for Ri, ti in zip(R, t)]
        )
        quats = np.stack([matrix_to_quaternion(Ri[None] @ quaternion_to_matrix(rotation)) for Ri in R])
        corners = np.stack([box_corners(c, size, q) for c, q in zip(centers, quats)])
        outline, valid, z = project_box_outline(corners[1:], Ks, mode)
        k = outline.shape[2]
        xyxy, ok = convex_bounds_in_image(
            outline.reshape(-1, k, 2), valid.reshape(-1, k), np.repeat(widths, m), np.repeat(heights, m)
        )
        ok = (ok & (xyxy[:, 2] > xyxy[:, 0]) & (xyxy[:, 3] > xyxy[:, 1])).reshape(f - 1, m)
        near_z = np.where(valid, z, np.inf).min(axis=2)

        got_centers, matrices = box_poses(translation, rotation, R, t)
        np.testing.assert_array_equal(got_centers, centers)
        got_quats, *test, points, got_valid = box_outlines(
            got_centers, (R[:, None] @ matrices[None]), size, 0.1, CLIP if mode == "clip" else DEVKIT
        )
        np.testing.assert_array_equal(got_quats, quats)
        for a, b in zip(test, _box_test(corners[0], size)):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)
        uvw = np.stack([pts @ Ki.T for pts, Ki in zip(points, Ks)])
        got_xyxy, got_ok, behind, got_near = box_bounds(
            uvw, got_valid, np.ascontiguousarray(points[..., 2]), widths, heights
        )
        np.testing.assert_array_equal(got_ok, ok)
        np.testing.assert_array_equal(behind, ~valid.any(axis=2))
        np.testing.assert_allclose(got_near, near_z, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(got_xyxy[got_ok], xyxy.reshape(f - 1, m, 4)[ok], rtol=1e-12, atol=1e-9)
        assert 0 < ok.sum() < ok.size or trial % 10  # both kept and missed boxes occur
    # a box seen edge-on, whose image is a vertical segment inside the frame: no area, so not ok
    flat = np.zeros((1, 1, 8, 3))
    flat[..., 0], flat[..., 1], flat[..., 2] = 100.0, np.linspace(10.0, 80.0, 8), 1.0
    xyxy, ok, behind, _ = box_bounds(
        flat, np.ones((1, 1, 8), np.bool_), np.ones((1, 1, 8)), np.array([160.0]), np.array([90.0])
    )
    assert not ok[0, 0] and not behind[0, 0] and xyxy[0, 0, 0] == xyxy[0, 0, 2] == 100.0


def test_measuring_every_seen_box_at_once_is_measuring_each_view():
    """`measure_seen_boxes` (one call a keyframe) gives, pair by pair, the counts and visible fractions of
    `count_points_in_boxes` and `visible_fractions` called per view, with views that see no box or no point."""
    from pointglip_data.convert.kernels import visible_fractions

    rng = np.random.default_rng(5)
    n, m, c, n_orig = 3000, 25, 6, 2000
    xyz = rng.normal(scale=15.0, size=(n, 3))
    sizes = rng.uniform(1.0, 10.0, (m, 3))
    test = _box_test(box_corners(xyz[rng.integers(0, n, m)], sizes, rng.normal(size=(m, 4))), sizes)
    indexes = tuple(np.sort(rng.choice(n, int(rng.integers(0, n)), replace=False)).astype(np.int64) for _ in range(c))
    uvs = tuple(rng.uniform(0, 200, (len(i), 2)) for i in indexes)
    depths = tuple(rng.uniform(1, 60, len(i)) for i in indexes)
    xyxy = np.sort(rng.uniform(0, 200, (c, m, 4)).reshape(c, m, 2, 2), axis=2).transpose(0, 1, 3, 2).reshape(c, m, 4)
    near_z = rng.uniform(1, 60, (c, m))
    seen = rng.random((c, m)) < 0.3
    seen[2] = False  # a view that sees no box
    camera, box = np.nonzero(seen)
    counts, fractions = measure_seen_boxes(xyz, *test, uvs, depths, indexes, n_orig, camera, box, xyxy, near_z, 0.5)
    for v in range(c):
        at = camera == v
        rows = indexes[v][indexes[v] < n_orig]
        b = box[at]
        np.testing.assert_array_equal(counts[at], count_points_in_boxes(xyz, *(a[b] for a in test), rows))
        ok = np.ones(len(b), dtype=np.bool_)
        np.testing.assert_array_equal(
            fractions[at], visible_fractions(uvs[v], depths[v], xyxy[v, b], near_z[v, b], 0.5, ok)
        )
    assert counts.sum() > 0 and 0 < fractions.mean() < 1


@pytest.mark.parametrize("columns", [3, 5, 6])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_clean_points_is_the_numpy_filter(columns, dtype):
    """`clean_points` keeps exactly the finite rows at range >= 0.1 m, as float64 in order, and reports whether
    column 4 is whole with its range, for nuScenes' five columns and others."""
    rng = np.random.default_rng(columns)
    raw = rng.normal(scale=5.0, size=(5000, columns)).astype(dtype)
    raw[rng.integers(0, 5000, 300)] *= 0.005  # near the origin: no return
    for bad in (np.nan, np.inf, -np.inf):
        raw[rng.integers(0, 5000, 40), rng.integers(0, columns, 40)] = bad
    if columns >= 5:
        raw[:, 4] = rng.integers(0, 32, 5000)
    keep = (np.linalg.norm(raw[:, :3].astype(np.float64), axis=1) >= 0.1) & np.isfinite(raw).all(axis=1)
    out, whole, lo, hi = clean_points(raw)
    np.testing.assert_array_equal(out, raw[keep].astype(np.float64))
    assert out.dtype == np.float64 and 0 < len(out) < len(raw)
    if columns >= 5:
        assert whole and (lo, hi) == (out[:, 4].min(), out[:, 4].max())
        raw[keep.argmax(), 4] = 2.5
        assert not clean_points(raw)[1]


def test_sensor_chain_gives_the_records_transforms_bit_for_bit(tiny_synth):
    """The chain computes the cameras' transforms as stacks: each must be the matrix the records' own functions
    give for that camera alone, bit for bit, for the dataset's poses and for poses drawn at random."""
    rng = np.random.default_rng(7)
    kf = next(iter(open_dataset(tiny_synth, "v1.0-synth").keyframes()))
    cameras = [kf.cameras[cam] for cam in CAMERAS]

    def shaken(data):  # the same record with a random ego pose
        q = rng.normal(size=4)
        pose = dataclasses.replace(data.ego_pose, rotation=q, translation=rng.normal(scale=500.0, size=3))
        return dataclasses.replace(data, ego_pose=pose)

    for src, dsts in ((kf.lidar, cameras), (shaken(kf.lidar), [shaken(d) for d in cameras])):
        chain = SensorChain(src, dsts)
        for dst in dsts:
            T, T_from_global = chain.to(dst)
            np.testing.assert_array_equal(T, transform_sensor_to_sensor(src, dst))
            np.testing.assert_array_equal(T_from_global, dst.T_sensor_from_global)
            lone = SensorChain(src).to(dst)  # not in the stack: computed when asked for
            np.testing.assert_array_equal(lone[0], T)
            np.testing.assert_array_equal(lone[1], T_from_global)
        np.testing.assert_array_equal(chain.T_src_from_global, src.T_sensor_from_global)


def test_block_culling_only_saves_work(tiny_synth):
    """The projection skips blocks of points and of gaps wholly outside a view; with blocks that nothing can
    rule out it must give the same points, bit for bit, for every camera and for cameras turned at random."""
    reader = open_dataset(tiny_synth, "v1.0-synth")
    config = ConvertConfig()
    rng = np.random.default_rng(0)
    for kf in list(reader.keyframes())[:2]:
        pts = prepare_points(reader.load_lidar(kf.lidar), config, kf.token)
        xyz = np.ascontiguousarray(pts[:, :3])
        plan, weights = _interpolation_plan(xyz, pts, config)
        assert np.array_equal(np.sort(plan.order), np.arange(len(xyz)))
        np.testing.assert_array_equal(plan.positions[plan.order], np.arange(len(xyz)))
        np.testing.assert_array_equal(plan.points, xyz[plan.order])
        pairs, point_box, pair_box = plan.pairs, plan.point_box, plan.pair_box
        consecutive = np.arange(len(xyz))
        assert_tight_block_bounds(plan.points, consecutive, pairs, point_box, pair_box)
        open_points = np.tile([1.0, 0.0, -1e6, -1e6, -1e6, 1e6, 1e6, 1e6], (len(point_box), 1))
        open_pairs = np.tile([1.0, 0.0, -1e6, -1e6, -1e6, 1e6, 1e6, 1e6], (len(pair_box), 1))
        chain = SensorChain(kf.lidar)
        culled = 0
        for cam in CAMERAS:
            width, height, K = output_camera(kf.cameras[cam], 1.0)
            T, _ = chain.to(kf.cameras[cam])
            turns = [T[:3, :3]] + [np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in range(2)]
            for R in turns:
                R = np.ascontiguousarray(R)
                t = np.ascontiguousarray(T[:3, 3])
                common = (plan.points, *pairs, weights, R, t, K, 1.0, width, height, 3.0, 3.0, 32.0, 256.0, 255.99)
                common = (*common, plan.positions)
                scratch = (np.empty(0), np.empty(0, dtype=np.int64))
                got = project_densify(*common, point_box, pair_box, *scratch)
                want = project_densify(*common, open_points, open_pairs, *scratch)
                for g, w in zip(got, want):
                    np.testing.assert_array_equal(g, w)
                H = _view_halfspaces(R, t, K, width, height, 3.0, 3.0, 1.0, 255.99)
                culled += sum(_box_outside(box, H, True) for box in pair_box)
        assert culled > 0  # blocks were skipped: the comparison tested the culling
        assert len(block_bounds(plan.points, consecutive, *pairs)[0]) == len(point_box)


def numpy_project_densify(points, i0, i1, i2, i3, W, R, t, K, min_depth, width, height, mx, my, uv_q, depth_q,
                          max_depth, positions):  # fmt: skip
    """`project_densify` in whole-array numpy: the same operations in the same order (so the same bits), with no
    blocks, no skipped pairs and no compiled code. The rows are numbered as the kernel numbers them."""

    def camera(i):  # control points -> camera frame, as `_to_camera`
        p = points[i]
        return [R[r, 0] * p[:, 0] + R[r, 1] * p[:, 1] + R[r, 2] * p[:, 2] + t[r] for r in range(3)]

    def emit(x, y, z, rows):  # as `_project_point`
        w = K[2, 0] * x + K[2, 1] * y + K[2, 2] * z
        uw = K[0, 0] * x + K[0, 1] * y + K[0, 2] * z
        vw = K[1, 0] * x + K[1, 1] * y + K[1, 2] * z
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = uw / w, vw / w
        keep = (min_depth <= z) & (z < max_depth) & ~(
            (uw < -mx * w) | (uw >= (width + mx) * w) | (vw < -my * w) | (vw >= (height + my) * w)
            | (u < -mx) | (u >= width + mx) | (v < -my) | (v >= height + my)
        )  # fmt: skip
        u, v, z = u[keep], v[keep], z[keep]
        return np.rint(u * uv_q) / uv_q, np.rint(v * uv_q) / uv_q, np.rint(z * depth_q) / depth_q, rows[keep]

    x, y, z = camera(positions)  # the original points in row order
    parts = [emit(x, y, z, np.arange(len(positions)))]
    ctrl = [camera(i) for i in (i0, i1, i2, i3)]
    k = W.shape[0]
    new = [
        sum((W[None, :, c] * ctrl[c][axis][:, None] for c in range(1, 4)), W[None, :, 0] * ctrl[0][axis][:, None])
        for axis in range(3)
    ]  # (pairs, k): pair-major, as the kernel numbers them
    rows = len(positions) + np.arange(len(i1))[:, None] * k + np.arange(k)[None, :]
    parts.append(emit(*(a.reshape(-1) for a in new), rows.reshape(-1)))
    u, v, d, idx = (np.concatenate(c) for c in zip(*parts))
    return np.stack([u, v], 1), d, idx


def test_projection_with_densification_is_its_numpy_statement(tiny_synth):
    """The compiled projection and densification (blocks, skipped pairs, the pairs' vectorised loop) give the
    points of `numpy_project_densify` bit for bit, for every camera, turned cameras and a wide margin."""
    reader = open_dataset(tiny_synth, "v1.0-synth")
    config = ConvertConfig()
    rng = np.random.default_rng(1)
    compared = 0
    for kf in list(reader.keyframes())[:2]:
        pts = prepare_points(reader.load_lidar(kf.lidar), config, kf.token)
        plan, weights = _interpolation_plan(np.ascontiguousarray(pts[:, :3]), pts, config)
        chain = SensorChain(kf.lidar)
        for cam in CAMERAS:
            width, height, K = output_camera(kf.cameras[cam], 1.0)
            T, _ = chain.to(kf.cameras[cam])
            for R, margin in ((T[:3, :3], 3.0), (np.linalg.qr(rng.normal(size=(3, 3)))[0], 40.0)):
                args = (plan.points, *plan.pairs, weights, np.ascontiguousarray(R), np.ascontiguousarray(T[:3, 3]), K,
                        1.0, width, height, margin, margin, 32.0, 256.0, 255.99, plan.positions)  # fmt: skip
                got = project_densify(*args, plan.point_box, plan.pair_box, np.empty(0), np.empty(0, dtype=np.int64))
                want = numpy_project_densify(*args)
                for g, w in zip(got, want):
                    np.testing.assert_array_equal(g, w)
                compared += len(want[1])
    assert compared > 100_000


@pytest.mark.parametrize("shape", [(1, 1), (7, 3), (37, 53), (225, 400)])
def test_png_writer_is_read_bit_exactly_by_opencv_and_pil(shape):
    rng = np.random.default_rng(sum(shape))
    depth = (rng.uniform(0, 300, shape) * (rng.random(shape) < 0.3)).astype(np.float32)
    depth[0, 0] = 255.99609375  # the largest value, and a saturated one
    if depth.size > 1:
        depth.flat[1] = 1000.0
    data = encode_depth_png(depth, {RENDER_KEY: "{}"})
    want = quantise_depth(depth)
    by_cv2 = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    by_pil = np.array(Image.open(io.BytesIO(data)))
    assert by_cv2.dtype == np.uint16 and by_cv2.shape == shape
    np.testing.assert_array_equal(by_cv2, want)
    np.testing.assert_array_equal(by_pil.astype(np.uint16), want)
    bgr = rng.integers(0, 256, shape + (3,), dtype=np.uint8)
    data8 = encode_png(bgr)
    np.testing.assert_array_equal(cv2.imdecode(np.frombuffer(data8, np.uint8), cv2.IMREAD_COLOR), bgr)
    np.testing.assert_array_equal(np.array(Image.open(io.BytesIO(data8)).convert("RGB"))[..., ::-1], bgr)


@pytest.mark.parametrize("mode", ["inverse", "linear", "turbo", "jet"])
def test_rendering_png_is_render_depth_of_the_16_bit_map(mode):
    rng = np.random.default_rng(3)
    depth = (rng.uniform(0.5, 120, (45, 80)) * (rng.random((45, 80)) < 0.4)).astype(np.float32)
    want = render_depth(decode_depth_png(encode_depth_png(depth)), mode, 2.0, 80.0)
    data = encode_rendering_png(depth, mode, 2.0, 80.0)
    got = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    np.testing.assert_array_equal(got, want)
    pil = Image.open(io.BytesIO(data))
    np.testing.assert_array_equal(np.array(pil.convert("RGB"))[..., ::-1], want)
    # the grey modes are written as one channel (its three are equal), the colormaps as RGB
    assert pil.mode == ("L" if mode in ("inverse", "linear") else "RGB")
    if pil.mode == "L":
        np.testing.assert_array_equal(want[..., 0], want[..., 2])
        np.testing.assert_array_equal(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED), want[..., 0])


@pytest.fixture(scope="module")
def three_ways(tiny_synth, tmp_path_factory):
    """tiny_synth converted with renderings written, without them, and as sparse points only."""
    outs = {}
    for name, cfg in {
        "png": ConvertConfig(scale=0.25, image_mode="turbo"),
        "none": ConvertConfig(scale=0.25, image_mode="turbo", renderings="none"),
        "sparse": ConvertConfig(scale=0.25, image_mode="turbo", format="sparse"),
    }.items():
        outs[name] = tmp_path_factory.mktemp(f"conv_{name}")
        convert_dataset(tiny_synth, "v1.0-synth", outs[name], cfg, splits=["all"])
    return outs


def test_detector_reads_the_same_images_without_renderings_and_from_sparse_files(three_ways):
    from pointglip_data.detector.data import ImageCache, load_coco

    sets = {name: load_coco(out / "coco_all.json") for name, out in three_ways.items()}
    assert not list((three_ways["none"] / "images").glob("*/*.png"))
    assert all("file_name" not in im for im in sets["sparse"].raw["images"])
    caches = {name: ImageCache(96) for name in sets}
    for a, b, c in zip(sets["png"].images, sets["none"].images, sets["sparse"].images):
        assert a.id == b.id == c.id
        written = cv2.imread(str(a.path), cv2.IMREAD_COLOR)
        np.testing.assert_array_equal(read_rendering(b.path), written)
        np.testing.assert_array_equal(read_rendering(c.path), written)
        for name, im in (("png", a), ("none", b), ("sparse", c)):
            np.testing.assert_array_equal(caches[name].get(im)[0], caches["png"].get(a)[0])


def test_grey_renderings_are_the_detector_input_rendered_from_the_depth_pngs(tiny_synth, tmp_path):
    """The default rendering is written as 8-bit grey; the detector reads it as the 3-channel image it renders from
    the 16-bit PNG when no rendering was written."""
    from pointglip_data.detector.data import ImageCache, load_coco

    outs = {}
    for name, renderings in (("png", "png"), ("none", "none")):
        outs[name] = tmp_path / name
        convert_dataset(tiny_synth, "v1.0-synth", outs[name], ConvertConfig(scale=0.25, renderings=renderings))
    written, rendered = (load_coco(outs[name] / "coco_train.json") for name in ("png", "none"))
    caches = ImageCache(96), ImageCache(96)
    assert written.images
    for a, b in zip(written.images, rendered.images):
        assert Image.open(a.path).mode == "L"
        np.testing.assert_array_equal(cv2.imread(str(a.path), cv2.IMREAD_COLOR), read_rendering(b.path))
        np.testing.assert_array_equal(caches[0].get(a)[0], caches[1].get(b)[0])


def test_sparse_is_lossless_and_format_1_still_loads(three_ways, tmp_path):
    out_png, out_sparse = three_ways["png"], three_ways["sparse"]
    coco = json.loads((out_png / "coco_all.json").read_text())
    for img in coco["images"][:6]:
        views = load_sparse(out_sparse / "sparse" / f"{img['sample_token']}.npz")
        depth = decode_depth_png((out_png / img["depth_file"]).read_bytes())
        np.testing.assert_array_equal(quantise_depth(views[img["camera"]].render()), quantise_depth(depth))
    # format 1: the plain arrays, stored
    views = load_sparse(out_sparse / "sparse" / f"{coco['images'][0]['sample_token']}.npz")
    arrays = {"meta": None}
    meta = {"format": FORMAT_1, "uv_scale": 32, "uv_offset": 2048, "depth_scale": 256, "size_x": 4, "size_y": 4}
    meta["splat"], meta["cameras"] = "weighted", {}
    for cam, v in views.items():
        meta["cameras"][cam] = {"width": v.width, "height": v.height, "intrinsic": v.intrinsic.tolist()}
        arrays[f"{cam}/u"] = (np.round(v.uv[:, 0] * 32) + 2048).astype(np.uint16)
        arrays[f"{cam}/v"] = (np.round(v.uv[:, 1] * 32) + 2048).astype(np.uint16)
        arrays[f"{cam}/depth"] = np.round(v.depth * 256).astype(np.uint16)
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(tmp_path / "v1.npz", **arrays)
    old = load_sparse(tmp_path / "v1.npz")
    for cam in CAMERAS:
        np.testing.assert_array_equal(old[cam].uv, views[cam].uv)
        np.testing.assert_array_equal(old[cam].depth, views[cam].depth)


def test_sparse_is_deterministic_and_at_full_resolution_smaller_than_the_depth_pngs(tiny_synth):
    reader = open_dataset(tiny_synth, "v1.0-synth")
    kf = next(iter(reader.keyframes()))
    res = process_keyframe(kf, reader.load_lidar(kf.lidar), ConvertConfig(), class_map("raw", reader.category_names))
    sparse = encode_sparse(res.views, 4, 4, "weighted")
    assert sparse == encode_sparse(res.views, 4, 4, "weighted")
    points = sum(len(v.depth) for v in res.views)
    assert len(sparse) < 3 * points  # 6 bytes a point before compression
    assert len(sparse) < sum(len(encode_depth_png(v.depth_map)) for v in res.views)
