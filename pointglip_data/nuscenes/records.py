"""Typed, frozen records built by the reader at the boundary; inner code trusts them.

Geometry is float64; quaternions are (w, x, y, z); `T_a_from_b` maps frame-b points to frame a.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pointglip_data.geometry.transforms import invert_transform, make_transform

CAMERAS: tuple[str, ...] = (
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_FRONT_LEFT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_BACK_RIGHT",
)
LIDAR = "LIDAR_TOP"


@dataclass(frozen=True, eq=False)
class Calibration:
    """A calibrated_sensor row with its sensor: where the sensor sits on the ego vehicle."""

    token: str
    sensor_token: str
    channel: str
    modality: str
    translation: np.ndarray  # (3,) float64, ego frame, metres
    rotation: np.ndarray  # (4,) float64, (w, x, y, z)
    intrinsic: np.ndarray | None  # (3, 3) float64 for cameras, None otherwise

    @property
    def T_ego_from_sensor(self) -> np.ndarray:
        return make_transform(self.rotation, self.translation)


@dataclass(frozen=True, eq=False)
class EgoPose:
    """An ego_pose row: the ego vehicle's pose in the global (map) frame at `timestamp` (microseconds)."""

    token: str
    timestamp: int
    translation: np.ndarray  # (3,) float64, global frame, metres
    rotation: np.ndarray  # (4,) float64, (w, x, y, z)

    @property
    def T_global_from_ego(self) -> np.ndarray:
        return make_transform(self.rotation, self.translation)


@dataclass(frozen=True, eq=False)
class SensorData:
    """One sample_data row (a lidar sweep or a camera image) with its calibration and its own ego pose."""

    token: str
    sample_token: str
    channel: str
    filename: str  # relative to the dataroot
    fileformat: str
    width: int
    height: int
    timestamp: int  # microseconds
    is_key_frame: bool
    prev: str
    next: str
    calibration: Calibration
    ego_pose: EgoPose

    @property
    def T_global_from_sensor(self) -> np.ndarray:
        return self.ego_pose.T_global_from_ego @ self.calibration.T_ego_from_sensor

    @property
    def T_sensor_from_global(self) -> np.ndarray:
        return invert_transform(self.T_global_from_sensor)

    @property
    def intrinsic(self) -> np.ndarray:
        if self.calibration.intrinsic is None:
            raise ValueError(f"{self.channel} has no camera intrinsic")
        return self.calibration.intrinsic


@dataclass(frozen=True, eq=False)
class Annotations:
    """The 3D boxes of one sample (M of them), global frame, as arrays; row i of every field is box i."""

    tokens: tuple[str, ...]
    instance_tokens: tuple[str, ...]
    category_names: tuple[str, ...]
    visibility_tokens: tuple[str, ...]  # "" where unknown
    attribute_tokens: tuple[tuple[str, ...], ...]
    translation: np.ndarray  # (M, 3) float64, global frame, box centre, metres
    size: np.ndarray  # (M, 3) float64, (width, length, height), metres
    rotation: np.ndarray  # (M, 4) float64, (w, x, y, z), global frame
    num_lidar_pts: np.ndarray  # (M,) int64
    num_radar_pts: np.ndarray  # (M,) int64

    def __len__(self) -> int:
        return len(self.tokens)


@dataclass(frozen=True, eq=False)
class Keyframe:
    """One keyframe sample: its LIDAR_TOP sweep, the six cameras and the annotated boxes."""

    token: str
    timestamp: int
    scene_token: str
    scene_name: str
    dataroot: Path
    lidar: SensorData
    cameras: dict[str, SensorData] = field(repr=False)
    annotations: Annotations = field(repr=False)

    def path(self, data: SensorData) -> Path:
        """Absolute path of a sample_data file."""
        return self.dataroot / data.filename

    def T_cam_from_lidar(self, camera: str) -> np.ndarray:
        """lidar -> ego(lidar time) -> global -> ego(camera time) -> camera, the devkit's full chain."""
        return transform_sensor_to_sensor(self.lidar, self.cameras[camera])


def transform_sensor_to_sensor(src: SensorData, dst: SensorData) -> np.ndarray:
    """4x4 `T_dst_from_src` through the global frame, using each sensor's own ego pose (its own timestamp)."""
    T_dst_from_ego = invert_transform(dst.calibration.T_ego_from_sensor)
    T_ego_from_global = invert_transform(dst.ego_pose.T_global_from_ego)
    return T_dst_from_ego @ T_ego_from_global @ src.ego_pose.T_global_from_ego @ src.calibration.T_ego_from_sensor
