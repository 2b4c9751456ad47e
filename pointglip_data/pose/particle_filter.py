"""The particle filter over 6-DoF poses T_cam_from_obj, vectorised over particles.

One detection: initialise particles around the segment (uniform random orientations; each particle's translation
puts the centroid of the template part it would show the camera onto the segment's centroid), then repeat
score -> anneal weights -> resample (systematic, optionally KLD-adaptive in size) -> diffuse with Gaussian noise
whose scale shrinks every iteration. The estimate is the weighted mean of the particles around the best one; an
optional point-to-plane ICP (Open3D) refines it. Tracking feeds the posterior particles of one frame, diffused by
a motion noise, to the next as its prior.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from pointglip_data.errors import require
from pointglip_data.geometry.transforms import invert_transform, make_transform
from pointglip_data.pose.config import FilterSettings, LikelihoodSettings, PoseConfig
from pointglip_data.pose.features import hsv_coherence, rgb_to_hsv
from pointglip_data.pose.kernels import kld_count
from pointglip_data.pose.likelihood import (
    Observation,
    TemplateField,
    annealed_weights,
    build_field,
    score_particles,
)
from pointglip_data.pose.records import PoseEstimate, Segment, Template
from pointglip_data.pose.rotations import mean_rotation, perturb_rotations, random_rotations, rotation_angle

# Farthest point sampling orders keypoints so that any prefix is well spread: 64 suffice to judge visibility.
_VISIBILITY_KEYPOINTS = 64
_Z_99 = 2.3263478740408408  # the standard normal's 0.99 quantile (KLD sampling's confidence)
_CELL_HASH = np.array(
    [73856093, 19349663, 83492791, 25165843, 50331653, 12582917, 100663319, 67108859, 33554393], dtype=np.int64
)


@dataclass(frozen=True)
class Particles:
    """A weighted particle set: rotations (P, 3, 3) and translations (P, 3) of T_cam_from_obj, weights (P,) sum 1."""

    rotations: np.ndarray
    translations: np.ndarray
    weights: np.ndarray

    def __len__(self) -> int:
        return len(self.weights)

    @classmethod
    def from_pose(cls, T_cam_from_obj: np.ndarray) -> Particles:
        """A one-particle set at a known pose (e.g. the previous frame's estimate) to use as a tracking prior."""
        T = np.asarray(T_cam_from_obj, dtype=np.float64)
        return cls(T[None, :3, :3].copy(), T[None, :3, 3].copy(), np.ones(1))


def visible_centroid_translations(template: Template, rotations: np.ndarray, anchors_cam: np.ndarray) -> np.ndarray:
    """Translations (P, 3) that put, for each rotation (P, 3, 3), the centroid of the template keypoints whose
    normals face the camera (the part the camera would see) onto the anchor (P, 3), camera frame."""
    kp = template.keypoints_obj[:_VISIBILITY_KEYPOINTS]
    kn = template.normals_obj[template.keypoints[:_VISIBILITY_KEYPOINTS]]
    view = anchors_cam / np.linalg.norm(anchors_cam, axis=1, keepdims=True)  # camera at the origin
    view_obj = np.einsum("pi,pij->pj", view, rotations)  # the viewing direction in each particle's object frame
    facing = view_obj @ kn.T < 0  # (P, K)
    count = np.maximum(facing.sum(axis=1), 1)
    visible_centroid_obj = (facing.astype(np.float64) @ kp) / count[:, None]
    return anchors_cam - np.einsum("pij,pj->pi", rotations, visible_centroid_obj)


def initial_particles(
    template: Template,
    anchors_cam: np.ndarray,
    n: int,
    sigma_translation_m: float,
    rng: np.random.Generator,
) -> Particles:
    """`n` particles with uniform random rotations whose visible template part is centred on an anchor.

    anchors_cam: (A, 3) candidate positions of the visible part's centroid (the segment's centroid, or observed
    points when there is no box); each particle picks one at random, plus N(0, sigma^2) noise.
    """
    anchors_cam = np.asarray(anchors_cam, dtype=np.float64).reshape(-1, 3)
    rots = random_rotations(n, rng)
    anchor = (
        anchors_cam[rng.integers(len(anchors_cam), size=n)] if len(anchors_cam) > 1 else np.repeat(anchors_cam, n, 0)
    )
    t = visible_centroid_translations(template, rots, anchor)
    t += rng.normal(0.0, sigma_translation_m, t.shape)
    return Particles(rots, t, np.full(n, 1.0 / n))


def systematic_resample(weights: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices (n,) drawn by systematic resampling from normalised `weights` (P,)."""
    positions = (rng.random() + np.arange(n)) / n
    return np.minimum(np.searchsorted(np.cumsum(weights), positions), len(weights) - 1)


def kld_sample_size(rotations: np.ndarray, translations: np.ndarray, settings: FilterSettings) -> int:
    """How many of these (already resampled, shuffled) particles KLD sampling keeps (Fox 2003, as PCL's
    KLDAdaptiveParticleFilter): the smallest n with n >= bound(k(n)), k(n) the histogram bins the first n occupy,
    bound(k) = (k - 1) / (2 eps) * (1 - 2 / (9 (k - 1)) + sqrt(2 / (9 (k - 1))) z_0.99)^3, at least min_particles.

    Bins: translation cells of kld_bin_translation_m; rotation cells on the first two columns of the rotation
    matrix (their entries move by about the angle for small rotations) of kld_bin_rotation_rad.
    """
    cells = np.concatenate(
        [
            np.floor(translations / settings.kld_bin_translation_m),
            np.floor(rotations[:, :, :2].reshape(-1, 6) / settings.kld_bin_rotation_rad),
        ],
        axis=1,
    ).astype(np.int64)
    # One int64 hash per 9-D cell (wrapping arithmetic; a collision only merges two bins): 1-D unique is fast.
    with np.errstate(over="ignore"):
        keys = cells @ _CELL_HASH
    return kld_count(keys, settings.min_particles, settings.kld_epsilon, _Z_99)


def local_mean(
    particles: Particles, radius_m: float = 0.015, radius_rad: float = 0.3
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The weighted mean pose (R (3, 3), t (3,)) of the particles near the heaviest one, its translation spread (3,)
    and rotation spread (RMS angle, radians), so a second mode does not drag the mean."""
    best = int(np.argmax(particles.weights))
    near = (np.linalg.norm(particles.translations - particles.translations[best], axis=1) < radius_m) & (
        rotation_angle(particles.rotations[best][None], particles.rotations) < radius_rad
    )
    w = particles.weights * near
    w /= w.sum()
    t = w @ particles.translations
    R = mean_rotation(particles.rotations, w)
    # Spread over all particles: how sure the filter is, not only its main mode.
    spread_t = np.sqrt(particles.weights @ (particles.translations - t) ** 2)
    spread_r = float(np.sqrt(particles.weights @ rotation_angle(R[None], particles.rotations) ** 2))
    return R, t, spread_t, spread_r


def refine_icp(segment: Segment, template: Template, T_cam_from_obj: np.ndarray, distance_m: float) -> np.ndarray:
    """Point-to-plane ICP (Open3D) of the segment onto the template, from T_cam_from_obj; returns the refined pose."""
    o3d = require("open3d", "pose")
    reg = o3d.pipelines.registration
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(segment.points_cam))
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(template.points_obj))
    target.normals = o3d.utility.Vector3dVector(template.normals_obj)
    result = reg.registration_icp(
        source,
        target,
        distance_m,
        invert_transform(T_cam_from_obj),
        reg.TransformationEstimationPointToPlane(),
        reg.ICPConvergenceCriteria(max_iteration=30),
    )
    return invert_transform(np.asarray(result.transformation))


class PoseFilter:
    """A particle filter bound to one template: builds its voxel field once, then estimates and tracks."""

    def __init__(self, template: Template, config: PoseConfig, field: TemplateField | None = None):
        self.template = template
        self.config = config.check()
        self.field = field if field is not None else build_field(template, config.likelihood)

    @property
    def settings(self) -> FilterSettings:
        return self.config.filter

    @property
    def likelihood(self) -> LikelihoodSettings:
        return self.config.likelihood

    def color_match(self, colors: np.ndarray) -> np.ndarray | None:
        """How well RGB colours (N, 3) in [0, 1] fit the template's (N,) in [0, 1]: the HSV criterion against the
        closest template colour code. None when the HSV criterion is off (the ablation must not see colour)."""
        lik = self.likelihood
        if not lik.use_hsv:
            return None
        coh = hsv_coherence(
            rgb_to_hsv(colors)[:, None, :],
            self.field.codebook[None, :, :3],
            lik.hsv_sigma,
            lik.hue_weight,
            lik.saturation_weight,
            lik.value_weight,
        )
        return coh.max(axis=1)

    def observation(self, segment: Segment, rng: np.random.Generator, scene: bool = False) -> Observation:
        return Observation.from_segment(segment, self.settings.scene_points if scene else self.settings.points, rng)

    def score(self, particles_rot: np.ndarray, particles_t: np.ndarray, obs: Observation) -> np.ndarray:
        return score_particles(particles_rot, particles_t, obs, self.field, self.likelihood, self.settings.backend)

    def estimate(
        self,
        segment: Segment,
        rng: np.random.Generator,
        *,
        prior: Particles | None = None,
        scene: bool = False,
    ) -> PoseEstimate:
        """The pose of the template in `segment`.

        prior: particles from the previous frame (tracking): they are resampled, diffused by the tracking noise and
        refined for `track_iterations`; otherwise particles start from scratch. scene: the segment is a whole scene
        (no 2D box): initial translations are anchored at random observed points instead of the centroid.
        """
        s = self.settings
        t0 = time.perf_counter()
        obs = self.observation(segment, rng, scene)
        if prior is None:
            anchors = segment.points_cam if scene else segment.centroid[None]
            particles = initial_particles(self.template, anchors, s.particles, s.init_sigma_translation_m, rng)
            iterations, sigma_t, sigma_r = s.iterations, s.sigma_translation_m, s.sigma_rotation_rad
        else:
            idx = systematic_resample(prior.weights, s.particles, rng)
            particles = Particles(
                perturb_rotations(prior.rotations[idx], s.track_sigma_rotation_rad, rng),
                prior.translations[idx] + rng.normal(0.0, s.track_sigma_translation_m, (s.particles, 3)),
                np.full(s.particles, 1.0 / s.particles),
            )
            iterations, sigma_t, sigma_r = s.track_iterations, s.track_sigma_translation_m, s.track_sigma_rotation_rad
        rots, trans = particles.rotations, particles.translations
        counts = []
        n_coarse = max(3, int(round(s.coarse_fraction * len(obs.points_cam))))
        coarse = obs.head(n_coarse)
        for it in range(iterations):
            scores = self.score(rots, trans, coarse if it < s.coarse_iterations and prior is None else obs)
            weights, _ = annealed_weights(scores, s.ess_fraction)
            counts.append(len(weights))
            if it == iterations - 1:
                break
            idx = systematic_resample(weights, len(weights), rng)
            idx = idx[rng.permutation(len(idx))]
            if s.kld:
                idx = idx[: kld_sample_size(rots[idx], trans[idx], s)]
            rots, trans = rots[idx], trans[idx]
            st = max(sigma_t * s.shrink**it, s.min_sigma_translation_m)
            sr = max(sigma_r * s.shrink**it, s.min_sigma_rotation_rad)
            trans = trans + rng.normal(0.0, st, trans.shape)
            rots = perturb_rotations(rots, sr, rng)
        posterior = Particles(rots, trans, weights)
        R, t, spread_t, spread_r = local_mean(posterior)
        T = make_transform(R, t)
        t_filter = time.perf_counter()
        timings = {"filter": 1000 * (t_filter - t0)}
        if s.refine_icp:
            T = refine_icp(segment, self.template, T, s.icp_distance_m)
            timings["refine"] = 1000 * (time.perf_counter() - t_filter)
        score = float(self.score(T[None, :3, :3], T[None, :3, 3], obs)[0])
        return PoseEstimate(T, spread_t, spread_r, score, timings, iterations, posterior, tuple(counts))

    def track(self, segments: list[Segment], rng: np.random.Generator) -> list[PoseEstimate]:
        """Estimate the pose in a sequence of segments, each frame's posterior the next one's prior."""
        estimates: list[PoseEstimate] = []
        prior = None
        for segment in segments:
            est = self.estimate(segment, rng, prior=prior)
            estimates.append(est)
            prior = est.particles
        return estimates
