"""Template building: sample a coloured point cloud from a mesh, optionally align and merge partial scans to it by
ICP, or register coloured scans alone to each other (coloured ICP and a pose graph); voxel filter, estimate
normals and curvature, and pick keypoints by farthest point sampling.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from pointglip_data.errors import PoseInputError, require
from pointglip_data.pose.checks import check_mesh, check_template_extent, open3d_quiet
from pointglip_data.pose.config import TemplateSettings
from pointglip_data.pose.features import farthest_point_sampling, normals_and_curvature, voxel_filter
from pointglip_data.pose.records import Template


def sample_mesh(
    vertices: np.ndarray,
    triangles: np.ndarray,
    face_colors: np.ndarray,
    n: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`n` points sampled uniformly by area on a mesh, with their face's colour and outward normal.

    vertices: (V, 3); triangles: (F, 3); face_colors: (F, 3) RGB in [0, 1]. Returns points (n, 3),
    colors (n, 3), normals (n, 3).
    """
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    cross = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    face = rng.choice(len(triangles), size=n, p=area / area.sum())
    r1 = np.sqrt(rng.random(n))[:, None]
    r2 = rng.random(n)[:, None]
    points = (1 - r1) * a[face] + r1 * (1 - r2) * b[face] + r1 * r2 * c[face]
    normals = cross[face] / np.maximum(2 * area[face], 1e-300)[:, None]
    return points, np.asarray(face_colors, dtype=np.float64)[face], normals


def align_scan_icp(
    scan_points: np.ndarray,
    reference_points: np.ndarray,
    reference_normals: np.ndarray,
    T_init: np.ndarray,
    distance: float,
) -> tuple[np.ndarray, float]:
    """Point-to-plane ICP (Open3D) of a partial scan onto the reference cloud from `T_init` (4x4,
    T_ref_from_scan). Returns the refined T_ref_from_scan and the ICP fitness (share of scan points matched)."""
    o3d = require("open3d", "pose")
    reg = o3d.pipelines.registration
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(scan_points))
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(reference_points))
    target.normals = o3d.utility.Vector3dVector(reference_normals)
    result = reg.registration_icp(
        source,
        target,
        distance,
        np.asarray(T_init, dtype=np.float64),
        reg.TransformationEstimationPointToPlane(),
        reg.ICPConvergenceCriteria(max_iteration=50),
    )
    return np.asarray(result.transformation), float(result.fitness)


def build_template(
    points: np.ndarray,
    colors: np.ndarray,
    normals: np.ndarray | None,
    settings: TemplateSettings,
    rng: np.random.Generator,
    *,
    symmetry: str = "none",
    name: str = "template",
    where: str = "template",
) -> Template:
    """Voxel filter a coloured cloud in its object frame, estimate normals (when not given) and curvature, and pick
    `settings.keypoints` keypoints by farthest point sampling; PoseInputError naming `where` when fewer points are
    left than keypoints requested."""
    points = np.asarray(points, dtype=np.float64)
    if normals is None:
        points, colors = voxel_filter(points, settings.voxel_size, colors)
        normals, curvature = normals_and_curvature(points, settings.feature_radius)
        # Without a mesh, orient normals away from the cloud's centre (right for the convex-ish objects scanned).
        flip = np.einsum("nd,nd->n", normals, points - points.mean(axis=0)) < 0
        normals[flip] *= -1
    else:
        points, colors, normals = voxel_filter(points, settings.voxel_size, colors, normals)
        normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        _, curvature = normals_and_curvature(points, settings.feature_radius)
    if len(points) < settings.keypoints:
        raise PoseInputError(
            f"{where}: only {len(points)} points after the {settings.voxel_size * 1000:g} mm voxel filter, fewer than "
            f"the {settings.keypoints} keypoints requested (lower --keypoints or --voxel)"
        )
    keypoints = farthest_point_sampling(points, settings.keypoints, rng)
    return Template(
        points,
        np.clip(colors, 0, 1),
        normals,
        curvature,
        keypoints,
        settings.voxel_size,
        settings.feature_radius,
        symmetry,
        name,
    )


def template_from_mesh(
    vertices: np.ndarray,
    triangles: np.ndarray,
    face_colors: np.ndarray,
    settings: TemplateSettings,
    rng: np.random.Generator,
    *,
    scans: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = (),
    symmetry: str = "none",
    name: str = "template",
    where: str = "mesh",
) -> tuple[Template, list[float]]:
    """A template from a coloured mesh, with optional partial scans merged in.

    scans: (points_scan (M, 3), colors (M, 3), T_obj_from_scan_init (4, 4)) each; every scan is aligned to the
    mesh's sampled cloud by point-to-plane ICP and its points (with their observed colours) are added. Returns the
    template and each scan's ICP fitness.
    """
    vertices, triangles = check_mesh(vertices, triangles, where)
    check_template_extent(vertices[triangles.reshape(-1)], where)
    points, colors, normals = sample_mesh(vertices, triangles, face_colors, settings.samples, rng)
    fitness = []
    all_points, all_colors, all_normals = [points], [colors], [normals]
    for scan_points, scan_colors, T_init in scans:
        T, fit = align_scan_icp(scan_points, points, normals, T_init, settings.icp_distance)
        fitness.append(fit)
        aligned = scan_points @ T[:3, :3].T + T[:3, 3]
        # Scan points take the normal of their nearest mesh sample: measured colour, modelled geometry.
        _, nearest = cKDTree(points).query(aligned)
        all_points.append(aligned)
        all_colors.append(np.asarray(scan_colors, dtype=np.float64))
        all_normals.append(normals[nearest])
    template = build_template(
        np.concatenate(all_points),
        np.concatenate(all_colors),
        np.concatenate(all_normals),
        settings,
        rng,
        symmetry=symmetry,
        name=name,
        where=where,
    )
    return template, fitness


@dataclass(frozen=True)
class ScanRegistration:
    """How scans were merged into a template: T_first_from_scan (S, 4, 4) after the pose graph, the pairwise
    coloured-ICP fitness {(i, j): share of scan i's points matched in scan j}, and T_first_from_obj (4, 4): the
    template's object frame (axes of the first scan, origin at the merged cloud's centroid)."""

    T_first_from_scan: np.ndarray
    pair_fitness: dict
    T_first_from_obj: np.ndarray


def _o3d_cloud(points: np.ndarray, colors: np.ndarray, normals: np.ndarray):
    o3d = require("open3d", "pose")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.colors = o3d.utility.Vector3dVector(colors)
    cloud.normals = o3d.utility.Vector3dVector(normals)
    return cloud


def register_scans(
    scans: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    T_first_from_scan_init: list[np.ndarray],
    distance_m: float,
    min_fitness: float,
    names: list[str],
) -> tuple[np.ndarray, dict]:
    """Register coloured scans (points (M, 3), colours (M, 3) in [0, 1], normals (M, 3)) to the first one: for every
    pair, point-to-plane ICP from the initial poses, refined by coloured ICP (Park et al. 2017, Open3D) where that
    does not worsen the geometric fit, correspondences up to `distance_m`; then Open3D's pose-graph optimisation
    (consecutive pairs as odometry, the others as uncertain loop closures, as in its multiway registration).

    Every scan after the first must match some other scan with ICP fitness >= `min_fitness`, or PoseInputError
    names it. Returns T_first_from_scan (S, 4, 4) and the pairwise fitness."""
    o3d = require("open3d", "pose")
    reg = o3d.pipelines.registration

    clouds = [_o3d_cloud(*scan) for scan in scans]
    inits = [np.asarray(T, dtype=np.float64) for T in T_first_from_scan_init]
    graph = reg.PoseGraph()
    graph.nodes.append(reg.PoseGraphNode(np.eye(4)))
    odometry = np.eye(4)
    fitness: dict = {}
    with open3d_quiet():
        for s in range(len(clouds)):
            for t in range(s + 1, len(clouds)):
                init = np.linalg.solve(inits[t], inits[s])  # T_t_from_s from the initial poses
                # Geometry first, then coloured ICP from its result; the coloured result is kept only where it does
                # not worsen the geometric fit: on uniformly coloured faces the colour term lets scans slide
                # (measured in test_pose_template: 0.02 rad of point-to-plane ICP became 0.05-0.1 rad).
                geometric = reg.registration_icp(
                    clouds[s],
                    clouds[t],
                    distance_m,
                    init,
                    reg.TransformationEstimationPointToPlane(),
                    reg.ICPConvergenceCriteria(max_iteration=50),
                )
                result = geometric
                if geometric.fitness > 0:  # coloured ICP raises without correspondences
                    colored = reg.registration_colored_icp(
                        clouds[s],
                        clouds[t],
                        distance_m,
                        np.asarray(geometric.transformation),
                        reg.TransformationEstimationForColoredICP(),
                        reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=50),
                    )
                    if colored.fitness >= geometric.fitness and colored.inlier_rmse <= 1.02 * geometric.inlier_rmse:
                        result = colored
                T = np.asarray(result.transformation)
                fitness[(s, t)] = float(result.fitness)
                info = reg.get_information_matrix_from_point_clouds(clouds[s], clouds[t], distance_m, T)
                if t == s + 1:
                    odometry = T @ odometry  # T_t_from_first
                    graph.nodes.append(reg.PoseGraphNode(np.linalg.inv(odometry)))
                    graph.edges.append(reg.PoseGraphEdge(s, t, T, info, uncertain=False))
                else:
                    graph.edges.append(reg.PoseGraphEdge(s, t, T, info, uncertain=True))
        for j in range(1, len(clouds)):
            best = max(f for (a, b), f in fitness.items() if j in (a, b))
            if best < min_fitness:
                raise PoseInputError(
                    f"{names[j]}: scan registration failed (best coloured-ICP fitness {best:.3f} with any other scan, "
                    f"below {min_fitness:g}); give it an initial pose or more overlap"
                )
        reg.global_optimization(
            graph,
            reg.GlobalOptimizationLevenbergMarquardt(),
            reg.GlobalOptimizationConvergenceCriteria(),
            reg.GlobalOptimizationOption(
                max_correspondence_distance=distance_m, edge_prune_threshold=0.25, reference_node=0
            ),
        )
    poses = np.stack([np.asarray(node.pose) for node in graph.nodes])
    return np.linalg.solve(poses[0], poses), fitness  # the first scan's frame, exactly


def template_from_clouds(
    clouds: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    settings: TemplateSettings,
    rng: np.random.Generator,
    *,
    initial_poses: list[np.ndarray] | None = None,
    min_fitness: float = 0.3,
    names: list[str] | None = None,
    symmetry: str = "none",
    name: str = "template",
) -> tuple[Template, ScanRegistration]:
    """A template from coloured scans alone (no mesh).

    clouds: (points (M, 3) metres, colours (M, 3) in [0, 1], viewpoint (3,) the sensor's position) per scan, in
    the scan's own frame (non-finite points are dropped). One scan is used as it is; several are registered to the
    first (`register_scans`, initial poses T_first_from_scan or identity) and merged. Normals face each scan's
    sensor; the merged cloud is voxel filtered, and its origin moved to its centroid (rotations in the filter are
    about the origin, so it must lie on the object). PoseInputError names the scan that is empty or fails to
    register.
    """
    names = names or [f"scan {i}" for i in range(len(clouds))]
    if not clouds:
        raise PoseInputError("template: no scans given")
    prepared = []
    for (points, colors, viewpoint), where in zip(clouds, names):
        points = np.asarray(points, dtype=np.float64)
        ok = np.all(np.isfinite(points), axis=1)
        if ok.sum() < settings.keypoints:
            raise PoseInputError(
                f"{where}: only {int(ok.sum())} valid points, fewer than the {settings.keypoints} keypoints requested"
            )
        pts, cols = voxel_filter(points[ok], settings.voxel_size, np.asarray(colors, dtype=np.float64)[ok])
        normals, _ = normals_and_curvature(pts, settings.feature_radius, viewpoint=np.asarray(viewpoint, np.float64))
        prepared.append((pts, np.clip(cols, 0, 1), normals))
    inits = [np.eye(4)] * len(prepared) if initial_poses is None else list(initial_poses)
    if len(inits) != len(prepared):
        raise PoseInputError(f"template: {len(inits)} initial poses for {len(prepared)} scans")
    if len(prepared) == 1:
        poses, fitness = np.eye(4)[None], {}
    else:
        poses, fitness = register_scans(prepared, inits, 1.5 * settings.voxel_size, min_fitness, names)
    points = np.concatenate([p @ T[:3, :3].T + T[:3, 3] for (p, _, _), T in zip(prepared, poses)])
    normals = np.concatenate([n @ T[:3, :3].T for (_, _, n), T in zip(prepared, poses)])
    colors = np.concatenate([c for _, c, _ in prepared])
    centre = points.mean(axis=0)
    template = build_template(
        points - centre, colors, normals, settings, rng, symmetry=symmetry, name=name, where=names[0]
    )
    T_first_from_obj = np.eye(4)
    T_first_from_obj[:3, 3] = centre
    return template, ScanRegistration(poses, fitness, T_first_from_obj)
