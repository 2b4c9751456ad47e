"""The nuScenes detection task's classes: the 10 detection names and the category -> name mapping (a format fact).

Both are nuscenes-devkit 1.2.0's (`nuscenes/eval/detection/constants.py` and `utils.category_to_detection_name`);
the order is the devkit's and mmdetection3d's, and `metrics_summary.json` lists classes in it. Every other category
(animal, wheelchair, stroller, ...) is not a detection class.
"""

from __future__ import annotations

DETECTION_NAMES: tuple[str, ...] = (
    "car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian", "motorcycle", "bicycle", "traffic_cone", "barrier",
)  # fmt: skip

CATEGORY_TO_DETECTION: dict[str, str] = {
    "movable_object.barrier": "barrier",
    "vehicle.bicycle": "bicycle",
    "vehicle.bus.bendy": "bus",
    "vehicle.bus.rigid": "bus",
    "vehicle.car": "car",
    "vehicle.construction": "construction_vehicle",
    "vehicle.motorcycle": "motorcycle",
    "human.pedestrian.adult": "pedestrian",
    "human.pedestrian.child": "pedestrian",
    "human.pedestrian.construction_worker": "pedestrian",
    "human.pedestrian.police_officer": "pedestrian",
    "movable_object.trafficcone": "traffic_cone",
    "vehicle.trailer": "trailer",
    "vehicle.truck": "truck",
}
