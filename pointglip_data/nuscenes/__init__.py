"""The nuScenes format: table loading and indexing, validation, typed records and `.pcd.bin` I/O."""

from pointglip_data.nuscenes.pcd import load_pcd_bin, write_pcd_bin
from pointglip_data.nuscenes.reader import DEFAULT_VERSION, NuScenesReader, Sweeps, aggregate_sweeps, open_dataset
from pointglip_data.nuscenes.records import (
    CAMERAS,
    LIDAR,
    Annotations,
    Calibration,
    EgoPose,
    Keyframe,
    SensorData,
    transform_sensor_to_sensor,
)

__all__ = [
    "CAMERAS",
    "DEFAULT_VERSION",
    "LIDAR",
    "Annotations",
    "Calibration",
    "EgoPose",
    "Keyframe",
    "NuScenesReader",
    "SensorData",
    "Sweeps",
    "aggregate_sweeps",
    "load_pcd_bin",
    "open_dataset",
    "transform_sensor_to_sensor",
    "write_pcd_bin",
]
