"""`pointglip pose`: 6-DoF object pose from RGB-D by a particle filter (template, estimate, render, score).

Each command parses its flags, calls one function of `pointglip_data.pose.workflow` and prints the result.
"""

from __future__ import annotations

from pathlib import Path

import typer

from pointglip_data.cli.console import make_table, print_json, stdout
from pointglip_data.errors import UsageError

HELP = """6-DoF object pose from an RGB-D frame (or an organized XYZRGB point cloud) and a 2D box, by a particle
filter over a template point cloud (distance, curvature and HSV colour criteria), as in pick-and-place vision.

\b
A demo on a synthetic frame (render writes the frame, its ground truth and a scene.pcd):
  pointglip pose render --object l_block --out demo
  pointglip pose template --mesh demo/mesh.ply --out tpl.npz
  pointglip pose estimate --color demo/color.png --depth demo/depth.png
      --intrinsics demo/intrinsics.json --box demo/box.json
      --template tpl.npz --out pose.json
  pointglip pose score pose.json demo/gt_pose.json

\b
The same frame as a point cloud (intrinsics recovered from it):
  pointglip pose estimate --cloud demo/scene.pcd --box demo/box.json
      --template tpl.npz --out pose.json --overwrite
"""

TEMPLATE_HELP = """Build a template point cloud (points, colours, normals, curvature, keypoints) from a coloured mesh or
from coloured scans alone.

\b
--mesh M [--scan S ...]   sample the mesh (PLY/OBJ/STL) by area with its face colours;
                          scans (PLY/PCD, roughly in the mesh's frame) are aligned to it
                          by point-to-plane ICP and merged.
--cloud A [--cloud B ...] coloured point clouds (PCD or PLY) only: one is used as it is;
                          several are registered to the first by coloured ICP (from
                          --cloud-pose or identity) and a pose graph, and merged.

The template's origin is the merged cloud's centroid (axes of the first scan); the summary's T_first_from_obj says
where that lies in the first scan's frame.

Then voxel filter, normals, curvature (l0 / (l0 + l1 + l2) of the local covariance) and --keypoints by farthest
point sampling. Writes --out (.npz) and a .ply point cloud beside it. A scan that registers with no other scan
(fitness below --min-fitness) stops with exit code 7 naming it.
"""

ESTIMATE_HELP = """Estimate the pose of a template in an RGB-D frame and write pose.json (schemas/pose.schema.json).

\b
  --color       colour image, PNG or JPG
  --depth       depth: 16-bit PNG in millimetres (--depth-scale units per metre,
                0 = no reading) or .npy in metres
  --intrinsics  JSON 3x3 matrix \\[\\[fx, 0, cx], \\[0, fy, cy], \\[0, 0, 1]]
                (or {"camera_intrinsic": ...})
  --cloud       instead of the three above: an organized XYZRGB/XYZRGBA PCD (ascii,
                binary or binary_compressed; NaN = no reading); intrinsics recovered
                by least squares (or --intrinsics)
  --box         JSON \\[x1, y1, x2, y2] in pixels, or a COCO results list
                \\[{"bbox": \\[x, y, w, h], "category_id", "score"}] (the best-scoring
                detection of --category is used)
  --template    a template .npz from `pointglip pose template`

Steps: back-project the box's pixels, voxel filter, remove the table (RANSAC on a ring of pixels around the box),
keep one DBSCAN cluster (the one filling the box, weighted by the template's colours), then run the particle
filter (uniform random orientations around the segment, annealed weights, resampling with shrinking Gaussian
noise, KLD-adaptive particle count) and optionally refine by ICP. --no-box runs on the whole frame (no 2D
preprocessing). --prior tracks from a previous pose.json. Bad input: one line naming the file, exit code 7.
"""

RENDER_HELP = """Render a synthetic RGB-D frame of a benchmark object (l_block, box, cylinder) on a table with
distractors and maybe an occluder (Open3D CPU ray casting, Kinect-like depth noise and dropouts).

Writes into --out: color.png, depth.png (16-bit, millimetres), intrinsics.json, box.json (the object's tight
visible box), mesh.ply (the object's coloured mesh), scene.pcd (the same frame as an organized XYZRGB cloud) and
gt_pose.json (true T_cam_from_obj; `pointglip pose score` compares a pose.json with it).
"""

SCORE_HELP = """Score a pose.json against a ground-truth pose (gt_pose.json from `pointglip pose render`): position
error (m), rotation error (rad, modulo the object's symmetry) and success by the benchmark's thresholds (position
< 1 cm and rotation < 0.2 rad). Exit code 0 either way; --json prints the record.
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
    commands = [
        ("template", TEMPLATE_HELP, "Build a template from a coloured mesh or from coloured scans.", template_command),
        ("estimate", ESTIMATE_HELP, "Estimate a template's pose in an RGB-D frame or point cloud.", estimate_command),
        ("render", RENDER_HELP, "Render a synthetic frame with its ground-truth pose.", render_command),
        ("score", SCORE_HELP, "Score a pose.json against a ground-truth pose.", score_command),
    ]
    for name, text, short, function in commands:
        pose_app.command(name, help=text, short_help=short, no_args_is_help=True)(function)
    app.add_typer(pose_app, name="pose")


def _summary_table(title: str, record: dict, json_out: bool, quiet: bool) -> None:
    if json_out:
        print_json(record)
    elif not quiet:
        stdout().print(make_table(title, ["field", "value"], list(record.items())))


def template_command(
    out: Path = typer.Option(
        ..., "--out", help="Template file to write (.npz; a .ply is written beside it).", show_default=False
    ),
    mesh: Path | None = typer.Option(
        None, "--mesh", help="Coloured mesh (PLY/OBJ/STL, vertex colours).", show_default=False
    ),
    scan: list[Path] | None = typer.Option(
        None,
        "--scan",
        help="With --mesh: a coloured partial scan (PLY/PCD, roughly in the mesh's frame); repeatable.",
        show_default=False,
    ),
    cloud: list[Path] | None = typer.Option(
        None, "--cloud", help="Without a mesh: a coloured scan (PCD/PLY); repeatable.", show_default=False
    ),
    cloud_pose: list[Path] | None = typer.Option(
        None,
        "--cloud-pose",
        help="Initial pose (JSON 4x4 T_first_from_scan) of each --cloud after the first (default identity).",
        show_default=False,
    ),
    min_fitness: float = typer.Option(0.3, "--min-fitness", help="Coloured-ICP fitness a scan must reach."),
    samples: int = typer.Option(20000, "--samples", help="Points sampled on the mesh before the voxel filter."),
    voxel: float = typer.Option(0.004, "--voxel", help="Voxel filter edge (m); use the same for segments."),
    radius: float = typer.Option(0.012, "--radius", help="Neighbourhood radius (m) for normals and curvature."),
    keypoints: int = typer.Option(256, "--keypoints", help="Keypoints picked by farthest point sampling."),
    symmetry: str = typer.Option(
        "none",
        "--symmetry",
        metavar="[none|axis_z|axis_z_flip]",
        help="Object symmetry for the metrics: none, axis_z, axis_z_flip.",
    ),
    name: str | None = typer.Option(
        None, "--name", help="Template name recorded in pose.json (default: the file's stem).", show_default=False
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the sampling."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing template."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Print nothing but warnings and errors."),
) -> None:
    from pointglip_data.pose.config import TemplateSettings
    from pointglip_data.pose.workflow import template_to_file

    if samples < 1 or voxel <= 0 or radius <= 0 or keypoints < 1:
        raise UsageError("--samples and --keypoints must be >= 1, --voxel and --radius > 0")
    if not 0 <= min_fitness <= 1:
        raise UsageError(f"--min-fitness must be in [0, 1], got {min_fitness:g}")
    settings = TemplateSettings(samples=samples, voxel_size=voxel, feature_radius=radius, keypoints=keypoints)
    _, summary = template_to_file(
        out,
        settings,
        mesh=mesh,
        scans=scan or [],
        clouds=cloud or [],
        cloud_poses=cloud_pose or [],
        min_fitness=min_fitness,
        symmetry=symmetry,
        name=name,
        seed=seed,
        overwrite=overwrite,
    )
    _summary_table("pose template", summary, json_out, quiet)


def estimate_command(
    template: Path = typer.Option(
        ..., "--template", help="Template .npz from `pointglip pose template`.", show_default=False
    ),
    color: Path | None = typer.Option(None, "--color", help="Colour image (PNG/JPG).", show_default=False),
    depth: Path | None = typer.Option(
        None, "--depth", help="Depth: 16-bit PNG (mm, see --depth-scale) or .npy (metres).", show_default=False
    ),
    intrinsics: Path | None = typer.Option(
        None, "--intrinsics", help="Intrinsics JSON (3x3 list); optional with --cloud.", show_default=False
    ),
    cloud: Path | None = typer.Option(
        None, "--cloud", help="Organized XYZRGB(A) PCD instead of --color/--depth/--intrinsics.", show_default=False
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
    cluster: str = typer.Option(
        "iou",
        "--cluster",
        metavar="[iou|centre|largest]",
        help="Cluster to keep: iou (fills the box), centre, largest.",
    ),
    backend: str = typer.Option(
        "numba", "--backend", metavar="[numba|numpy|torch]", help="Scoring backend: numba (compiled), numpy or torch."
    ),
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

    from pointglip_data.pose.config import FilterSettings, LikelihoodSettings, PoseConfig, SegmentSettings
    from pointglip_data.pose.workflow import estimate_to_files

    if not (np.isfinite(depth_scale) and depth_scale > 0):
        raise UsageError(f"--depth-scale must be a positive number of depth units per metre, got {depth_scale:g}")
    config = PoseConfig(
        segment=SegmentSettings(cluster=cluster),
        likelihood=LikelihoodSettings(use_distance=not no_distance, use_curvature=not no_curvature, use_hsv=not no_hsv),
        filter=FilterSettings(
            particles=particles,
            iterations=iterations,
            points=points,
            sigma_translation_m=sigma_t,
            sigma_rotation_rad=sigma_r,
            shrink=shrink,
            kld=kld,
            refine_icp=refine_icp,
            backend=backend,
        ),
        use_box=not no_box,
        seed=seed,
    )
    run = estimate_to_files(
        template=template,
        config=config,
        box=None if no_box else box,
        color=color,
        depth=depth,
        intrinsics=intrinsics,
        cloud=cloud,
        depth_scale=depth_scale,
        category=category,
        image_id=image_id,
        prior=prior,
        out=out,
        overlay=overlay,
        overwrite=overwrite,
    )
    if json_out:
        print_json(run.record)
        return
    if quiet:
        return
    est, pose = run.estimate, run.record["pose"]
    rows = [
        ("object", run.template.name),
        ("translation (m)", ", ".join(f"{v:.4f}" for v in pose["translation_m"])),
        ("rotation (w, x, y, z)", ", ".join(f"{v:.4f}" for v in pose["rotation_wxyz"])),
        ("spread (mm, rad)", f"{1000 * float(np.linalg.norm(est.spread_m)):.2f}, {est.spread_rad:.4f}"),
        ("score", f"{est.score:.4f}"),
        ("segment points", run.segment.stats["points"]),
        ("particles per iteration", " ".join(str(c) for c in est.particle_counts)),
        *((f"time {k} (ms)", f"{v:.1f}") for k, v in est.timings_ms.items()),
    ]
    fit = run.loaded.intrinsics_fit
    if fit is not None:
        K = run.loaded.frame.intrinsic
        rows.append(
            (
                "intrinsics from the cloud",
                f"fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} cx {K[0, 2]:.2f} cy {K[1, 2]:.2f}; "
                f"RMS residual {fit['rms_px']:.4f} px over {fit['points']} points",
            )
        )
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
    from pointglip_data.pose.workflow import render_to_folder

    truth = render_to_folder(out, object_name, seed, noise, overwrite)
    if json_out:
        print_json(truth)
    elif not quiet:
        t = [row[3] for row in truth["T_cam_from_obj"][:3]]
        rows = [
            ("object", object_name),
            ("folder", str(out)),
            ("box_xyxy", truth["box_xyxy"]),
            ("visible fraction", truth["visible_fraction"]),
            ("translation (m)", ", ".join(f"{v:.4f}" for v in t)),
        ]
        stdout().print(make_table("pose render", ["field", "value"], rows))


def score_command(
    pose: Path = typer.Argument(..., help="pose.json from `pointglip pose estimate`.", show_default=False),
    truth: Path = typer.Argument(
        ..., help="Ground truth: gt_pose.json from `pointglip pose render`.", show_default=False
    ),
    symmetry: str | None = typer.Option(
        None,
        "--symmetry",
        metavar="[none|axis_z|axis_z_flip]",
        help="Override the truth's symmetry: none, axis_z, axis_z_flip.",
        show_default=False,
    ),
    json_out: bool = typer.Option(False, "--json", help="Print the scores as JSON."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Print nothing but warnings and errors."),
) -> None:
    from pointglip_data.pose.workflow import score_pose_file

    result = score_pose_file(pose, truth, symmetry)
    if json_out:
        print_json(result)
    elif not quiet:
        rows = [
            ("pose", result["pose"]),
            ("truth", result["truth"]),
            ("symmetry", result["symmetry"]),
            ("position error (mm)", f"{1000 * result['position_error_m']:.2f}"),
            ("rotation error (rad)", f"{result['rotation_error_rad']:.4f}"),
            ("success (< 10 mm and < 0.2 rad)", "yes" if result["success"] else "no"),
        ]
        stdout().print(make_table("pose score", ["field", "value"], rows))
