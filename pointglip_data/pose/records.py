"""Records of the pose stage: an RGB-D frame, a template, a segment and a pose estimate (frozen dataclasses).

Frames in names: `*_cam` is the camera frame (x right, y down, z forward, metres), `*_obj` the template's object
frame; `T_cam_from_obj` maps object coordinates into the camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from pointglip_data.errors import PoseInputError


@dataclass(frozen=True)
class RGBDFrame:
    """color: (H, W, 3) uint8 RGB; depth_m: (H, W) float32 metres, 0 (or non-finite) = no reading;
    intrinsic: (3, 3) float64 pinhole matrix with the pixel (u, v) centre at integer coordinates."""

    color: np.ndarray
    depth_m: np.ndarray
    intrinsic: np.ndarray

    @classmethod
    def checked(cls, color: np.ndarray, depth_m: np.ndarray, intrinsic: np.ndarray, where: str = "frame") -> RGBDFrame:
        """Build a frame, raising PoseInputError (naming `where`) on inconsistent sizes or a bad intrinsic."""
        color = np.asarray(color)
        depth = np.asarray(depth_m, dtype=np.float32)
        if color.ndim != 3 or color.shape[2] != 3:
            raise PoseInputError(f"{where}: colour image must be H x W x 3, got shape {tuple(color.shape)}")
        if depth.ndim != 2:
            raise PoseInputError(f"{where}: depth image must be H x W, got shape {tuple(depth.shape)}")
        if depth.shape != color.shape[:2]:
            raise PoseInputError(
                f"{where}: depth size {depth.shape[1]}x{depth.shape[0]} differs from colour size "
                f"{color.shape[1]}x{color.shape[0]} (W x H)"
            )
        return cls(color.astype(np.uint8, copy=False), depth, check_intrinsic(intrinsic, where))

    @property
    def height(self) -> int:
        return int(self.depth_m.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth_m.shape[1])


def check_intrinsic(intrinsic: object, where: str = "intrinsics") -> np.ndarray:
    """A (3, 3) float64 pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy, cx, cy > 0, or
    PoseInputError naming `where`."""
    try:
        K = np.asarray(intrinsic, dtype=np.float64)
    except (TypeError, ValueError):
        raise PoseInputError(f"{where}: intrinsics must be a 3x3 list of numbers") from None
    if K.shape != (3, 3):
        raise PoseInputError(f"{where}: intrinsics must be 3x3, got shape {tuple(K.shape)}")
    if not np.all(np.isfinite(K)):
        raise PoseInputError(f"{where}: intrinsics contain non-finite values")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if min(fx, fy, cx, cy) <= 0:
        raise PoseInputError(f"{where}: intrinsics fx, fy, cx, cy must be positive, got {fx:g}, {fy:g}, {cx:g}, {cy:g}")
    if not (K[1, 0] == 0 and K[2, 0] == 0 and K[2, 1] == 0 and K[2, 2] == 1):
        raise PoseInputError(f"{where}: intrinsics last row must be [0, 0, 1] and K[1][0] must be 0")
    return K


@dataclass(frozen=True)
class Template:
    """A coloured template point cloud in its object frame.

    points_obj: (N, 3) float64 metres; colors: (N, 3) float64 RGB in [0, 1]; normals_obj: (N, 3) unit outward;
    curvature: (N,) surface variation in [0, 1/3]; keypoints: (K,) int64 indices into the points (farthest point
    sampling); symmetry: "none", "axis_z" or "axis_z_flip" (used by the metrics only); voxel_size and
    feature_radius: metres, the scale the features were computed at (a segment should use the same).
    """

    points_obj: np.ndarray
    colors: np.ndarray
    normals_obj: np.ndarray
    curvature: np.ndarray
    keypoints: np.ndarray
    voxel_size: float
    feature_radius: float
    symmetry: str = "none"
    name: str = "template"

    @property
    def keypoints_obj(self) -> np.ndarray:
        return self.points_obj[self.keypoints]

    @property
    def radius(self) -> float:
        """Largest distance of a template point from the object origin (metres)."""
        return float(np.linalg.norm(self.points_obj, axis=1).max())

    @property
    def diameter(self) -> float:
        """Largest extent of the template's bounding box diagonal (metres), the ADD-S threshold scale."""
        return float(np.linalg.norm(self.points_obj.max(axis=0) - self.points_obj.min(axis=0)))


@dataclass(frozen=True)
class Segment:
    """The object's observed points after cropping, plane removal and clustering, camera frame.

    points_cam: (N, 3) float64 metres (voxel filtered); colors: (N, 3) RGB in [0, 1]; box_xyxy: the crop's pixel
    bounds (u0, v0, u1, v1) (or the whole image); stats: counts at each step; depth_crop_m: (v1 - v0, u1 - u0)
    float32 the frame's depth inside the crop (for the free-space test) and intrinsic: (3, 3), or None;
    feature_radius: metres, the neighbourhood of normals and curvature.

    normals_cam (N, 3, facing the camera) and curvature (N,) are computed on first use, over all points;
    `features_at(index)` computes them for some points only (the filter scores at most a few hundred, so the
    other points' covariances are never needed).
    """

    points_cam: np.ndarray
    colors: np.ndarray
    box_xyxy: np.ndarray
    stats: dict
    depth_crop_m: np.ndarray | None = None
    intrinsic: np.ndarray | None = None
    feature_radius: float = 0.012

    @property
    def centroid(self) -> np.ndarray:
        return self.points_cam.mean(axis=0)

    @cached_property
    def _tree(self):
        from scipy.spatial import cKDTree

        return cKDTree(self.points_cam)

    @cached_property
    def _features(self) -> tuple[np.ndarray, np.ndarray]:
        return self.features_at(np.arange(len(self.points_cam)))

    def features_at(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normals (M, 3) facing the camera and curvature (M,) of the points `index` (M,), their neighbourhoods
        taken among all segment points (the same values as `normals_cam[index]`, `curvature[index]`)."""
        from pointglip_data.pose.features import normals_and_curvature

        if "_features" in self.__dict__:
            normals, curvature = self.__dict__["_features"]
            return normals[index], curvature[index]
        return normals_and_curvature(
            self.points_cam, self.feature_radius, viewpoint=np.zeros(3), query=index, tree=self._tree
        )

    @property
    def normals_cam(self) -> np.ndarray:
        return self._features[0]

    @property
    def curvature(self) -> np.ndarray:
        return self._features[1]


@dataclass(frozen=True)
class PoseEstimate:
    """A 6-DoF pose with its uncertainty.

    T_cam_from_obj: (4, 4); spread_m: weighted standard deviation of the particles' translations (3,);
    spread_rad: weighted RMS angle of the particles about the mean rotation; score: mean per-point coherence of the
    estimate in [0, 1]; timings_ms: named stages; iterations: filter iterations run; particles: the final particle
    set (for tracking), `Particles` or None; particle_counts: particles scored at each iteration (KLD adapts them).
    """

    T_cam_from_obj: np.ndarray
    spread_m: np.ndarray
    spread_rad: float
    score: float
    timings_ms: dict
    iterations: int
    particles: object = None
    particle_counts: tuple = ()
