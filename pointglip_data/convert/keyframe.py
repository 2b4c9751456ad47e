"""One keyframe, in memory: six camera-view depth maps and the 2D boxes they show (no file I/O here).

`process_keyframe(keyframe, points, config, classes)` is the whole computation: points -> densified points ->
per camera: projection, splat, 2D boxes, occlusion culling -> a `KeyframeResult`. The pipeline module writes it.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pointglip_data.convert.box_kernels import CLIP, DEVKIT, box_bounds, box_outlines, box_poses
from pointglip_data.convert.classes import ClassMap
from pointglip_data.convert.config import ConvertConfig
from pointglip_data.convert.densify import (
    RingPlan,
    cap_points,
    catmull_rom_weights,
    densify_rings,
    drop_invalid,
    ring_column_usable,
    ring_neighbours,
    rings_from_elevation,
)
from pointglip_data.convert.kernels import (
    TABLE_MAX,
    accumulator_size,
    clean_points,
    clear_tiles_not_in,
    measure_seen_boxes,
    no_table,
    project_densify_splat_into,
    stream_aligned_zeros,
    tiles_size,
    weight_table,
)
from pointglip_data.convert.splat import MODES
from pointglip_data.errors import DatasetFormatError
from pointglip_data.geometry.boxes2d import Z_NEAR
from pointglip_data.geometry.transforms import (
    apply_matrix,
    apply_transform,
    invert_transform,
    make_transform,
)
from pointglip_data.nuscenes.records import Keyframe, SensorData

UV_STEP = 1.0 / 32.0  # projected points are kept on a 1/32 px grid and depths on 1/256 m, so the sparse format
DEPTH_STEP = 1.0 / 256.0  # (uint16) is lossless and renders exactly the maps the PNG path writes
MAX_DEPTH = 255.99  # the 16-bit PNG's range at 1/256 m
CULL_REASONS = ("behind_camera", "outside_image", "occluded", "too_few_points")
OUTLINE_MODES = {"clip": CLIP, "devkit": DEVKIT}  # --box-mode -> box_kernels' outline mode


@dataclass(frozen=True, eq=False)
class CameraView:
    """One camera of a keyframe at the output resolution."""

    camera: str
    data: SensorData
    width: int
    height: int
    intrinsic: np.ndarray  # (3, 3) float64, scaled to the output resolution
    uv: np.ndarray  # (n, 2) float64 pixels of the densified points in view (on the 1/32 px grid)
    depth: np.ndarray  # (n,) float64 metres (on the 1/256 m grid)
    depth_map: np.ndarray  # (height, width) float32 metres, 0 = no return
    # (T,) int32 row tiles of TILE px (row * ceil(width / TILE) + tile) outside which depth_map is 0; None: unknown
    tiles: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class Box2D:
    """A kept 2D box of one annotation in one camera, with what culling measured."""

    camera: str
    annotation: int  # row in the keyframe's Annotations
    class_index: int  # 0-based
    xyxy: np.ndarray  # (4,) float64 pixels at the output resolution
    visible_fraction: float
    num_points: int
    depth: float  # box centre depth in the camera, metres
    center_2d: np.ndarray  # (2,) projected box centre, pixels
    box3d_cam: np.ndarray  # (10,) centre x y z, size w l h, rotation w x y z, camera frame


@dataclass(frozen=True, eq=False)
class KeyframeResult:
    keyframe: Keyframe
    views: list[CameraView]
    boxes2d: list[Box2D]
    boxes3d: np.ndarray  # (M, 11) lidar frame: centre xyz, size wlh, quaternion wxyz, class id (1-based)
    annotation_rows: np.ndarray  # (M,) annotation row of each 3D box
    culled: dict[str, int]
    # per (camera, annotation) in view: (camera, annotation row, kept, estimated fraction) for culling scores
    decisions: list[tuple[str, int, bool, float]] = field(default_factory=list)


def prepare_points(raw: np.ndarray, config: ConvertConfig, key: str) -> np.ndarray:
    """Sweep points (N, C>=5) -> cleaned, capped, with a ring column; float64 (N', C)."""
    if raw.ndim == 2 and raw.shape[1] >= 5 and raw.dtype in (np.float32, np.float64):
        # one compiled pass: drop_invalid, the float64 copy and the ring column's statistics
        cleaned, whole, lo, hi = clean_points(raw)
        pts = cap_points(cleaned, config.max_points, config.seed, key)
        usable = bool(whole and lo >= 0 and hi > lo) if pts is cleaned else ring_column_usable(pts)
    else:
        pts = cap_points(drop_invalid(np.asarray(raw, dtype=np.float64)), config.max_points, config.seed, key)
        usable = ring_column_usable(pts)
    use_column = config.rings == "column" or (config.rings == "auto" and usable)
    if config.rings == "column" and not usable:
        raise DatasetFormatError(f"sample {key}: --rings column, but the lidar data has no usable ring column")
    if not use_column:
        pts = pts.copy()
        pts[:, 4] = rings_from_elevation(pts[:, :3], config.num_rings)
    return pts


def ring_groups(points: np.ndarray) -> np.ndarray:
    """One integer per ring of each sweep: the ring column, plus 1024 x the sweep index (column 5) if present."""
    groups = points[:, 4].astype(np.int64)
    if points.shape[1] > 5:
        groups = groups + 1024 * points[:, 5].astype(np.int64)
    return groups


def densify(points: np.ndarray, config: ConvertConfig) -> np.ndarray:
    """Densified points (original rows first): interpolation within each ring of each sweep (column 5, if any)."""
    return densify_rings(points, ring_groups(points), config.interp_points, config.max_gap)


def output_camera(data: SensorData, scale: float) -> tuple[int, int, np.ndarray]:
    """Output width, height and intrinsic (3, 3) of a camera at resolution `scale`."""
    width = max(1, int(round(data.width * scale)))
    height = max(1, int(round(data.height * scale)))
    K = data.intrinsic.copy()
    K[0] *= width / data.width
    K[1] *= height / data.height
    return width, height, K


def project_to_camera(
    points_lidar: np.ndarray,
    T_cam_from_lidar: np.ndarray,
    intrinsic: np.ndarray,
    min_depth: float,
    candidates: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points (N, 3), lidar frame -> pixel uv (n, 2), depth (n,) and row index (n,) of points with depth >= min_depth.

    Same arithmetic as the devkit's map_pointcloud_to_image (rotate, translate through the chain, divide by z).
    `candidates` (row indices) restricts the work to points that can be in view (see `view_candidates`).
    """
    rows = np.arange(len(points_lidar)) if candidates is None else candidates
    sub = points_lidar[rows]
    R, t = T_cam_from_lidar[:3, :3], T_cam_from_lidar[:3, 3]
    zc = R[2, 0] * sub[:, 0] + R[2, 1] * sub[:, 1] + R[2, 2] * sub[:, 2] + t[2]
    keep = np.flatnonzero(zc >= min_depth)
    front = rows[keep]
    pc = apply_transform(T_cam_from_lidar, sub[keep])
    proj = apply_matrix(intrinsic, pc)
    uv = proj[:, :2] / proj[:, 2:3]
    return uv, pc[:, 2], front


_CALIBRATIONS: dict[
    str, tuple[np.ndarray, ...]
] = {}  # token -> T_ego_from_sensor, its inverse, the rotation and translation they came from


def _calibration(data: SensorData) -> tuple[np.ndarray, np.ndarray]:
    c = data.calibration
    hit = _CALIBRATIONS.get(c.token)
    if hit is None or not np.array_equal(hit[2], c.rotation) or not np.array_equal(hit[3], c.translation):
        T = c.T_ego_from_sensor
        hit = _CALIBRATIONS[c.token] = (T, invert_transform(T), c.rotation.copy(), c.translation.copy())
    return hit[0], hit[1]


class SensorChain:
    """The transforms of one keyframe's lidar to its cameras, each pose and calibration matrix built once.

    `to(camera)` gives `transform_sensor_to_sensor(src, camera)` and `camera.T_sensor_from_global` with the same
    operations in the same order (so the same bits), without rebuilding the shared matrices for every camera:
    calibrations are shared by every keyframe of a scene. The cameras `dsts` are computed together, as stacks
    (numpy applies the same element-wise operations and the same 4x4 product to each matrix of a stack, so the
    bits are those of one camera at a time); any other camera is computed when asked for."""

    def __init__(self, src: SensorData, dsts: Sequence[SensorData] = ()) -> None:
        self._src = src
        C, _ = _calibration(src)
        poses = [src.ego_pose, *(d.ego_pose for d in dsts)]
        # EgoPose.T_global_from_ego of every pose, as one stack
        Es = make_transform(np.stack([p.rotation for p in poses]), np.stack([p.translation for p in poses]))
        E = Es[0]
        self.T_src_from_global = invert_transform(E @ C)
        self._to: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        if dsts:
            calibrations = [_calibration(d) for d in dsts]
            Cd = np.stack([c for c, _ in calibrations])
            Cd_inv = np.stack([c for _, c in calibrations])
            Ed = Es[1:]
            T = Cd_inv @ invert_transform(Ed) @ E @ C
            T_from_global = invert_transform(Ed @ Cd)
            self._to = {d.token: (T[i], T_from_global[i]) for i, d in enumerate(dsts)}

    def to(self, dst: SensorData) -> tuple[np.ndarray, np.ndarray]:
        """(T_dst_from_src, T_dst_from_global), 4x4 float64."""
        hit = self._to.get(dst.token)
        if hit is None:  # a camera not given at construction: a stack of one, the same arithmetic
            hit = self._to[dst.token] = SensorChain(self._src, [dst])._to[dst.token]
        return hit


class DepthBuffers:
    """Reusable depth-map memory for a sequence of keyframes (one process converting many).

    A fresh 1600x900 map costs about a millisecond of page faults when first written, and clearing one costs
    ~0.7 ms of memory traffic; a map covers ~10 % of its pixels, so each camera's map is reused and cleared only
    in the row tiles the previous keyframe wrote and this one did not (the splat writes its tiles whole), and one
    band accumulator per size is kept zero by the splat. The maps of a result made with buffers, and its views'
    points (uv, depth), are only valid, and must be left unmodified, until the next call that uses the same
    buffers.
    """

    def __init__(self) -> None:
        self._maps: dict[str, np.ndarray] = {}
        self._written: dict[str, np.ndarray] = {}
        self._acc: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._work: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._tables: dict[tuple[int, int], np.ndarray] = {}

    def depth_map(self, camera: str, height: int, width: int) -> np.ndarray:
        """(height, width) float32 map for `camera`: zero except in the row tiles the previous keyframe wrote,
        which the splat overwrites in full or `written` clears."""
        m = self._maps.get(camera)
        if m is None or m.shape != (height, width):
            m = self._maps[camera] = stream_aligned_zeros(height, width)
            self._written.pop(camera, None)
        return m

    def written(self, camera: str, tiles: np.ndarray) -> None:
        """Record the row tiles the splat wrote into `camera`'s map (`splat_into`'s list) and clear the previous
        keyframe's tiles it did not write: the map is then zero outside `tiles`. Consecutive keyframes light mostly
        the same tiles, so this clears a fraction of what clearing every written tile first would."""
        m = self._maps[camera]
        previous = self._written.get(camera)
        if previous is not None:
            clear_tiles_not_in(m.reshape(-1), previous, tiles, m.shape[1])
        self._written[camera] = tiles

    def weight_table(self, sx: int, sy: int) -> np.ndarray:
        """`kernels.weight_table(sx, sy)` (the splat's weights), made once, or none (an empty array) for windows
        too large for one; not to be modified."""
        table = self._tables.get((sx, sy))
        if table is None:
            big = sx * sy > TABLE_MAX
            table = no_table() if big else weight_table(sx, sy)
            self._tables[(sx, sy)] = table
        return table

    def working_memory(self, camera: str, n: int, cap: int) -> tuple[np.ndarray, np.ndarray]:
        """float64 (>= 4 n + 3 cap) and int64 (>= cap) memory for `project_densify` into `camera` (n points, cap
        outputs): its scratch, and where it leaves the view's points (so they are not copied out)."""
        f, i = self._work.get(camera, (np.empty(0), np.empty(0, dtype=np.int64)))
        if len(f) < 4 * n + 3 * cap or len(i) < cap:
            f, i = np.empty(int(1.25 * (4 * n + 3 * cap))), np.empty(int(1.25 * cap), dtype=np.int64)
            self._work[camera] = (f, i)
        return f, i

    def accumulator(self, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        """`splat_into`'s float32 zeros (weight, weighted depth per pixel of a band of rows; the splat leaves it
        zero) and int32 scratch for the row tiles it writes."""
        a = self._acc.get((width, height))
        if a is None:
            a = self._acc[(width, height)] = (
                np.zeros(accumulator_size(width, height), dtype=np.float32),
                np.empty(tiles_size(width, height), dtype=np.int32),
            )
        return a


def process_keyframe(
    keyframe: Keyframe,
    points: np.ndarray,
    config: ConvertConfig,
    classes: ClassMap,
    buffers: DepthBuffers | None = None,
) -> KeyframeResult:
    """The whole per-keyframe computation.

    points: (N, 5) x, y, z, intensity, ring in the keyframe's lidar frame, or (N, 6) with a sweep index column
    when several sweeps are aggregated. `buffers` lets a loop reuse depth-map memory (see DepthBuffers).
    """
    buffers = buffers or DepthBuffers()
    pts = prepare_points(points, config, keyframe.token)
    if len(pts) == 0:
        raise DatasetFormatError(f"{keyframe.path(keyframe.lidar)}: empty lidar sweep (sample {keyframe.token})")
    xyz = np.ascontiguousarray(pts[:, :3])
    plan, weights = _interpolation_plan(xyz, pts, config)
    ann = keyframe.annotations
    cls = np.array([classes.class_index(c) for c in ann.category_names], dtype=np.int64)
    converted = np.flatnonzero(cls >= 0)
    cameras = tuple(keyframe.cameras)  # the rig's cameras in order (nuScenes: CAMERAS)
    chain = SensorChain(keyframe.lidar, [keyframe.cameras[cam] for cam in cameras])
    rendered = [_render_view(cam, keyframe.cameras[cam], plan, weights, chain, config, buffers) for cam in cameras]
    views = [view for view, _, _ in rendered]
    boxes, images = _box_geometry(
        ann.translation[converted], ann.size[converted], ann.rotation[converted], chain.T_src_from_global,
        [T for _, T, _ in rendered], views, config,
    )  # fmt: skip
    boxes3d = np.concatenate(
        [boxes.centers, boxes.sizes, boxes.rotations, (cls[converted] + 1)[:, None].astype(np.float64)], axis=1
    )
    culled = dict.fromkeys(CULL_REASONS, 0)
    if images is None:  # no annotation of the converted classes
        return KeyframeResult(keyframe, views, [], boxes3d, converted, culled, [])
    seen = _measure_boxes(views, images, boxes, xyz, [index for _, _, index in rendered], len(pts), config, culled)
    rows = converted[seen.box]
    cams = [cameras[c] for c in seen.camera.tolist()]
    decisions = list(zip(cams, rows.tolist(), seen.kept.tolist(), seen.fractions.tolist()))
    boxes2d = _kept_boxes(cams, seen, images, rows, cls, np.stack([v.intrinsic for v in views]), boxes.sizes)
    return KeyframeResult(keyframe, views, boxes2d, boxes3d, converted, culled, decisions)


def _interpolation_plan(xyz: np.ndarray, pts: np.ndarray, config: ConvertConfig) -> tuple[RingPlan, np.ndarray]:
    """(the points in ring order with the gaps to interpolate (`RingPlan`), Catmull-Rom weights (k, 4)); the
    points in their own order and no gaps if k = 0. `xyz`: pts[:, :3], contiguous."""
    k = config.interp_points
    if k == 0:
        return RingPlan.unsorted(xyz), np.zeros((0, 4))
    return ring_neighbours(xyz, ring_groups(pts), config.max_gap), _weights(k)


@functools.lru_cache(maxsize=8)
def _weights(k: int) -> np.ndarray:
    """`catmull_rom_weights(k)`, made once; not to be modified (left writeable: the compiled projection would
    otherwise be compiled once more, for a read-only array type)."""
    return catmull_rom_weights(k)


@dataclass(frozen=True, eq=False)
class _LidarBoxes:
    """The converted annotations' boxes in the keyframe's lidar frame, with what every camera reuses."""

    centers: np.ndarray  # (M, 3) lidar frame
    sizes: np.ndarray  # (M, 3) w l h
    rotations: np.ndarray  # (M, 4) quaternion wxyz, lidar frame
    test: tuple[np.ndarray, ...]  # `_box_test` of the lidar-frame boxes


def _render_view(
    cam: str,
    data: SensorData,
    plan: RingPlan,
    weights: np.ndarray,
    chain: SensorChain,
    config: ConvertConfig,
    buffers: DepthBuffers,
) -> tuple[CameraView, np.ndarray, np.ndarray]:
    """Project, densify and splat the lidar points of `plan` (in ring order, with the gaps to interpolate with
    `weights`) into camera `cam`.

    Returns (the view, T_cam_from_global (4, 4), the point row of each projected point (n,): rows >= N are
    interpolated points).
    """
    width, height, K = output_camera(data, config.scale)
    T, T_cam_from_global = chain.to(data)
    depth_map = buffers.depth_map(cam, height, width)
    acc, tiles = buffers.accumulator(width, height)
    n = len(plan.points)
    work = buffers.working_memory(cam, n, n + len(weights) * len(plan.pairs[1]))
    uv, depth, index, n_tiles = project_densify_splat_into(
        plan.points, *plan.pairs, weights, np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]), K,
        config.min_depth, width, height, config.size_x / 2 + 1, config.size_y / 2 + 1, config.size_x, config.size_y,
        MODES[config.splat], 1.0 / UV_STEP, 1.0 / DEPTH_STEP, MAX_DEPTH, plan.positions, plan.point_box,
        plan.pair_box, acc, tiles, depth_map.reshape(-1), buffers.weight_table(config.size_x, config.size_y), *work,
    )  # fmt: skip
    written = tiles[:n_tiles].copy()
    buffers.written(cam, written)
    return CameraView(cam, data, width, height, K, uv, depth, depth_map, written), T_cam_from_global, index


@dataclass(frozen=True, eq=False)
class _BoxImages:
    """The converted boxes (M) in every camera (C), before measuring: camera-frame poses and their images."""

    centers: np.ndarray  # (C, M, 3) camera frame
    rotations: np.ndarray  # (C, M, 4) quaternion wxyz, camera frame
    xyxy: np.ndarray  # (C, M, 4) pixels, image-clipped bounds
    ok: np.ndarray  # (C, M) bool: the image meets the frame with a positive area
    behind: np.ndarray  # (C, M) bool: no part of the box is in front of the camera
    near_z: np.ndarray  # (C, M) nearest depth of the box's clipped outline (inf where behind)


def _box_geometry(
    translation: np.ndarray,
    size: np.ndarray,
    rotation: np.ndarray,
    T_lidar_from_global: np.ndarray,
    T_cam_from_global: list[np.ndarray],
    views: list[CameraView],
    config: ConvertConfig,
) -> tuple[_LidarBoxes, _BoxImages | None]:
    """Global boxes (M, 3) centres, (M, 3) sizes, (M, 4) quaternions -> the keyframe's lidar frame, and their
    projections into every view (None if M = 0).

    Boxes go global -> camera through each camera's own ego pose (the devkit / mmdetection3d recipe). The lidar
    frame and the cameras go through the compiled kernels of `box_kernels` together; the products that go through
    matmul stay numpy's, so every value is the one the numpy geometry computes frame by frame, bit for bit."""
    m = len(translation)
    if m == 0:
        return _LidarBoxes(np.zeros((0, 3)), size, np.zeros((0, 4)), _box_test(np.zeros((0, 8, 3)), size)), None
    frames = [T_lidar_from_global, *T_cam_from_global]
    R = np.stack([T[:3, :3] for T in frames])  # (F, 3, 3): the lidar frame, then the cameras
    t = np.stack([T[:3, 3] for T in frames])
    centers, R_boxes = box_poses(translation, rotation, R, t)
    f = len(frames)
    # R_frame @ R_box through numpy's matmul, as the reference does (the kernels do the element-wise rest)
    matrices = (R[:, None] @ R_boxes[None]).reshape(f, m, 3, 3)
    rotations, *test, points, valid = box_outlines(centers, matrices, size, Z_NEAR, OUTLINE_MODES[config.box_mode])
    lidar = _LidarBoxes(centers[0], size, rotations[0], tuple(test))
    uvw = np.stack([p @ v.intrinsic.T for p, v in zip(points, views)])  # project_box_outline's product
    xyxy, ok, behind, near_z = box_bounds(
        uvw, valid, np.ascontiguousarray(points[..., 2]), np.array([float(v.width) for v in views]),
        np.array([float(v.height) for v in views]),
    )  # fmt: skip
    return lidar, _BoxImages(centers[1:], rotations[1:], xyxy, ok, behind, near_z)


@dataclass(frozen=True, eq=False)
class _SeenBoxes:
    """The (camera, box) pairs whose image meets the frame, in camera order, and what was measured of each."""

    camera: np.ndarray  # (S,) camera index (into the keyframe's cameras)
    box: np.ndarray  # (S,) row into the M converted boxes
    counts: np.ndarray  # (S,) lidar points in the box that are in the camera's view
    fractions: np.ndarray  # (S,) estimated visible fraction
    kept: np.ndarray  # (S,) bool: passes --min-visibility and --min-points


def _measure_boxes(
    views: list[CameraView],
    images: _BoxImages,
    boxes: _LidarBoxes,
    xyz: np.ndarray,
    indexes: list[np.ndarray],
    n_orig: int,
    config: ConvertConfig,
    culled: dict[str, int],
) -> _SeenBoxes:
    """Measure and cull the boxes seen in each view (`images`); add each culled box to its reason in `culled`.

    `indexes`: per view, the point row of each of its projected points; rows below `n_orig` are original (not
    interpolated) points, and only those are counted in boxes."""
    culled["behind_camera"] += int(images.behind.sum())
    culled["outside_image"] += int((~images.behind & ~images.ok).sum())
    camera, box = np.nonzero(images.ok)  # only boxes whose image meets the frame are measured
    # `indexes` ascend (the kept original rows, then the new points' rows, which are >= n_orig)
    count, fraction = measure_seen_boxes(
        xyz, *boxes.test, tuple(v.uv for v in views), tuple(v.depth for v in views), tuple(indexes), n_orig,
        camera, box, images.xyxy, images.near_z, config.occlusion_margin,
    )  # fmt: skip
    kept = (fraction >= config.min_visibility) & (count >= config.min_points)
    occluded = fraction < config.min_visibility
    culled["occluded"] += int(occluded.sum())
    culled["too_few_points"] += int((~occluded & (count < config.min_points)).sum())
    return _SeenBoxes(camera, box, count, fraction, kept)


def _kept_boxes(
    cams: list[str],
    seen: _SeenBoxes,
    images: _BoxImages,
    rows: np.ndarray,
    cls: np.ndarray,
    intrinsics: np.ndarray,
    sizes: np.ndarray,
) -> list[Box2D]:
    """A Box2D for each kept one of the `seen` boxes (`cams`: the camera name of each; `rows`: its annotation
    row; `intrinsics`: (C, 3, 3) of the views)."""
    kept = np.flatnonzero(seen.kept)
    if len(kept) == 0:
        return []
    c, j = seen.camera[kept], seen.box[kept]
    centers = images.centers[c, j]
    K = intrinsics[c]
    # apply_matrix(K of each box's camera, centre): the same element-wise operations, one intrinsic per row
    proj_c = centers[:, 0:1] * K[:, :, 0] + centers[:, 1:2] * K[:, :, 1] + centers[:, 2:3] * K[:, :, 2]
    front = proj_c[:, 2] > 0
    centers_2d = np.full((len(j), 2), np.nan)
    centers_2d[front] = proj_c[front, :2] / proj_c[front, 2:3]
    boxes3d_cam = np.concatenate([centers, sizes[j], images.rotations[c, j]], axis=1)
    xyxy = images.xyxy[c, j]
    return [
        Box2D(
            camera=cams[s],
            annotation=row,
            class_index=int(cls[row]),
            xyxy=xyxy[n],
            visible_fraction=fraction,
            num_points=count,
            depth=depth,
            center_2d=centers_2d[n],
            box3d_cam=boxes3d_cam[n],
        )
        for n, (s, row, fraction, count, depth) in enumerate(
            zip(
                kept.tolist(),
                rows[kept].tolist(),
                seen.fractions[kept].tolist(),
                seen.counts[kept].tolist(),
                centers[:, 2].tolist(),
            )
        )
    ]


def _box_test(corners: np.ndarray, sizes: np.ndarray) -> tuple[np.ndarray, ...]:
    """The devkit's points-in-box test data for boxes with corners (M, 8, 3) (`box_corners`) and sizes (M, 3):
    corner 0, edge vectors, squared lengths, bounding sphere."""
    p1 = corners[:, 0]
    axes = np.stack([corners[:, 4] - p1, corners[:, 1] - p1, corners[:, 3] - p1], axis=1)
    sq = np.einsum("mij,mij->mi", axes, axes)
    radius = 0.5 * np.linalg.norm(sizes.reshape(-1, 3), axis=1) + 1e-6
    return (
        np.ascontiguousarray(p1),
        np.ascontiguousarray(axes),
        np.ascontiguousarray(sq),
        np.ascontiguousarray(corners.mean(axis=1)),
        radius,
    )
