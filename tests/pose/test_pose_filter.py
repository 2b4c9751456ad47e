"""The particle filter: known-pose recovery on rendered scenes, tracking, ICP refinement, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from pointglip_data.pose.config import PoseConfig
from pointglip_data.pose.metrics import pose_errors, rotation_error
from pointglip_data.pose.particle_filter import Particles
from pointglip_data.pose.pipeline import estimate_pose
from pointglip_data.pose.records import RGBDFrame
from pointglip_data.pose.rotations import rotvec_to_matrix
from pointglip_data.pose.scenes import SceneSettings, make_scene, render
from pointglip_data.pose.segment import segment_object


def errors_of(bank, bf, T):
    template = bank.template(bf.object_name)
    return pose_errors(T, bf.rendered.T_cam_from_object, template.points_obj, template.symmetry, template.diameter)


def test_known_pose_recovery_on_rendered_scenes(pose_bank, pose_frames):
    """Six noisy frames (two per object, distractors, maybe occluded, detector-like boxes): every pose within
    1 cm and 0.2 rad, and on average within the published 3.57 mm / 0.103 rad."""
    config = PoseConfig()
    pos, rot = [], []
    for bf in pose_frames:
        est, segment = estimate_pose(
            bf.frame, bf.box_xyxy, pose_bank.pose_filter(bf.object_name, config), np.random.default_rng(bf.index)
        )
        err = errors_of(pose_bank, bf, est.T_cam_from_obj)
        assert err.success, (bf.index, bf.object_name, err)
        pos.append(err.position_m)
        rot.append(err.rotation_rad)
        assert 0 < est.score <= 1 and est.spread_rad >= 0 and np.all(est.spread_m >= 0)
        assert set(est.timings_ms) >= {"filter", "preprocess", "total"}
    assert np.mean(pos) < 0.00357 and np.mean(rot) < 0.103


def test_same_seed_same_estimate(pose_bank, pose_frames):
    bf = pose_frames[1]
    config = PoseConfig().with_filter(particles=500)
    a, _ = estimate_pose(bf.frame, bf.box_xyxy, pose_bank.pose_filter(bf.object_name, config), np.random.default_rng(3))
    b, _ = estimate_pose(bf.frame, bf.box_xyxy, pose_bank.pose_filter(bf.object_name, config), np.random.default_rng(3))
    np.testing.assert_array_equal(a.T_cam_from_obj, b.T_cam_from_obj)


def test_icp_refinement_keeps_a_good_estimate_good(pose_bank, pose_frames):
    bf = pose_frames[2]
    config = PoseConfig().with_filter(refine_icp=True)
    est, _ = estimate_pose(
        bf.frame, bf.box_xyxy, pose_bank.pose_filter(bf.object_name, config), np.random.default_rng(0)
    )
    assert "refine" in est.timings_ms
    assert errors_of(pose_bank, bf, est.T_cam_from_obj).success


def test_tracking_reuses_the_posterior(pose_bank):
    """A box moved by 5 mm and 0.05 rad between frames: tracked with 3 iterations from the previous posterior."""
    rng = np.random.default_rng(8)
    settings = SceneSettings(occlusion_probability=0.0)
    scene = make_scene("box", rng, settings)
    config = PoseConfig()
    pose_filter = pose_bank.pose_filter("box", config)
    segments, truths = [], []
    for step in range(3):
        T = scene.objects[0].T_world_from_object.copy()
        T[:3, :3] = rotvec_to_matrix(np.array([0.0, 0.0, 0.05 * step])) @ T[:3, :3]
        T[:3, 3] += [0.005 * step, 0.0, 0.0]
        moved = type(scene)(
            (type(scene.objects[0])(scene.objects[0].mesh, T),) + scene.objects[1:],
            scene.T_world_from_cam,
            scene.intrinsic,
            scene.width,
            scene.height,
        )
        frame = render(moved, rng, settings.noise)
        rgbd = RGBDFrame.checked(frame.color, frame.depth_m, frame.intrinsic)
        x1, y1, x2, y2 = frame.box_xyxy
        box = np.array([x1 - 6, y1 - 6, x2 + 6, y2 + 6])
        segments.append(segment_object(rgbd, box, config.segment, rng))
        truths.append(frame.T_cam_from_object)
    estimates = pose_filter.track(segments, np.random.default_rng(0))
    assert [e.iterations for e in estimates] == [config.filter.iterations] + [config.filter.track_iterations] * 2
    for est, T_true in zip(estimates, truths):
        assert np.linalg.norm(est.T_cam_from_obj[:3, 3] - T_true[:3, 3]) < 0.006
        assert rotation_error(est.T_cam_from_obj[:3, :3], T_true[:3, :3]) < 0.1
    # A single known pose works as a prior too (the CLI's --prior).
    prior = Particles.from_pose(estimates[1].T_cam_from_obj)
    again = pose_filter.estimate(segments[2], np.random.default_rng(1), prior=prior)
    assert np.linalg.norm(again.T_cam_from_obj[:3, 3] - truths[2][:3, 3]) < 0.006


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_backends_agree_end_to_end(pose_bank, pose_frames, backend):
    """numpy and torch run the same float32 field: the same estimate."""
    if backend == "torch":
        pytest.importorskip("torch")
    bf = pose_frames[3]
    config = PoseConfig().with_filter(particles=1000, backend=backend)
    est, _ = estimate_pose(
        bf.frame, bf.box_xyxy, pose_bank.pose_filter(bf.object_name, config), np.random.default_rng(0)
    )
    ref, _ = estimate_pose(
        bf.frame,
        bf.box_xyxy,
        pose_bank.pose_filter(bf.object_name, config.with_filter(backend="numpy")),
        np.random.default_rng(0),
    )
    np.testing.assert_allclose(est.T_cam_from_obj, ref.T_cam_from_obj, atol=1e-5)


def test_compiled_scorer_matches_numpy_within_its_quantisation(pose_bank, pose_frames):
    """The numba scorer reads the packed field (distance coherence in 1/254 steps): scores within its quantisation
    of numpy's on random and on concentrated particles, and the default (numba) estimate succeeds."""
    from pointglip_data.pose.likelihood import Observation, score_particles
    from pointglip_data.pose.rotations import perturb_rotations, random_rotations

    bf = pose_frames[0]
    config = PoseConfig()
    assert config.filter.backend == "numba"
    pose_filter = pose_bank.pose_filter(bf.object_name, config)
    segment = segment_object(bf.frame, bf.box_xyxy, config.segment, np.random.default_rng(0))
    obs = Observation.from_segment(segment, 128, np.random.default_rng(0))
    rng = np.random.default_rng(5)
    T = bf.rendered.T_cam_from_object
    near = perturb_rotations(np.repeat(T[None, :3, :3], 2000, 0), 0.05, rng)
    for rot, t, concentrated in [
        (random_rotations(2000, rng), segment.centroid + rng.normal(0, 0.01, (2000, 3)), False),
        (near, T[:3, 3] + rng.normal(0, 0.002, (2000, 3)), True),
    ]:
        for lik in (config.likelihood, config.likelihood.__class__(use_curvature=False, use_hsv=False)):
            field = (
                pose_filter.field
                if lik == config.likelihood
                else pose_bank.pose_filter(
                    bf.object_name, config.with_likelihood(use_curvature=False, use_hsv=False)
                ).field
            )
            a = score_particles(rot, t, obs, field, lik, "numpy")
            b = score_particles(rot, t, obs, field, lik, "numba")
            # Quantisation moves a point's coherence by at most 1/508; a point on a voxel boundary may fall into
            # the neighbouring voxel under the other float32 evaluation order (rare, 1/N of the mean each).
            assert np.abs(a - b).mean() <= 1 / 508 and np.abs(a - b).max() <= 1 / 508 + 2 / len(obs.points_cam)
            assert a.max() > 0.3 or not concentrated  # near the truth the scores are high: not zeros compared
    est, _ = estimate_pose(bf.frame, bf.box_xyxy, pose_filter, np.random.default_rng(0))
    assert errors_of(pose_bank, bf, est.T_cam_from_obj).success
