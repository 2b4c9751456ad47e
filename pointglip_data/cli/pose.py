"""`pointglip pose`: 6-DoF object pose from RGB-D by a particle filter (template, estimate, render)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import typer

from pointglip_data.cli.console import make_table, print_json, stdout
from pointglip_data.errors import OutputError, UsageError

HELP = """6-DoF object pose from an RGB-D frame and a 2D box, by a particle filter over a template point cloud
(distance, curvature and HSV colour criteria), as in pick-and-place vision. A demo on a synthetic frame:

\b
  pointglip pose render --object l_block --out demo
  pointglip pose template --mesh demo/mesh.ply --out tpl.npz
  pointglip pose estimate --color demo/color.png --depth demo/depth.png
      --intrinsics demo/intrinsics.json --box demo/box.json --template tpl.npz
      --out pose.json --overlay pose.png
"""

TEMPLATE_HELP = """Build a template from a coloured mesh (PLY/OBJ/STL): sample points by area with their face colours,
optionally align coloured partial scans (PLY point clouds roughly in the mesh's frame) to it by point-to-plane ICP
and merge them, voxel filter, estimate normals and curvature (l0 / (l0 + l1 + l2) of the local covariance) and
pick --keypoints by farthest point sampling.

\b
Writes --out (.npz: points, colours, normals, curvature, keypoint indices and a header) and a .ply point cloud
beside it. The template keeps the mesh's frame: estimated poses map mesh coordinates into the camera.
"""

ESTIMATE_HELP = """Estimate the pose of a template in an RGB-D frame and write pose.json (schemas/pose.schema.json).

\b
  --color       colour image, PNG or JPG
  --depth       depth: 16-bit PNG in millimetres (--depth-scale units per metre, 0 = no reading) or .npy in metres
  --intrinsics  JSON 3x3 matrix \\[\\[fx, 0, cx], \\[0, fy, cy], \\[0, 0, 1]] (or {"camera_intrinsic": ...})
  --box         JSON \\[x1, y1, x2, y2] in pixels, or a COCO results list \\[{"bbox": \\[x, y, w, h], "category_id",
                "score"}] (the best-scoring detection of --category is used)
  --template    a template .npz from `pointglip pose template`

Steps: back-project the box's pixels, voxel filter, remove the table (RANSAC on a ring of pixels around the box),
keep one DBSCAN cluster (the one filling the box, weighted by the template's colours), then run the particle
filter (uniform random orientations around the segment, annealed weights, resampling with shrinking Gaussian
noise, KLD-adaptive particle count) and optionally refine by ICP. --no-box runs on the whole frame (no 2D
preprocessing). --prior tracks from a previous pose.json. Bad input: one line naming the file, exit code 7.
"""

RENDER_HELP = """Render a synthetic RGB-D frame of a benchmark object (l_block, box, cylinder) on a table with
distractors and maybe an occluder (Open3D CPU ray casting, Kinect-like depth noise and dropouts).

\b
Writes into --out: color.png, depth.png (16-bit, millimetres), intrinsics.json, box.json (the object's tight
visible box), mesh.ply (the object's coloured mesh) and gt_pose.json (true T_cam_from_obj).
"""


def register(app: typer.Typer) -> None:
    """Add `pointglip pose` and its subcommands to `app`."""
    pose_app = typer.Typer(
        name="pose",
        help=HELP,
        no_args_is_help=True,
        add_completion=False,
        context_settings={"help_option_names": ["-h", "--help"]},
    )
    pose_app.command("template", help=TEMPLATE_HELP, no_args_is_help=True)(template_command)
    pose_app.command("estimate", help=ESTIMATE_HELP, no_args_is_help=True)(estimate_command)
    pose_app.command("render", help=RENDER_HELP, no_args_is_help=True)(render_command)
    app.add_typer(pose_app, name="pose")


def _refuse_existing(paths: list[Path], overwrite: bool) -> None:
    for path in paths:
        if path.exists() and not overwrite:
            raise OutputError(f"{path}: already exists; pass --overwrite to replace it")


def template_command(
    mesh: Path = typer.Option(..., "--mesh", help="Coloured mesh (PLY/OBJ/STL, vertex colours).", show_default=False),
    out: Path = typer.Option(
        ..., "--out", help="Template file to write (.npz; a .ply is written beside it).", show_default=False
    ),
    scan: list[Path] | None = typer.Option(
        None,
        "--scan",
        help="Coloured partial scan (PLY point cloud, roughly in the mesh's frame); repeatable.",
        show_default=False,
    ),
    samples: int = typer.Option(20000, "--samples", help="Points sampled on the mesh before the voxel filter."),
    voxel: float = typer.Option(0.004, "--voxel", help="Voxel filter edge (m); use the same for segments."),
    radius: float = typer.Option(0.012, "--radius", help="Neighbourhood radius (m) for normals and curvature."),
    keypoints: int = typer.Option(256, "--keypoints", help="Keypoints picked by farthest point sampling."),
    symmetry: str = typer.Option(
        "none", "--symmetry", help="Object symmetry for the metrics: none, axis_z, axis_z_flip."
    ),
    name: str | None = typer.Option(
        None, "--name", help="Template name recorded in pose.json (default: the mesh file's stem).", show_default=False
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the sampling."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing template."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Print nothing but warnings and errors."),
) -> None:
    import numpy as np

    from pointglip_data.pose.config import TemplateSettings
    from pointglip_data.pose.io import load_mesh, load_scan, save_template
    from pointglip_data.pose.template import template_from_mesh

    if out.suffix.lower() != ".npz":
        raise UsageError(f"--out {out}: the template file must end in .npz")
    if samples < 1 or voxel <= 0 or radius <= 0 or keypoints < 1:
        raise UsageError("--samples and --keypoints must be >= 1, --voxel and --radius > 0")
    _refuse_existing([out, out.with_suffix(".ply")], overwrite)
    settings = TemplateSettings(samples=samples, voxel_size=voxel, feature_radius=radius, keypoints=keypoints)
    colored = load_mesh(mesh, symmetry)
    scans = [(*load_scan(p), np.eye(4)) for p in scan or []]
    template, fitness = template_from_mesh(
        colored.vertices,
        colored.triangles,
        colored.face_colors,
        settings,
        np.random.default_rng(seed),
        scans=scans,
        symmetry=symmetry,
        name=name or colored.name,
        where=str(mesh),
    )
    meta = {
        "mesh": str(mesh),
        "scans": [str(p) for p in scan or []],
        "scan_icp_fitness": fitness,
        "settings": dataclasses.asdict(settings),
        "seed": seed,
    }
    ply = save_template(template, out, meta)
    summary = {
        "template": str(out),
        "ply": str(ply),
        "name": template.name,
        "points": int(len(template.points_obj)),
        "keypoints": int(len(template.keypoints)),
        "diameter_m": round(template.diameter, 6),
        "curvature_mean": round(float(template.curvature.mean()), 6),
        "scan_icp_fitness": [round(f, 4) for f in fitness],
    }
    if json_out:
        print_json(summary)
    elif not quiet:
        rows = [(k, v) for k, v in summary.items()]
        stdout().print(make_table("pose template", ["field", "value"], rows))


def estimate_command(
    color: Path = typer.Option(..., "--color", help="Colour image (PNG/JPG).", show_default=False),
    depth: Path = typer.Option(
        ..., "--depth", help="Depth: 16-bit PNG (mm, see --depth-scale) or .npy (metres).", show_default=False
    ),
    intrinsics: Path = typer.Option(..., "--intrinsics", help="Intrinsics JSON (3x3 list).", show_default=False),
    template: Path = typer.Option(
        ..., "--template", help="Template .npz from `pointglip pose template`.", show_default=False
    ),
    box: Path | None = typer.Option(
        None, "--box", help="Box JSON \\[x1, y1, x2, y2] or a COCO results list.", show_default=False
    ),
    out: Path | None = typer.Option(
        None, "--out", help="pose.json to write (nothing is written without it).", show_default=False
    ),
    category: int | None = typer.Option(
        None, "--category", help="category_id to take from a COCO results list.", show_default=False
    ),
    image_id: int | None = typer.Option(
        None, "--image-id", help="image_id to take from a COCO results list.", show_default=False
    ),
    depth_scale: float = typer.Option(1000.0, "--depth-scale", help="Depth PNG units per metre (1000 = millimetres)."),
    no_box: bool = typer.Option(False, "--no-box", help="No 2D preprocessing: run on the whole frame."),
    particles: int = typer.Option(3000, "--particles", help="Particles (the maximum when KLD adapts the count)."),
    iterations: int = typer.Option(8, "--iterations", help="Filter iterations (resample + diffuse)."),
    points: int = typer.Option(128, "--points", help="Segment points scored per particle."),
    sigma_t: float = typer.Option(
        0.01, "--sigma-t", help="Resampling noise on translation (m) at the first iteration."
    ),
    sigma_r: float = typer.Option(0.4, "--sigma-r", help="Resampling noise on rotation (rad) at the first iteration."),
    shrink: float = typer.Option(0.6, "--shrink", help="Noise factor per iteration (1 = constant noise)."),
    kld: bool = typer.Option(True, "--kld/--no-kld", help="Adapt the particle count by KLD sampling."),
    refine_icp: bool = typer.Option(False, "--refine-icp", help="Refine the estimate by point-to-plane ICP."),
    no_distance: bool = typer.Option(False, "--no-distance", help="Switch off the distance criterion (gate only)."),
    no_curvature: bool = typer.Option(False, "--no-curvature", help="Switch off the curvature criterion."),
    no_hsv: bool = typer.Option(False, "--no-hsv", help="Switch off the HSV colour criterion."),
    cluster: str = typer.Option("iou", "--cluster", help="Cluster to keep: iou (fills the box), centre, largest."),
    backend: str = typer.Option("numpy", "--backend", help="Scoring backend: numpy or torch (CPU)."),
    prior: Path | None = typer.Option(
        None, "--prior", help="Previous pose.json: track from it instead of searching.", show_default=False
    ),
    overlay: Path | None = typer.Option(
        None, "--overlay", help="Also write a PNG of the segment and the template at the estimate.", show_default=False
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of every random choice."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace existing --out / --overlay files."),
    json_out: bool = typer.Option(False, "--json", help="Print pose.json on stdout (no table)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Print nothing but warnings and errors."),
) -> None:
    import numpy as np

    from pointglip_data.io.jsonio import write_json
    from pointglip_data.io.schema import validate
    from pointglip_data.pose.config import PoseConfig
    from pointglip_data.pose.io import load_box, load_color, load_depth, load_intrinsics, load_template
    from pointglip_data.pose.particle_filter import Particles, PoseFilter
    from pointglip_data.pose.pipeline import estimate_pose
    from pointglip_data.pose.records import RGBDFrame
    from pointglip_data.pose.result import pose_record, read_pose

    if box is None and not no_box:
        raise UsageError("give --box (a box or detections JSON), or --no-box to run on the whole frame")
    _refuse_existing([p for p in (out, overlay) if p is not None], overwrite)
    config = (
        PoseConfig(seed=seed)
        .with_changes(
            use_box=not no_box,
            **{
                "filter.particles": particles,
                "filter.iterations": iterations,
                "filter.points": points,
                "filter.sigma_translation_m": sigma_t,
                "filter.sigma_rotation_rad": sigma_r,
                "filter.shrink": shrink,
                "filter.kld": kld,
                "filter.refine_icp": refine_icp,
                "filter.backend": backend,
                "likelihood.use_distance": not no_distance,
                "likelihood.use_curvature": not no_curvature,
                "likelihood.use_hsv": not no_hsv,
                "segment.cluster": cluster,
            },
        )
        .check()
    )
    rgb = load_color(color)
    depth_m = load_depth(depth, depth_scale)
    K = load_intrinsics(intrinsics)
    frame = RGBDFrame.checked(rgb, depth_m, K, where=f"{depth} vs {color}")
    box_xyxy, box_source = (None, None) if no_box else load_box(box, category, image_id)
    tpl = load_template(template)
    pose_filter = PoseFilter(tpl, config)
    prior_particles = Particles.from_pose(read_pose(prior)) if prior is not None else None
    estimate, segment = estimate_pose(
        frame,
        box_xyxy,
        pose_filter,
        np.random.default_rng(seed),
        prior=prior_particles,
        where=str(box),
    )
    inputs = {
        "color": str(color),
        "depth": str(depth),
        "intrinsics": str(intrinsics),
        "box": None if box is None or no_box else str(box),
        "template": str(template),
        "prior": None if prior is None else str(prior),
    }
    record = pose_record(estimate, segment, tpl, config, inputs, box_xyxy, box_source)
    validate(record, "pose")
    if out is not None:
        write_json(out, record)
    if overlay is not None:
        from pointglip_data.pose.overlay import save_overlay

        title = (
            f"{tpl.name}: {segment.stats['points']} segment points, {config.filter.particles} particles, "
            f"score {estimate.score:.3f}"
        )
        save_overlay(overlay, frame, segment, tpl, estimate.T_cam_from_obj, title=title)
    if json_out:
        print_json(record)
    elif not quiet:
        pose = record["pose"]
        t = pose["translation_m"]
        rows = [
            ("object", tpl.name),
            ("translation (m)", ", ".join(f"{v:.4f}" for v in t)),
            ("rotation (w, x, y, z)", ", ".join(f"{v:.4f}" for v in pose["rotation_wxyz"])),
            ("spread (mm, rad)", f"{1000 * float(np.linalg.norm(estimate.spread_m)):.2f}, {estimate.spread_rad:.4f}"),
            ("score", f"{estimate.score:.4f}"),
            ("segment points", segment.stats["points"]),
            ("particles per iteration", " ".join(str(c) for c in estimate.particle_counts)),
            *((f"time {k} (ms)", f"{v:.1f}") for k, v in estimate.timings_ms.items()),
        ]
        if out is not None:
            rows.append(("written", str(out)))
        stdout().print(make_table("pose estimate", ["field", "value"], rows))


def render_command(
    out: Path = typer.Option(..., "--out", help="Folder to write the frame into.", show_default=False),
    object_name: str = typer.Option("l_block", "--object", help="Object: l_block, box or cylinder."),
    seed: int = typer.Option(0, "--seed", help="Seed of the scene layout and the sensor noise."),
    noise: bool = typer.Option(True, "--noise/--no-noise", help="Simulate depth noise, dropouts and pixel noise."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a frame already in --out."),
    json_out: bool = typer.Option(False, "--json", help="Print the ground truth as JSON."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Print nothing but warnings and errors."),
) -> None:
    import numpy as np

    from pointglip_data.io.jsonio import write_json
    from pointglip_data.pose.io import save_color, save_depth_png, save_mesh
    from pointglip_data.pose.scenes import OBJECT_NAMES, SceneSettings, SensorNoise, render_benchmark_frame

    if object_name not in OBJECT_NAMES:
        raise UsageError(f"--object {object_name!r}: choose one of {', '.join(OBJECT_NAMES)}")
    names = ("color.png", "depth.png", "intrinsics.json", "box.json", "mesh.ply", "gt_pose.json")
    _refuse_existing([out / n for n in names], overwrite)
    settings = SceneSettings(noise=SensorNoise() if noise else SensorNoise.none())
    frame = render_benchmark_frame(object_name, np.random.default_rng(seed), settings)
    save_color(out / "color.png", frame.color)
    save_depth_png(out / "depth.png", frame.depth_m)
    write_json(out / "intrinsics.json", np.round(frame.intrinsic, 6).tolist())
    write_json(out / "box.json", frame.box_xyxy.tolist())
    save_mesh(frame.mesh, out / "mesh.ply")
    truth = {
        "object": object_name,
        "symmetry": frame.mesh.symmetry,
        "T_cam_from_obj": np.round(frame.T_cam_from_object, 9).tolist(),
        "box_xyxy": frame.box_xyxy.tolist(),
        "visible_fraction": round(frame.visible_fraction, 4),
        "seed": seed,
    }
    write_json(out / "gt_pose.json", truth)
    if json_out:
        print_json(truth)
    elif not quiet:
        rows = [
            ("object", object_name),
            ("folder", str(out)),
            ("box_xyxy", truth["box_xyxy"]),
            ("visible fraction", truth["visible_fraction"]),
            ("translation (m)", ", ".join(f"{v:.4f}" for v in frame.T_cam_from_object[:3, 3])),
        ]
        stdout().print(make_table("pose render", ["field", "value"], rows))
