"""Settings of the pose stage: one frozen dataclass per step, gathered in `PoseConfig` and recorded in pose.json."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

from pointglip_data.errors import UsageError

CLUSTER_CHOICES = ("iou", "centre", "largest")
BACKENDS = ("numba", "numpy", "torch")


@dataclass(frozen=True)
class TemplateSettings:
    """Template building: mesh sampling density, voxel filter, feature scale and keypoint count."""

    samples: int = 20000
    voxel_size: float = 0.004
    feature_radius: float = 0.012
    keypoints: int = 256
    icp_distance: float = 0.01


@dataclass(frozen=True)
class SegmentSettings:
    """Segmentation of the object inside a 2D box.

    voxel_size and feature_radius should match the template's. The support plane is fitted (RANSAC) to a ring of
    pixels around the box, which sees the table whatever the box holds, and its inliers inside the box are removed
    when it holds `plane_support_fraction` of the ring's points; an object face filling the box is therefore never
    taken for it. cluster: "iou" (the cluster whose pixel extent covers most of the box), "centre" (most points
    in the box's central half) or "largest".
    """

    voxel_size: float = 0.004
    feature_radius: float = 0.012
    min_depth_m: float = 0.1
    max_depth_m: float = 5.0
    remove_plane: bool = True
    plane_threshold_m: float = 0.006
    plane_iterations: int = 64
    plane_support_fraction: float = 0.3
    dbscan_eps_m: float = 0.012
    dbscan_min_points: int = 6
    cluster: str = "iou"
    min_points: int = 20


@dataclass(frozen=True)
class LikelihoodSettings:
    """Per-point coherence of an observed point with its nearest template point (PCL-style 1 / (1 + w d^2)).

    Each criterion can be switched off for the ablation; with distance off, only the `max_distance_m` gate
    remains. hsv weights follow PCL's HSVColorCoherence (hue is circular); value gets a low weight because the
    template's albedo is unshaded. Curvature is compared above `curvature_floor` only: depth noise makes a plane
    measure about 0.035, while the template's planes are exactly 0. The template field is a voxel grid of `field_resolution_m`; template features
    are quantised to at most `feature_codes` codes for the lookup-table scoring.

    use_free_space (an extension, off by default: not one of the published criteria): multiply a particle's score
    by (1 - f)^free_space_weight, f the share of its first `free_space_keypoints` template keypoints facing the
    camera that project outside the box or more than `free_space_margin_m` in front of the observed depth (where
    the camera sees through them). It is the negative evidence the point criteria lack: it stops the template from
    sliding along a partly hidden face.
    """

    use_distance: bool = True
    use_curvature: bool = True
    use_hsv: bool = True
    use_free_space: bool = False
    distance_sigma_m: float = 0.003
    max_distance_m: float = 0.01
    curvature_sigma: float = 0.05
    curvature_floor: float = 0.03
    hsv_sigma: float = 0.15
    hue_weight: float = 1.0
    saturation_weight: float = 0.5
    value_weight: float = 0.1
    field_resolution_m: float = 0.002
    field_margin_m: float = 0.015
    feature_codes: int = 64
    free_space_margin_m: float = 0.01
    free_space_weight: float = 2.0
    free_space_keypoints: int = 32


@dataclass(frozen=True)
class FilterSettings:
    """The particle filter.

    sigma_*: resampling noise at the first iteration (published defaults 0.01 m and 0.4 rad), multiplied by
    `shrink` after every iteration down to the floors. `ess_fraction`: the weights' sharpness is annealed so the
    effective sample size is this share of the particles. `kld`: adapt the particle count after resampling by KLD
    sampling (as PCL's KLDAdaptiveParticleFilter) between `min_particles` and `particles`. `points`: observed
    points scored per particle (a fixed random subset of the segment); `scene_points` replaces it without the 2D
    box, where the object is a small share of the whole scene. Coarse to fine: the first `coarse_iterations` score
    only `coarse_fraction` of those points. backend: "numba" (compiled, the default), "numpy" or "torch".
    """

    particles: int = 3000
    iterations: int = 8
    sigma_translation_m: float = 0.01
    sigma_rotation_rad: float = 0.4
    shrink: float = 0.6
    min_sigma_translation_m: float = 0.001
    min_sigma_rotation_rad: float = 0.02
    init_sigma_translation_m: float = 0.01
    ess_fraction: float = 0.1
    kld: bool = True
    kld_epsilon: float = 0.2
    kld_bin_translation_m: float = 0.005
    kld_bin_rotation_rad: float = 0.1
    min_particles: int = 200
    points: int = 128
    scene_points: int = 1024
    coarse_iterations: int = 4
    coarse_fraction: float = 0.5
    refine_icp: bool = False
    icp_distance_m: float = 0.01
    backend: str = "numba"
    track_sigma_translation_m: float = 0.005
    track_sigma_rotation_rad: float = 0.05
    track_iterations: int = 3


@dataclass(frozen=True)
class PoseConfig:
    """Everything that decides a pose estimate; written into pose.json so each output says how it was made."""

    segment: SegmentSettings = field(default_factory=SegmentSettings)
    likelihood: LikelihoodSettings = field(default_factory=LikelihoodSettings)
    filter: FilterSettings = field(default_factory=FilterSettings)
    use_box: bool = True
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def with_filter(self, **changes: Any) -> PoseConfig:
        """A copy with `FilterSettings` fields replaced (`dataclasses.replace`: unknown names raise TypeError)."""
        return replace(self, filter=replace(self.filter, **changes))

    def with_likelihood(self, **changes: Any) -> PoseConfig:
        """A copy with `LikelihoodSettings` fields replaced."""
        return replace(self, likelihood=replace(self.likelihood, **changes))

    def with_segment(self, **changes: Any) -> PoseConfig:
        """A copy with `SegmentSettings` fields replaced."""
        return replace(self, segment=replace(self.segment, **changes))

    def check(self) -> PoseConfig:
        """Raise UsageError on settings that cannot work; return self."""
        f, s = self.filter, self.segment
        if f.particles < 1 or f.iterations < 1 or f.points < 3:
            raise UsageError("filter: particles and iterations must be >= 1 and points >= 3")
        if f.backend not in BACKENDS:
            raise UsageError(f"filter.backend must be one of {', '.join(BACKENDS)}, got {f.backend!r}")
        if s.cluster not in CLUSTER_CHOICES:
            raise UsageError(f"segment.cluster must be one of {', '.join(CLUSTER_CHOICES)}, got {s.cluster!r}")
        if s.voxel_size <= 0 or s.feature_radius <= 0:
            raise UsageError("segment: voxel_size and feature_radius must be > 0")
        if not 0 < f.ess_fraction <= 1:
            raise UsageError("filter.ess_fraction must be in (0, 1]")
        return self
