"""The nuScenes detection task's constants and the `detection_cvpr_2019` evaluation settings (nuscenes-devkit 1.2.0).

Class order, attribute names and the category mapping are the devkit's (`nuscenes/eval/detection/constants.py`,
`utils.py`); the order matters: `metrics_summary.json` lists classes and TP metrics in exactly this order.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from pointglip_data.nuscenes.detection import CATEGORY_TO_DETECTION, DETECTION_NAMES  # noqa: F401 - re-exported

ATTRIBUTE_NAMES: tuple[str, ...] = (
    "pedestrian.moving",
    "pedestrian.sitting_lying_down",
    "pedestrian.standing",
    "cycle.with_rider",
    "cycle.without_rider",
    "vehicle.moving",
    "vehicle.parked",
    "vehicle.stopped",
)

TP_METRICS: tuple[str, ...] = ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")
TP_METRIC_SHORT = {"trans_err": "ATE", "scale_err": "ASE", "orient_err": "AOE", "vel_err": "AVE", "attr_err": "AAE"}

BIKE_RACK_CATEGORY = "static_object.bicycle_rack"
BIKE_RACK_FILTERED: tuple[str, ...] = ("bicycle", "motorcycle")  # boxes of these classes inside a rack are dropped

# (class, metric) pairs that are undefined and reported as NaN: cones have no orientation, attributes or motion;
# barriers have no attributes or motion.
NAN_TP_METRICS: frozenset[tuple[str, str]] = frozenset(
    [("traffic_cone", m) for m in ("attr_err", "vel_err", "orient_err")]
    + [("barrier", m) for m in ("attr_err", "vel_err")]
)
PI_PERIODIC_CLASSES: tuple[str, ...] = ("barrier",)  # orientation error is measured modulo 180 degrees


@dataclass(frozen=True)
class DetectionConfig:
    """Evaluation settings, serialised exactly like the devkit's DetectionConfig (the `cfg` of metrics_summary)."""

    class_range: dict[str, float] = field(
        default_factory=lambda: {
            "car": 50,
            "truck": 50,
            "bus": 50,
            "trailer": 50,
            "construction_vehicle": 50,
            "pedestrian": 40,
            "motorcycle": 40,
            "bicycle": 40,
            "traffic_cone": 30,
            "barrier": 30,
        }
    )
    dist_fcn: str = "center_distance"
    dist_ths: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    dist_th_tp: float = 2.0
    min_recall: float = 0.1
    min_precision: float = 0.1
    max_boxes_per_sample: int = 500
    mean_ap_weight: int = 5

    def __post_init__(self) -> None:
        if set(self.class_range) != set(DETECTION_NAMES):
            raise ValueError("class_range must name exactly the 10 detection classes")
        if self.dist_th_tp not in self.dist_ths:
            raise ValueError("dist_th_tp must be one of dist_ths")
        if self.dist_fcn != "center_distance":
            raise ValueError(f"unknown distance function {self.dist_fcn!r} (only center_distance)")

    @property
    def class_names(self) -> tuple[str, ...]:
        return tuple(self.class_range)

    def serialize(self) -> dict:
        """The devkit's `DetectionConfig.serialize()` (lists, not tuples)."""
        d = asdict(self)
        d["dist_ths"] = list(self.dist_ths)
        return d


CVPR_2019 = DetectionConfig()


# --- the tracking task (nuscenes/eval/tracking/configs/tracking_nips_2019.json) ---

TRACKING_NAMES: tuple[str, ...] = ("bicycle", "bus", "car", "motorcycle", "pedestrian", "trailer", "truck")
TRACKING_METRICS: tuple[str, ...] = (
    "amota", "amotp", "recall", "motar", "gt", "mota", "motp", "mt", "ml", "faf", "tp", "fp", "fn", "ids", "frag",
    "tid", "lgd",
)  # fmt: skip
SUMMED_TRACKING_METRICS: frozenset[str] = frozenset({"mt", "ml", "tp", "fp", "fn", "ids", "frag"})


@dataclass(frozen=True)
class TrackingConfig:
    """The devkit's TrackingConfig with `tracking_nips_2019`'s values, serialised like it (the `cfg` of the summary)."""

    tracking_names: tuple[str, ...] = TRACKING_NAMES
    pretty_tracking_names: dict[str, str] = field(default_factory=lambda: {n: n.capitalize() for n in TRACKING_NAMES})
    tracking_colors: dict[str, str] = field(
        default_factory=lambda: {
            "bicycle": "C9", "bus": "C2", "car": "C0", "motorcycle": "C6", "pedestrian": "C5", "trailer": "C3",
            "truck": "C1",
        }
    )  # fmt: skip
    class_range: dict[str, float] = field(
        default_factory=lambda: {
            "car": 50, "truck": 50, "bus": 50, "trailer": 50, "pedestrian": 40, "motorcycle": 40, "bicycle": 40,
        }
    )  # fmt: skip
    dist_fcn: str = "center_distance"
    dist_th_tp: float = 2.0
    min_recall: float = 0.1
    max_boxes_per_sample: int = 500
    metric_worst: dict[str, float] = field(
        default_factory=lambda: {
            "amota": 0.0, "amotp": 2.0, "recall": 0.0, "motar": 0.0, "mota": 0.0, "motp": 2.0, "mt": 0.0,
            "ml": -1.0, "faf": 500, "gt": -1, "tp": 0.0, "fp": -1.0, "fn": -1.0, "ids": -1.0, "frag": -1.0,
            "tid": 20, "lgd": 20,
        }
    )  # fmt: skip
    num_thresholds: int = 40

    @property
    def class_names(self) -> tuple[str, ...]:
        """Sorted, as the devkit's `TrackingConfig.class_names`: the order of metrics_summary's label_metrics."""
        return tuple(sorted(self.class_range))

    def serialize(self) -> dict:
        d = asdict(self)
        d["tracking_names"] = list(self.tracking_names)
        return d


NIPS_2019 = TrackingConfig()
