"""Template building: mesh sampling, scan merging by ICP, keypoints, the mesh checks and the .npz round trip."""

from __future__ import annotations

import numpy as np
import pytest

from pointglip_data.errors import PoseInputError
from pointglip_data.pose.config import TemplateSettings
from pointglip_data.pose.io import load_template, save_template
from pointglip_data.pose.rotations import rotvec_to_matrix
from pointglip_data.pose.scenes import make_object
from pointglip_data.pose.template import check_mesh, sample_mesh, template_from_mesh


def test_mesh_samples_lie_on_faces_with_outward_normals_and_face_colours():
    mesh = make_object("box")  # 6 x 4 x 10 cm, centred
    points, colors, normals = sample_mesh(
        mesh.vertices, mesh.triangles, mesh.face_colors, 5000, np.random.default_rng(0)
    )
    half = np.array([0.03, 0.02, 0.05])
    # Every sample is on the surface: one coordinate at +-half, the others inside.
    on_face = np.isclose(np.abs(points), half, atol=1e-9)
    assert np.all(on_face.sum(axis=1) >= 1) and np.all(np.abs(points) <= half + 1e-9)
    assert np.all(np.einsum("nd,nd->n", normals, points) > 0)  # outward
    top = np.isclose(points[:, 2], 0.05)
    assert np.allclose(colors[top], mesh.face_colors[-1])  # the top cap's colour
    # Sampling is by area: the two 6 x 4 caps hold 24 / 248 of the surface.
    assert abs(top.mean() - 24 / 248) < 0.02


def test_template_keypoints_normals_and_curvature():
    mesh = make_object("l_block")
    settings = TemplateSettings(samples=8000, keypoints=128)
    template, fitness = template_from_mesh(
        mesh.vertices, mesh.triangles, mesh.face_colors, settings, np.random.default_rng(1)
    )
    assert fitness == []
    assert len(template.keypoints) == 128 and len(set(template.keypoints.tolist())) == 128
    np.testing.assert_allclose(np.linalg.norm(template.normals_obj, axis=1), 1.0, atol=1e-9)
    # Points away from edges (on this small L-block, a third of them) are flat; edges and corners curve.
    assert np.percentile(template.curvature, 25) < 1e-6 and np.percentile(template.curvature, 90) > 0.05
    # The voxel filter leaves one centroid per 4 mm voxel (a centroid exactly on a face may round to the next).
    cells = np.floor(template.points_obj / settings.voxel_size).astype(np.int64)
    assert len(np.unique(cells, axis=0)) >= 0.99 * len(template.points_obj)


def test_partial_scans_are_aligned_by_icp_and_merged():
    mesh = make_object("box")
    rng = np.random.default_rng(2)
    points, colors, normals = sample_mesh(mesh.vertices, mesh.triangles, mesh.face_colors, 6000, rng)
    visible = points[:, 0] > 0  # one side of the box, as a scanner would see it
    T_true = np.eye(4)
    T_true[:3, :3] = rotvec_to_matrix(np.array([0.03, -0.02, 0.04]))
    T_true[:3, 3] = [0.004, -0.003, 0.002]
    scan_points = (points[visible] - T_true[:3, 3]) @ T_true[:3, :3]  # the scan's frame: T_obj_from_scan = T_true
    settings = TemplateSettings(samples=8000, keypoints=64)
    merged, fitness = template_from_mesh(
        mesh.vertices,
        mesh.triangles,
        mesh.face_colors,
        settings,
        rng,
        scans=[(scan_points, np.full_like(scan_points, 0.25), np.eye(4))],
    )
    alone, _ = template_from_mesh(mesh.vertices, mesh.triangles, mesh.face_colors, settings, np.random.default_rng(2))
    assert fitness[0] > 0.95
    # Aligned scan points coincide with the mesh: the merged template is no bigger than the mesh's bounding box.
    assert np.all(np.abs(merged.points_obj).max(axis=0) < np.array([0.03, 0.02, 0.05]) + 0.002)
    assert len(merged.points_obj) >= len(alone.points_obj) * 0.95


def test_mesh_checks():
    good = make_object("box")
    check_mesh(good.vertices, good.triangles)
    with pytest.raises(PoseInputError, match="m.ply: mesh is empty"):
        check_mesh(np.zeros((0, 3)), np.zeros((0, 3)), "m.ply")
    with pytest.raises(PoseInputError, match="degenerate"):
        line = np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2.0]]) * 0.01
        check_mesh(line, np.array([[0, 1, 2]]), "m.ply")
    with pytest.raises(PoseInputError, match="out of range"):
        check_mesh(good.vertices, good.triangles + 1000, "m.ply")
    bad = good.vertices.copy()
    bad[0, 0] = np.nan
    with pytest.raises(PoseInputError, match="non-finite"):
        check_mesh(bad, good.triangles, "m.ply")


def test_fewer_points_than_keypoints_is_an_error():
    mesh = make_object("cylinder")
    with pytest.raises(PoseInputError, match="fewer than the 100000 keypoints"):
        template_from_mesh(
            mesh.vertices,
            mesh.triangles,
            mesh.face_colors,
            TemplateSettings(keypoints=100000),
            np.random.default_rng(0),
            where="cyl.ply",
        )


def test_template_round_trip_and_bad_files(tmp_path):
    mesh = make_object("cylinder")
    template, _ = template_from_mesh(
        mesh.vertices,
        mesh.triangles,
        mesh.face_colors,
        TemplateSettings(samples=5000, keypoints=32),
        np.random.default_rng(3),
        symmetry="axis_z_flip",
        name="cyl",
    )
    ply = save_template(template, tmp_path / "cyl.npz")
    assert ply.exists()
    back = load_template(tmp_path / "cyl.ply")  # the .ply path finds the .npz beside it
    for name in ("points_obj", "colors", "normals_obj", "curvature", "keypoints"):
        np.testing.assert_array_equal(getattr(back, name), getattr(template, name))
    assert (back.symmetry, back.name, back.voxel_size) == ("axis_z_flip", "cyl", template.voxel_size)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(PoseInputError, match="junk.npz: not a template"):
        load_template(tmp_path / "junk.npz")
    np.savez(tmp_path / "partial.npz", points_obj=template.points_obj)
    with pytest.raises(PoseInputError, match="header"):
        load_template(tmp_path / "partial.npz")
    with pytest.raises(PoseInputError, match="not found"):
        load_template(tmp_path / "missing.npz")


def _side_scans(rng, motions):
    """Partial views of the L-block's sampled surface (colours of its faces): scan k keeps the points on faces
    turned towards a viewpoint 0.6 m away at k * 50 degrees azimuth and 35 degrees elevation (neighbouring views
    share faces), and is handed over moved by motions[k] (T_scan_from_obj)."""
    from pointglip_data.geometry.transforms import apply_transform

    mesh = make_object("l_block")
    points, colors, normals = sample_mesh(mesh.vertices, mesh.triangles, mesh.face_colors, 12000, rng)
    scans = []
    for k, T in enumerate(motions):
        a, e = np.radians(50) * k, np.radians(35)
        eye = 0.6 * np.array([np.cos(a) * np.cos(e), np.sin(a) * np.cos(e), np.sin(e)])
        keep = np.einsum("nd,nd->n", normals, eye - points) > 0
        scans.append((apply_transform(T, points[keep]), colors[keep], apply_transform(T, eye[None])[0]))
    return mesh, scans


def test_templates_from_several_scans_are_registered_by_coloured_icp_and_a_pose_graph():
    from pointglip_data.geometry.transforms import apply_transform, make_transform
    from pointglip_data.pose.template import template_from_clouds

    rng = np.random.default_rng(0)
    motions = [
        np.eye(4),
        make_transform(rotvec_to_matrix(np.array([0.0, 0.02, 0.04])), np.array([0.004, -0.002, 0.001])),
        make_transform(rotvec_to_matrix(np.array([0.03, 0.0, -0.03])), np.array([-0.003, 0.004, -0.002])),
    ]
    mesh, scans = _side_scans(rng, motions)
    template, reg = template_from_clouds(scans, TemplateSettings(), rng, names=["a.pcd", "b.pcd", "c.pcd"])
    assert set(reg.pair_fitness) == {(0, 1), (0, 2), (1, 2)} and min(reg.pair_fitness.values()) > 0.7
    for k, T in enumerate(motions):  # T_first_from_scan recovers the motions (scan 0 is the reference)
        expected = motions[0] @ np.linalg.inv(T)
        np.testing.assert_allclose(reg.T_first_from_scan[k][:3, 3], expected[:3, 3], atol=0.0025)
        assert (
            np.degrees(
                np.arccos(np.clip((np.trace(reg.T_first_from_scan[k][:3, :3].T @ expected[:3, :3]) - 1) / 2, -1, 1))
            )
            < 2.0
        )
    # The merged template lies on the mesh (origin at the centroid: T_first_from_obj says where).
    from scipy.spatial import cKDTree

    on_mesh = apply_transform(reg.T_first_from_obj, template.points_obj)
    dense, _, _ = sample_mesh(mesh.vertices, mesh.triangles, mesh.face_colors, 60000, rng)
    assert np.median(cKDTree(dense).query(on_mesh)[0]) < 0.0015
    assert abs(template.points_obj.mean(axis=0)).max() < 0.006  # the raw centroid; voxel centroids shift it a little


def test_a_scan_that_registers_with_nothing_is_named():
    from pointglip_data.pose.template import template_from_clouds

    rng = np.random.default_rng(1)
    _, scans = _side_scans(rng, [np.eye(4), np.eye(4)])
    far = (scans[1][0] + [0.5, 0.0, 0.0], scans[1][1], scans[1][2])  # half a metre away: no overlap at all
    with pytest.raises(PoseInputError, match=r"far\.pcd: scan registration failed"):
        template_from_clouds([scans[0], far], TemplateSettings(), rng, names=["near.pcd", "far.pcd"])
