"""`LiftConfig`: every setting of a lift, validated once and recorded in the results file's meta."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from pointglip_data.errors import UsageError

METHODS = ("cluster", "baseline")
FIT_CRITERIA = ("closeness", "area")


@dataclass(frozen=True)
class LiftConfig:
    """How 2D detections become 3D boxes (see docs/lift.md). The four switches are the ablations."""

    method: str = "cluster"  # cluster (the method) or baseline (median frustum depth + class-prior box)
    ground_removal: bool = True  # RANSAC ground plane per keyframe (ego frame); its points leave every frustum
    clustering: bool = True  # Euclidean clustering of each frustum; off = all frustum points are the object
    size_priors: bool = True  # blend sizes with the class prior and push the centre back; off = the points' extent
    merge: bool = True  # cross-camera merge of same-class boxes (keep the better-scored)
    ground_threshold: float = 0.15  # metres from the plane that count as ground
    ransac_iterations: int = 128
    max_ground_tilt_deg: float = 10.0
    voxel_size: float = 0.3  # metres: clustering voxel near the sensor ...
    voxel_per_metre: float = 0.02  # ... growing with the frustum's depth (lidar rings spread with range)
    coverage_grid: int = 8  # the box is split into grid x grid cells; coverage = cells holding a cluster's point
    tie_ratio: float = 0.5  # clusters covering >= tie_ratio x the best coverage tie; the nearest of them wins
    min_cluster_points: int = 3
    exclusive: bool = True  # within a camera, a point chosen by two boxes goes to the better-scored one
    exclusive_per_class: bool = False  # compete only with boxes of the same class
    duplicate_iou: float = 0.5  # boxes overlapping this much in 2D are one object: they never compete
    fit_criterion: str = "closeness"  # rectangle fit in bird's-eye view: closeness (L-shape) or area (min-area)
    fit_step_deg: float = 1.0
    max_fit_points: int = 128  # points per cluster used by the rectangle search (evenly strided)
    prior_weight: float = 1.0  # size = max(measured, w * prior + (1 - w) * measured): lidar sees only part of it
    max_prior_ratio: float = 1.5  # a side longer than this x the prior is cut back (keeping its near edge)
    merge_distance: float = 1.0  # metres; closer centres (or a centre inside the other footprint) merge
    quality_points: float = 8.0  # quality = (0.5 + 0.5 coverage) x (1 - exp(-points / quality_points))
    prior_quality: float = 0.05  # quality of a box made from the prior alone (no lidar point in the frustum)
    velocity: bool = True  # cluster centroid displacement against an earlier sweep, where one exists
    velocity_lag: float = 0.5  # seconds: the earlier sweep nearest to this lag is used
    max_speed: float = 20.0  # m/s: search radius of the earlier cluster, and the cap of a measured speed
    max_boxes: int = 500  # per sample (the devkit's rule); the lowest-scored are dropped, with a count
    seed: int = 0  # RANSAC's random triples

    def validate(self) -> None:
        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise UsageError(msg)

        need(self.method in METHODS, f"--method must be one of {', '.join(METHODS)}, got {self.method!r}")
        need(
            self.fit_criterion in FIT_CRITERIA,
            f"--fit must be one of {', '.join(FIT_CRITERIA)}, got {self.fit_criterion!r}",
        )
        need(self.ground_threshold > 0, f"ground_threshold must be > 0, got {self.ground_threshold}")
        need(self.ransac_iterations >= 1, f"ransac_iterations must be >= 1, got {self.ransac_iterations}")
        need(self.voxel_size > 0 and self.voxel_per_metre >= 0, "voxel_size must be > 0 and voxel_per_metre >= 0")
        need(self.coverage_grid >= 1, f"coverage_grid must be >= 1, got {self.coverage_grid}")
        need(0 < self.tie_ratio <= 1, f"tie_ratio must be in (0, 1], got {self.tie_ratio}")
        need(self.min_cluster_points >= 1, f"min_cluster_points must be >= 1, got {self.min_cluster_points}")
        need(0 < self.fit_step_deg <= 45, f"fit_step_deg must be in (0, 45], got {self.fit_step_deg}")
        need(self.max_fit_points >= 3, f"max_fit_points must be >= 3, got {self.max_fit_points}")
        need(0 <= self.prior_weight <= 1, f"prior_weight must be in [0, 1], got {self.prior_weight}")
        need(self.max_prior_ratio >= 1, f"max_prior_ratio must be >= 1, got {self.max_prior_ratio}")
        need(self.merge_distance >= 0, f"merge_distance must be >= 0, got {self.merge_distance}")
        need(self.quality_points > 0, f"quality_points must be > 0, got {self.quality_points}")
        need(0 <= self.prior_quality <= 1, f"prior_quality must be in [0, 1], got {self.prior_quality}")
        need(self.velocity_lag > 0 and self.max_speed > 0, "velocity_lag and max_speed must be > 0")
        need(1 <= self.max_boxes <= 500, f"--max-boxes must be 1..500 (the devkit's limit), got {self.max_boxes}")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)
