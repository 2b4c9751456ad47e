"""The coherence criteria, the template field and the weights: each criterion separates what it should."""

from __future__ import annotations

import numpy as np
import pytest

from pointglip_data.pose.config import FilterSettings, LikelihoodSettings, SegmentSettings
from pointglip_data.pose.likelihood import (
    Observation,
    annealed_weights,
    build_field,
    score_particles,
    score_particles_exact,
)
from pointglip_data.pose.particle_filter import kld_sample_size
from pointglip_data.pose.records import Template
from pointglip_data.pose.rotations import perturb_rotations, random_rotations
from pointglip_data.pose.segment import segment_object


def two_patches(color_b=(1.0, 0.0, 0.0), curvature_b=0.0) -> tuple[Template, np.ndarray]:
    """A template of two 2 x 2 cm flat patches at x = -2 cm (A: red, flat) and x = +2 cm (B), and patch A's
    points as an observation."""
    g = np.arange(-0.01, 0.0101, 0.002)
    xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    a = np.column_stack([xy[:, 0] - 0.02, xy[:, 1], np.zeros(len(xy))])
    b = a + [0.04, 0.0, 0.0]
    n = len(a)
    colors = np.concatenate([np.tile([1.0, 0.0, 0.0], (n, 1)), np.tile(color_b, (n, 1))])
    curvature = np.concatenate([np.zeros(n), np.full(n, curvature_b)])
    normals = np.tile([0.0, 0.0, 1.0], (2 * n, 1))
    points = np.concatenate([a, b])
    return Template(points, colors, normals, curvature, np.arange(8), 0.002, 0.012), a


def patch_scores(template, observed_obj, settings, offsets):
    """Scores of poses T_cam_from_obj = (I, [0, 0, 0.5] - offset) for an observation of `observed_obj` at
    z = 0.5 m; offset (3,) moves the template under the observation."""
    obs = Observation(
        (observed_obj + [0, 0, 0.5]).astype(np.float32),
        np.zeros(len(observed_obj), np.float32),
        np.tile(np.float32([0.0, 1.0, 1.0]), (len(observed_obj), 1)),  # red
    )
    field = build_field(template, settings)
    t = np.array([[0, 0, 0.5]]) - np.asarray(offsets, dtype=np.float64)
    rot = np.repeat(np.eye(3)[None], len(t), 0)
    return score_particles(rot, t, obs, field, settings)


def test_hsv_separates_patches_of_different_colour():
    template, a = two_patches(color_b=(0.0, 0.0, 1.0))
    on = patch_scores(template, a, LikelihoodSettings(), [[0, 0, 0], [0.04, 0, 0]])
    off = patch_scores(template, a, LikelihoodSettings(use_hsv=False), [[0, 0, 0], [0.04, 0, 0]])
    assert on[0] > 5 * on[1]
    assert off[0] == pytest.approx(off[1], rel=1e-3)


def test_curvature_separates_patches_of_different_curvature():
    template, a = two_patches(curvature_b=0.2)
    on = patch_scores(template, a, LikelihoodSettings(), [[0, 0, 0], [0.04, 0, 0]])
    off = patch_scores(template, a, LikelihoodSettings(use_curvature=False), [[0, 0, 0], [0.04, 0, 0]])
    assert on[0] > 5 * on[1]
    assert off[0] == pytest.approx(off[1], rel=1e-3)


def test_distance_separates_a_4mm_offset_and_the_gate_alone_does_not():
    template, a = two_patches()
    on = patch_scores(template, a, LikelihoodSettings(), [[0, 0, 0], [0, 0, 0.004]])
    off = patch_scores(template, a, LikelihoodSettings(use_distance=False), [[0, 0, 0], [0, 0, 0.004]])
    assert on[0] > 1.5 * on[1]
    assert off[0] == pytest.approx(off[1], rel=1e-3)
    # Beyond the gate nothing counts.
    assert patch_scores(template, a, LikelihoodSettings(), [[0, 0, 0.05]])[0] == 0.0


@pytest.fixture(scope="module")
def scored_frame(pose_bank, pose_frames):
    bf = pose_frames[0]
    segment = segment_object(bf.frame, bf.box_xyxy, SegmentSettings(), np.random.default_rng(0))
    template = pose_bank.template(bf.object_name)
    settings = LikelihoodSettings()
    field = build_field(template, settings)
    obs = Observation.from_segment(segment, 128, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    T = bf.rendered.T_cam_from_object
    rot = perturb_rotations(np.repeat(T[None, :3, :3], 600, 0), 0.3, rng)
    t = T[:3, 3] + rng.normal(0, 0.008, (600, 3))
    rot[0], t[0] = T[:3, :3], T[:3, 3]
    return obs, field, settings, rot, t


def test_true_pose_outscores_perturbed_poses(scored_frame):
    obs, field, settings, rot, t = scored_frame
    scores = score_particles(rot, t, obs, field, settings)
    assert scores[0] >= np.percentile(scores, 99)
    assert 0.0 <= scores.min() and scores.max() <= 1.0


def test_feature_codes_approximate_the_exact_features(scored_frame):
    obs, field, settings, rot, t = scored_frame
    coded = score_particles(rot, t, obs, field, settings)
    exact = score_particles_exact(rot, t, obs, field, settings)
    assert np.abs(coded - exact).max() < 0.03
    assert np.corrcoef(coded, exact)[0, 1] > 0.99


def test_torch_backend_equals_numpy(scored_frame):
    pytest.importorskip("torch")
    obs, field, settings, rot, t = scored_frame
    np.testing.assert_allclose(
        score_particles(rot, t, obs, field, settings, "torch"), score_particles(rot, t, obs, field, settings), atol=1e-6
    )


def test_annealed_weights_hit_the_effective_sample_size():
    scores = np.random.default_rng(3).random(3000)
    w, beta = annealed_weights(scores, 0.1)
    assert w.sum() == pytest.approx(1.0)
    assert 1 / np.sum(w**2) == pytest.approx(300, rel=0.05)
    assert beta > 0
    flat, _ = annealed_weights(np.zeros(100), 0.1)  # all equal: nothing to sharpen
    np.testing.assert_allclose(flat, 0.01)


def test_kld_sample_size_follows_the_spread():
    rng = np.random.default_rng(4)
    settings = FilterSettings()
    same = kld_sample_size(np.repeat(np.eye(3)[None], 3000, 0), np.zeros((3000, 3)), settings)
    spread = kld_sample_size(random_rotations(3000, rng), rng.normal(0, 0.05, (3000, 3)), settings)
    assert same == settings.min_particles
    assert spread == 3000


def test_free_space_flags_a_template_the_camera_sees_through():
    """A flat template facing the camera 0.5 m away, over a wall observed at 0.6 m: the camera sees through it
    (violation 1); pushed behind the wall it is occluded (0); off the view it is not judged (0)."""
    from pointglip_data.pose.likelihood import DepthView, free_space_violation, nearest_depth

    template, _ = two_patches()
    template = Template(
        template.points_obj,
        template.colors,
        -template.normals_obj,
        template.curvature,
        np.arange(len(template.points_obj)),
        0.002,
        0.012,
    )  # normals face the camera (-z)
    field = build_field(template, LikelihoodSettings(free_space_keypoints=64))
    K = np.array([[500.0, 0, 50], [0, 500.0, 50], [0, 0, 1]])
    view = DepthView(nearest_depth(np.full((100, 100), 0.6, np.float32)), 0, 0, K)
    rot = np.repeat(np.eye(3)[None], 3, 0)
    t = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 0.7], [5.0, 0.0, 0.5]])
    np.testing.assert_allclose(free_space_violation(rot, t, field, view, 0.01), [1.0, 0.0, 0.0])
    # The nearest-depth window keeps a hole or a silhouette from counting as free space.
    holes = np.full((20, 20), 0.6, np.float32)
    holes[10, 10] = 0.0
    holes[:, :3] = 2.0
    near = nearest_depth(holes)
    assert near[10, 10] == pytest.approx(0.6, rel=1e-6) and near[5, 2] == pytest.approx(0.6, rel=1e-6)
