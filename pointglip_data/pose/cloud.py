"""RGB-D frames from point clouds and back: an organized XYZRGB cloud (a Kinect / RealSense / stereo frame as PCL
or ROS store it) is an RGB-D image whose pixel (u, v) holds the point seen through it; its pinhole intrinsics are
recovered by least squares (u = fx x / z + cx, v = fy y / z + cy on the valid points).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pointglip_data.errors import PoseInputError, require
from pointglip_data.pose.checks import check_ply_magic, open3d_quiet
from pointglip_data.pose.pcd import PointCloud, read_pcd
from pointglip_data.pose.records import RGBDFrame, check_intrinsic

# A pinhole cloud fits to a small fraction of a pixel (float32 coordinates); beyond this it is not one.
MAX_PINHOLE_RESIDUAL_PX = 0.5
MIN_VALID_POINTS = 20


@dataclass(frozen=True)
class CloudIntrinsics:
    """Intrinsics recovered from an organized cloud: intrinsic (3, 3), the RMS and largest pixel residual of the
    fit over `points` valid points."""

    intrinsic: np.ndarray
    rms_px: float
    max_px: float
    points: int


def load_point_cloud(path: str | os.PathLike[str], require_color: bool = True) -> PointCloud:
    """A cloud from a PCD file (our reader) or a PLY file (Open3D; always unorganized); PoseInputError naming the
    file on a bad file or, with `require_color`, one without colours."""
    p = Path(path)
    if p.suffix.lower() != ".ply":
        return read_pcd(p, require_color)
    if not p.is_file():
        raise PoseInputError(f"{p}: point cloud not found" if not p.exists() else f"{p}: expected a file")

    check_ply_magic(p)
    o3d = require("open3d", "pose")
    with open3d_quiet():
        cloud = o3d.io.read_point_cloud(str(p), remove_nan_points=False, remove_infinite_points=False)
    points = np.asarray(cloud.points, dtype=np.float32)
    if len(points) == 0:
        raise PoseInputError(f"{p}: PLY file holds no points (element vertex with x y z)")
    if not cloud.has_colors():
        if require_color:
            raise PoseInputError(f"{p}: PLY vertex has no colour properties (expected red green blue)")
        colors = None
    else:
        colors = np.clip(np.rint(np.asarray(cloud.colors) * 255), 0, 255).astype(np.uint8)
    return PointCloud(points, colors, len(points), 1, np.array([0, 0, 0, 1, 0, 0, 0], dtype=np.float64))


def intrinsics_from_organized_cloud(cloud: PointCloud, where: str = "cloud") -> CloudIntrinsics:
    """Least-squares pinhole intrinsics of an organized cloud (no skew); PoseInputError naming `where` when the
    cloud is unorganized, has too few valid points, or is not a pinhole projection (RMS residual above
    MAX_PINHOLE_RESIDUAL_PX)."""
    if not cloud.organized:
        raise PoseInputError(
            f"{where}: the cloud is unorganized (HEIGHT 1, {cloud.width} points), so it has no pixel grid to "
            "recover intrinsics from; give --intrinsics"
        )
    pts = cloud.points.astype(np.float64)
    ok = cloud.valid & (pts[:, 2] > 0)
    if ok.sum() < MIN_VALID_POINTS:
        raise PoseInputError(f"{where}: only {int(ok.sum())} valid points (x y z finite, z > 0); all NaN?")
    idx = np.flatnonzero(ok)
    v, u = np.divmod(idx, cloud.width)
    a, b = pts[idx, 0] / pts[idx, 2], pts[idx, 1] / pts[idx, 2]
    ones = np.ones(len(idx))
    (fx, cx), *_ = np.linalg.lstsq(np.column_stack([a, ones]), u, rcond=None)
    (fy, cy), *_ = np.linalg.lstsq(np.column_stack([b, ones]), v, rcond=None)
    residual = np.hypot(fx * a + cx - u, fy * b + cy - v)
    rms, worst = float(np.sqrt(np.mean(residual**2))), float(residual.max())
    if not (fx > 0 and fy > 0) or rms > MAX_PINHOLE_RESIDUAL_PX:
        raise PoseInputError(
            f"{where}: the organized cloud is not a pinhole projection (fit fx {fx:.4g}, fy {fy:.4g}, RMS residual "
            f"{rms:.3g} px > {MAX_PINHOLE_RESIDUAL_PX} px); give --intrinsics with an image-like cloud"
        )
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return CloudIntrinsics(check_intrinsic(K, f"{where}: recovered intrinsics"), rms, worst, int(len(idx)))


def frame_from_organized_cloud(
    cloud: PointCloud, intrinsic: np.ndarray | None = None, where: str = "cloud"
) -> tuple[RGBDFrame, CloudIntrinsics | None]:
    """An RGB-D frame (depth = z, colour per pixel) from an organized cloud, with intrinsics recovered by least
    squares (returned with their residual) or the given `intrinsic`. An unorganized cloud needs `intrinsic`: its
    points are projected into an image of (2 cx + 1) x (2 cy + 1) pixels, the nearest point per pixel."""
    if cloud.colors is None:
        raise PoseInputError(f"{where}: the cloud has no colour field (expected rgb or rgba)")
    valid = cloud.valid & (np.nan_to_num(cloud.points[:, 2]) > 0)
    if valid.sum() < MIN_VALID_POINTS:
        raise PoseInputError(f"{where}: only {int(valid.sum())} valid points (x y z finite, z > 0); all NaN?")
    if not cloud.organized:
        if intrinsic is None:
            raise PoseInputError(
                f"{where}: an unorganized cloud (HEIGHT 1) cannot be a scene without --intrinsics (no pixel grid)"
            )
        return _project_unorganized(cloud, check_intrinsic(intrinsic, where), valid, where), None
    fit = None
    if intrinsic is None:
        fit = intrinsics_from_organized_cloud(cloud, where)
        K = fit.intrinsic
    else:
        K = check_intrinsic(intrinsic, where)
    h, w = cloud.height, cloud.width
    depth = np.where(valid, cloud.points[:, 2], 0.0).astype(np.float32).reshape(h, w)
    color = cloud.colors.reshape(h, w, 3)
    return RGBDFrame.checked(color, depth, K, where), fit


def _project_unorganized(cloud: PointCloud, K: np.ndarray, valid: np.ndarray, where: str) -> RGBDFrame:
    w, h = int(round(2 * K[0, 2] + 1)), int(round(2 * K[1, 2] + 1))
    pts = cloud.points[valid].astype(np.float64)
    uvw = pts @ K.T
    u = np.rint(uvw[:, 0] / uvw[:, 2]).astype(np.int64)
    v = np.rint(uvw[:, 1] / uvw[:, 2]).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    if inside.sum() < MIN_VALID_POINTS:
        raise PoseInputError(f"{where}: only {int(inside.sum())} points project into the {w}x{h} image")
    order = np.argsort(-pts[inside, 2], kind="stable")  # far first: the nearest point is written last
    flat = (v[inside] * w + u[inside])[order]
    depth = np.zeros(h * w, np.float32)
    color = np.zeros((h * w, 3), np.uint8)
    depth[flat] = pts[inside, 2][order]
    color[flat] = cloud.colors[valid][inside][order]
    return RGBDFrame.checked(color.reshape(h, w, 3), depth.reshape(h, w), K, where)


def organized_cloud_from_frame(frame: RGBDFrame) -> PointCloud:
    """The organized XYZRGB cloud of a frame (NaN where the depth has no reading), e.g. to write a rendered frame
    as a PCD."""
    h, w = frame.height, frame.width
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    z = frame.depth_m.astype(np.float64)
    K = frame.intrinsic
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    pts = np.stack([x * z, y * z, z], axis=-1).reshape(-1, 3)
    pts[~(z.reshape(-1) > 0)] = np.nan
    return PointCloud(
        pts.astype(np.float32),
        frame.color.reshape(-1, 3).copy(),
        w,
        h,
        np.array([0, 0, 0, 1, 0, 0, 0], dtype=np.float64),
    )
