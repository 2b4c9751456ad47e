"""Per-keyframe lift: 2D boxes of six cameras + the keyframe's lidar points -> oriented 3D boxes (ego frame).

Every step is batched over all the keyframe's detections: (detection, point) pairs from one box test per camera,
clustering of all frusta at once (connected components keyed by detection), segment reductions per cluster and
per detection, one rectangle search for all chosen clusters. No Python loop runs over points or detections.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pointglip_data.convert.keyframe import output_camera, project_to_camera
from pointglip_data.geometry.boxes2d import box_iou
from pointglip_data.geometry.clustering import voxel_connected_components
from pointglip_data.geometry.planes import PlaneFit, plane_distance, plane_height_at
from pointglip_data.geometry.rectangles import fit_rectangles
from pointglip_data.geometry.segments import group_order, group_quantile, group_reduce
from pointglip_data.geometry.transforms import apply_transform, invert_transform
from pointglip_data.lift.config import LiftConfig
from pointglip_data.nuscenes.records import Keyframe, transform_sensor_to_sensor


@dataclass(frozen=True, eq=False)
class FrustumPairs:
    """(detection, point) pairs: point `row` of the keyframe cloud projects inside detection `det`'s box."""

    det: np.ndarray  # (P,) int64
    row: np.ndarray  # (P,) int64, row of the (ego-frame) point cloud
    uv: np.ndarray  # (P, 2) float64 pixels at the convert resolution
    depth: np.ndarray  # (P,) float64, camera-frame z, metres


@dataclass(frozen=True, eq=False)
class EgoBoxes:
    """D boxes (one per detection; `ok` says which exist) in the ego frame of the keyframe's lidar."""

    ok: np.ndarray  # (D,) bool
    center: np.ndarray  # (D, 3)
    size_wlh: np.ndarray  # (D, 3)
    yaw: np.ndarray  # (D,) radians about ego +z
    quality: np.ndarray  # (D,) geometric quality term in [0, 1]
    num_points: np.ndarray  # (D,) points of the object's cluster (0 for a box from the prior alone)
    coverage: np.ndarray  # (D,) fraction of the box's grid cells with a cluster point
    from_prior: np.ndarray  # (D,) bool: no lidar point; depth from the box height and the prior height
    cluster_xy: np.ndarray  # (D, 2) bird's-eye centroid of the object's points (NaN without points)
    object_det: np.ndarray  # (S,) the object points as (detection, row of the cloud) pairs: what a refit needs
    object_row: np.ndarray  # (S,)


def frustum_pairs(
    points_lidar: np.ndarray,
    keep: np.ndarray,
    keyframe: Keyframe,
    camera: np.ndarray,
    xyxy: np.ndarray,
    scale: float,
    min_depth: float,
) -> FrustumPairs:
    """Pairs of every detection (camera (D,) index into the keyframe's cameras, xyxy (D, 4)) with the kept points (keep (N,) bool)
    of the keyframe cloud (N, 3) that lie in front of that camera and project inside the box."""
    dets, rows, uvs, depths = [], [], [], []
    kept = np.flatnonzero(keep)
    for c in np.unique(camera):
        data = list(keyframe.cameras.values())[c]
        _, _, K = output_camera(data, scale)
        T = transform_sensor_to_sensor(keyframe.lidar, data)
        uv, depth, index = project_to_camera(points_lidar, T, K, min_depth, candidates=kept)
        ids = np.flatnonzero(camera == c)
        b = xyxy[ids]
        inside = (
            (uv[None, :, 0] >= b[:, None, 0])
            & (uv[None, :, 0] <= b[:, None, 2])
            & (uv[None, :, 1] >= b[:, None, 1])
            & (uv[None, :, 1] <= b[:, None, 3])
        )  # (Dc, n)
        di, pi = np.nonzero(inside)
        dets.append(ids[di])
        rows.append(index[pi])
        uvs.append(uv[pi])
        depths.append(depth[pi])
    if not dets:
        return FrustumPairs(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0))
    return FrustumPairs(np.concatenate(dets), np.concatenate(rows), np.concatenate(uvs), np.concatenate(depths))


def choose_clusters(
    pairs: FrustumPairs,
    points_ego: np.ndarray,
    xyxy: np.ndarray,
    num_dets: int,
    config: LiftConfig,
    exclusive_group: np.ndarray | None = None,
    score: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cluster that best explains each box: selected (P,) bool over the pairs, coverage (D,), points (D,).

    Rule: clusters of one frustum are scored by coverage, the fraction of the box's coverage_grid^2 cells that hold
    at least one of their projected points; clusters with fewer than min_cluster_points points compete only when
    no cluster of that box has as many. Every cluster with coverage >= tie_ratio x the best one ties, and the
    nearest of the tied (smallest mean camera depth) wins: an occluder in front covers the box too, a wall behind it
    as well, and the object is the nearest thing that explains the box. Without clustering, all of a box's points
    are its cluster. With `exclusive_group` (D,) (one id per camera and class), a second pass makes the choice
    exclusive within each group: a point that several boxes of one camera and class chose belongs to the box its
    cluster covers best, and a box whose choice is mostly other boxes' points chooses again among its remaining
    clusters (an occluded car no longer takes the car in front of it); a box left with no cluster keeps its first
    choice. Boxes of different classes never compete: a detector's car and truck boxes on one object both keep it.
    """
    det = pairs.det
    if config.clustering and len(det):
        depth_q = group_quantile(pairs.depth, det, num_dets, 0.25)
        voxel = np.maximum(config.voxel_size, config.voxel_per_metre * np.nan_to_num(depth_q))
        labels, n_labels = voxel_connected_components(points_ego[pairs.row], voxel[det], groups=det)
    else:
        labels, n_labels = det.copy(), num_dets
    label_det = np.zeros(n_labels, dtype=np.int64)
    label_det[labels] = det
    g = config.coverage_grid
    box = xyxy[det]
    wh = np.maximum(box[:, 2:] - box[:, :2], 1e-9)
    cell = np.clip(np.floor(g * (pairs.uv - box[:, :2]) / wh), 0, g - 1).astype(np.int64)
    cells = np.unique(labels * (g * g) + cell[:, 0] * g + cell[:, 1])
    coverage = np.bincount(cells // (g * g), minlength=n_labels) / float(g * g)
    count = np.bincount(labels, minlength=n_labels)
    mean_depth = np.bincount(labels, weights=pairs.depth, minlength=n_labels) / np.maximum(count, 1)
    most = group_reduce(count, label_det, num_dets, "max", fill=0.0)
    eligible = (count > 0) & (count >= np.minimum(config.min_cluster_points, most[label_det]))
    chosen = _pick(eligible, coverage, mean_depth, label_det, num_dets, config.tie_ratio)
    if exclusive_group is not None and config.clustering and len(det):
        # ownership of each chosen (point, group): the box whose chosen cluster covers its box best
        cam = exclusive_group[det]
        mine = labels == chosen[det]
        key = pairs.row * (int(exclusive_group.max()) + 1) + cam
        cov_chosen = coverage[np.maximum(chosen[det], 0)]
        cand = np.flatnonzero(mine)
        rank = np.zeros(len(det)) if score is None else -score[det]
        order = cand[np.lexsort((det[cand], -cov_chosen[cand], rank[cand], key[cand]))]
        head = np.ones(len(order), dtype=bool)
        head[1:] = key[order][1:] != key[order][:-1]
        owned_keys, owner = key[order][head], det[order][head]
        at = np.minimum(np.searchsorted(owned_keys, key), max(len(owned_keys) - 1, 0))
        taken = np.zeros(len(det), dtype=bool)
        if len(owned_keys):
            other = owner[at]
            # two boxes over one object (a detector's car and truck, duplicates) do not compete; different objects do
            iou = box_iou(xyxy, xyxy)
            taken = (owned_keys[at] == key) & (other != det) & (iou[det, other] < config.duplicate_iou)
        taken_frac = np.bincount(labels, weights=taken, minlength=n_labels) / np.maximum(count, 1)
        again = _pick(eligible & (taken_frac <= 0.5), coverage, mean_depth, label_det, num_dets, config.tie_ratio)
        chosen = np.where(again >= 0, again, chosen)
    cov = np.zeros(num_dets)
    pts = np.zeros(num_dets, dtype=np.int64)
    has = chosen >= 0
    cov[has] = coverage[chosen[has]]
    pts[has] = count[chosen[has]]
    return labels == chosen[det], cov, pts


def _pick(
    eligible: np.ndarray,
    coverage: np.ndarray,
    mean_depth: np.ndarray,
    label_det: np.ndarray,
    num_dets: int,
    tie_ratio: float,
) -> np.ndarray:
    """Chosen label per detection (D,), -1 where none is eligible: the nearest of the clusters tied with the best."""
    best = group_reduce(np.where(eligible, coverage, -1.0), label_det, num_dets, "max", fill=-1.0)
    tied = eligible & (coverage >= tie_ratio * best[label_det])
    order = np.lexsort((mean_depth, ~tied, label_det))
    first = np.ones(len(order), dtype=bool)
    first[1:] = label_det[order][1:] != label_det[order][:-1]
    winners = order[first & tied[order]]
    chosen = np.full(num_dets, -1, dtype=np.int64)
    chosen[label_det[winners]] = winners
    return chosen


def fit_boxes(
    points_ego: np.ndarray,
    det: np.ndarray,
    num_dets: int,
    plane: PlaneFit | None,
    prior_wlh: np.ndarray,
    prior_known: np.ndarray,
    sensor_xy: np.ndarray,
    config: LiftConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Oriented boxes from each detection's object points (points_ego (S, 3), det (S,)): centre (D, 3), size
    (D, 3) w l h, yaw (D,), ok (D,). See docs/lift.md: L-shape rectangle, prior-matched sides, blended sizes,
    the far sides grown away from the sensor at sensor_xy (2,)."""
    order, starts, counts = group_order(det, num_dets)
    rank = np.arange(len(det)) - starts[det[order]]
    stride = np.maximum(1, -(-counts // config.max_fit_points))
    fit_rows = order[rank % stride[det[order]] == 0]
    rect = fit_rectangles(
        points_ego[fit_rows, :2], det[fit_rows], num_dets, criterion=config.fit_criterion, step_deg=config.fit_step_deg
    )
    ok = counts > 0
    ext = np.nan_to_num(rect.extent)
    z_top = group_reduce(points_ego[:, 2], det, num_dets, "max", fill=0.0)
    z_low = group_reduce(points_ego[:, 2], det, num_dets, "min", fill=0.0)
    if plane is not None:
        bottom = np.minimum(plane_height_at(np.nan_to_num(rect.center), plane.normal, plane.offset), z_low)
    else:
        bottom = z_low
    a = np.nan_to_num(rect.angle)
    e1 = np.column_stack([np.cos(a), np.sin(a)])
    e2 = np.column_stack([-np.sin(a), np.cos(a)])
    use_prior = prior_known & config.size_priors
    w_p, l_p, h_p = (np.nan_to_num(prior_wlh[:, i], nan=1.0) for i in range(3))
    # which rectangle side is the length: the assignment closer to the prior in log ratio (sides floored at 30% of
    # the prior: a partly seen side says little); without a prior, the longer side
    f = lambda m, p: np.abs(np.log(np.maximum(m, 0.3 * p) / p))
    first_is_length = np.where(
        use_prior,
        f(ext[:, 0], l_p) + f(ext[:, 1], w_p) <= f(ext[:, 0], w_p) + f(ext[:, 1], l_p),
        ext[:, 0] >= ext[:, 1],
    )
    u_len = np.where(first_is_length[:, None], e1, e2)
    u_wid = np.where(first_is_length[:, None], e2, e1)
    m_len = np.where(first_is_length, ext[:, 0], ext[:, 1])
    m_wid = np.where(first_is_length, ext[:, 1], ext[:, 0])
    m_h = np.maximum(z_top - bottom, 0.0)
    measured = np.column_stack([m_wid, m_len, m_h])
    prior = np.column_stack([w_p, l_p, h_p])
    wgt = config.prior_weight
    blended = np.minimum(np.maximum(measured, wgt * prior + (1 - wgt) * measured), config.max_prior_ratio * prior)
    size = np.where(use_prior[:, None], blended, measured)
    size = np.maximum(size, 0.1)
    center_xy = np.nan_to_num(rect.center)
    if config.size_priors:
        # only the near faces are seen: grow (or cut) each side on the far side, away from the sensor
        for u, i in ((u_len, 1), (u_wid, 0)):
            side = np.sign(np.einsum("ij,ij->i", center_xy - sensor_xy, u))
            side[side == 0] = 1.0
            center_xy = center_xy + (side * 0.5 * (size[:, i] - measured[:, i]))[:, None] * u
    center = np.column_stack([center_xy, bottom + 0.5 * size[:, 2]])
    yaw = np.arctan2(u_len[:, 1], u_len[:, 0])
    yaw = np.where(np.cos(yaw) < 0, yaw + np.pi, yaw)  # heading unknown: face the ego's forward direction
    yaw = np.arctan2(np.sin(yaw), np.cos(yaw))
    return center, size, yaw, ok


def prior_boxes(
    keyframe: Keyframe,
    camera: np.ndarray,
    xyxy: np.ndarray,
    depth: np.ndarray | None,
    prior_wlh: np.ndarray,
    scale: float,
    T_ego_from_global: np.ndarray,
) -> np.ndarray:
    """Box centres (D, 3), ego frame, on the ray through each 2D box's centre: at `depth` (D,) where given (the
    baseline's median frustum depth), else at the depth where the prior's height fills the box's height."""
    centers = np.zeros((len(camera), 3))
    for c in np.unique(camera):
        ids = np.flatnonzero(camera == c)
        data = list(keyframe.cameras.values())[c]
        _, _, K = output_camera(data, scale)
        b = xyxy[ids]
        u = 0.5 * (b[:, 0] + b[:, 2])
        v = 0.5 * (b[:, 1] + b[:, 3])
        if depth is None:
            z = K[1, 1] * prior_wlh[ids, 2] / np.maximum(b[:, 3] - b[:, 1], 1e-6)
        else:
            z = depth[ids]
        y = (v - K[1, 2]) / K[1, 1]
        x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
        cam = np.column_stack([x * z, y * z, z])
        T_ego_from_cam = T_ego_from_global @ data.T_global_from_sensor
        centers[ids] = apply_transform(T_ego_from_cam, cam)
    return centers


def lift_boxes(
    keyframe: Keyframe,
    points_lidar: np.ndarray,
    plane: PlaneFit | None,
    camera: np.ndarray,
    xyxy: np.ndarray,
    prior_wlh: np.ndarray,
    prior_known: np.ndarray,
    scale: float,
    min_depth: float,
    config: LiftConfig,
    class_id: np.ndarray | None = None,
    score_2d: np.ndarray | None = None,
) -> EgoBoxes:
    """The per-keyframe computation: one ego-frame box per detection (or `ok` False: no point and no prior).
    class_id (D,) int: the detections' classes, for the exclusive cluster choice (None: no exclusivity)."""
    D = len(camera)
    T_ego_from_lidar = keyframe.lidar.calibration.T_ego_from_sensor
    T_ego_from_global = invert_transform(keyframe.lidar.ego_pose.T_global_from_ego)
    points_ego = apply_transform(T_ego_from_lidar, points_lidar)
    keep = np.ones(len(points_ego), dtype=bool)
    if plane is not None:
        keep = plane_distance(points_ego, plane.normal, plane.offset) > config.ground_threshold
    pairs = frustum_pairs(points_lidar, keep, keyframe, camera, xyxy, scale, min_depth)
    n_frustum = np.bincount(pairs.det, minlength=D)
    if config.method == "baseline":
        med = group_quantile(pairs.depth, pairs.det, D, 0.5)
        has = n_frustum > 0
        center = prior_boxes(keyframe, camera, xyxy, np.where(has, med, np.nan), prior_wlh, scale, T_ego_from_global)
        size = np.where(prior_known[:, None], prior_wlh, 1.0)
        if plane is not None:
            center[:, 2] = plane_height_at(center[:, :2], plane.normal, plane.offset) + 0.5 * size[:, 2]
        sel = np.ones(len(pairs.det), dtype=bool)
        cov = _coverage(pairs, xyxy, D, config.coverage_grid)
        num = n_frustum
        yaw = np.zeros(D)
        ok = has & prior_known
    else:
        group = None
        if class_id is not None and len(camera) and config.exclusive:
            group = camera * (int(class_id.max()) + 1) + class_id if config.exclusive_per_class else camera.copy()
        sel, cov, num = choose_clusters(pairs, points_ego, xyxy, D, config, group, score_2d)
        sensor_xy = T_ego_from_lidar[:2, 3]
        center, size, yaw, ok = fit_boxes(
            points_ego[pairs.row[sel]], pairs.det[sel], D, plane, prior_wlh, prior_known, sensor_xy, config
        )
    quality = (0.5 + 0.5 * cov) * (1.0 - np.exp(-num / config.quality_points))
    obj = pairs.det[sel]
    cluster_xy = group_reduce(points_ego[pairs.row[sel], :2], obj, D, "mean")
    # no lidar point in the frustum: depth from the prior's height, a low quality
    from_prior = ~ok & prior_known & (n_frustum == 0 if config.method == "baseline" else num == 0)
    if from_prior.any():
        fb = prior_boxes(keyframe, camera, xyxy, None, prior_wlh, scale, T_ego_from_global)
        center = np.where(from_prior[:, None], fb, center)
        size = np.where(from_prior[:, None], prior_wlh, size)
        yaw = np.where(from_prior, 0.0, yaw)
        quality = np.where(from_prior, config.prior_quality, quality)
        ok = ok | from_prior
    if config.method == "baseline":
        obj_det, obj_row = np.zeros(0, np.int64), np.zeros(0, np.int64)
    else:
        obj_det, obj_row = obj, pairs.row[sel]
    return EgoBoxes(ok, center, size, yaw, quality, num * ~from_prior, cov, from_prior, cluster_xy, obj_det, obj_row)


def _coverage(pairs: FrustumPairs, xyxy: np.ndarray, num_dets: int, g: int) -> np.ndarray:
    box = xyxy[pairs.det]
    wh = np.maximum(box[:, 2:] - box[:, :2], 1e-9)
    cell = np.clip(np.floor(g * (pairs.uv - box[:, :2]) / wh), 0, g - 1).astype(np.int64)
    cells = np.unique(pairs.det * (g * g) + cell[:, 0] * g + cell[:, 1])
    return np.bincount(cells // (g * g), minlength=num_dets) / float(g * g)
