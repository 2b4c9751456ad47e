"""The pose stage's file-level steps, one function each: build a template file, estimate a pose into pose.json,
render a synthetic frame with its ground truth, and score a pose.json against that ground truth. The CLI parses
flags, calls one of these and prints; a script can call them the same way.

Every function reads and checks all its inputs before it writes anything, refuses to replace existing outputs
unless `overwrite`, and writes atomically.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pointglip_data.errors import OutputError, PoseInputError, UsageError
from pointglip_data.pose.config import PoseConfig, TemplateSettings
from pointglip_data.pose.records import PoseEstimate, RGBDFrame, Segment, Template

PathLike = str | os.PathLike[str]
RENDER_FILES = ("color.png", "depth.png", "intrinsics.json", "box.json", "mesh.ply", "scene.pcd", "gt_pose.json")


def refuse_existing(paths: list[Path], overwrite: bool) -> None:
    """OutputError for the first of `paths` that exists, unless `overwrite`."""
    for path in paths:
        if path.exists() and not overwrite:
            raise OutputError(f"{path}: already exists; pass --overwrite to replace it")


# --- frames -------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LoadedFrame:
    """A frame and where it came from: inputs (file names by role) and, for a cloud without --intrinsics, the
    least-squares intrinsics fit (intrinsics_fit: {"rms_px", "max_px", "points"})."""

    frame: RGBDFrame
    inputs: dict[str, str | None]
    intrinsics_fit: dict[str, float] | None = None


def load_frame(
    *,
    color: PathLike | None = None,
    depth: PathLike | None = None,
    intrinsics: PathLike | None = None,
    cloud: PathLike | None = None,
    depth_scale: float = 1000.0,
) -> LoadedFrame:
    """An RGB-D frame from a colour image + depth image + intrinsics, or from an organized XYZRGB(A) point cloud
    (PCD; intrinsics recovered from it, or from `intrinsics` when given). UsageError on a mix that cannot work."""
    from pointglip_data.pose.cloud import frame_from_organized_cloud, load_point_cloud
    from pointglip_data.pose.io import load_color, load_depth, load_intrinsics

    if cloud is not None:
        if color is not None or depth is not None:
            raise UsageError("give either --cloud or --color/--depth, not both")
        pc = load_point_cloud(cloud)
        K = load_intrinsics(intrinsics) if intrinsics is not None else None
        frame, fit = frame_from_organized_cloud(pc, K, str(cloud))
        inputs = {"cloud": str(cloud), "intrinsics": None if intrinsics is None else str(intrinsics)}
        summary = None if fit is None else {"rms_px": fit.rms_px, "max_px": fit.max_px, "points": fit.points}
        return LoadedFrame(frame, inputs, summary)
    missing = [name for name, v in (("--color", color), ("--depth", depth), ("--intrinsics", intrinsics)) if v is None]
    if missing:
        raise UsageError(f"give --cloud, or --color, --depth and --intrinsics (missing {', '.join(missing)})")
    depth_m = load_depth(depth, depth_scale)
    rgb = load_color(color)
    K = load_intrinsics(intrinsics)
    frame = RGBDFrame.checked(rgb, depth_m, K, where=f"{depth} vs {color}")
    return LoadedFrame(frame, {"color": str(color), "depth": str(depth), "intrinsics": str(intrinsics)})


# --- estimate -----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EstimateRun:
    """What `estimate_to_files` computed: the pose.json record and the objects behind it."""

    record: dict[str, Any]
    estimate: PoseEstimate
    segment: Segment
    template: Template
    loaded: LoadedFrame


def estimate_to_files(
    *,
    template: PathLike,
    config: PoseConfig,
    box: PathLike | None = None,
    color: PathLike | None = None,
    depth: PathLike | None = None,
    intrinsics: PathLike | None = None,
    cloud: PathLike | None = None,
    depth_scale: float = 1000.0,
    category: int | None = None,
    image_id: int | None = None,
    prior: PathLike | None = None,
    out: PathLike | None = None,
    overlay: PathLike | None = None,
    overwrite: bool = False,
) -> EstimateRun:
    """Estimate the template's pose in a frame (files) and write pose.json (`out`) and an overlay PNG when asked.

    With `config.use_box` False no box is read (the whole frame is the segment). Bad input raises PoseInputError
    naming the file and the field before anything is written."""
    from pointglip_data.io.jsonio import write_json
    from pointglip_data.io.schema import validate
    from pointglip_data.pose.io import load_box, load_template
    from pointglip_data.pose.particle_filter import Particles, PoseFilter
    from pointglip_data.pose.pipeline import estimate_pose
    from pointglip_data.pose.result import pose_record, read_pose

    config = config.check()
    if box is None and config.use_box:
        raise UsageError("give --box (a box or detections JSON), or --no-box to run on the whole frame")
    outputs = [Path(p) for p in (out, overlay) if p is not None]
    refuse_existing(outputs, overwrite)
    loaded = load_frame(color=color, depth=depth, intrinsics=intrinsics, cloud=cloud, depth_scale=depth_scale)
    box_xyxy, box_source = (None, None) if not config.use_box else load_box(box, category, image_id)
    tpl = load_template(template)
    pose_filter = PoseFilter(tpl, config)
    prior_particles = Particles.from_pose(read_pose(prior)) if prior is not None else None
    estimate, segment = estimate_pose(
        loaded.frame, box_xyxy, pose_filter, np.random.default_rng(config.seed), prior=prior_particles, where=str(box)
    )
    inputs = {
        "color": None,
        "depth": None,
        "intrinsics": None,
        **loaded.inputs,
        "box": None if not config.use_box else str(box),
        "template": str(template),
        "prior": None if prior is None else str(prior),
    }
    record = pose_record(estimate, segment, tpl, config, inputs, box_xyxy, box_source)
    if loaded.intrinsics_fit is not None:
        record["intrinsics"] = {
            "from": "cloud",
            "K": np.round(loaded.frame.intrinsic, 6).tolist(),
            **{k: round(float(v), 6) for k, v in loaded.intrinsics_fit.items()},
        }
    validate(record, "pose")
    if overlay is not None:  # the picture first: pose.json then never exists without it
        from pointglip_data.pose.overlay import save_overlay

        title = (
            f"{tpl.name}: {segment.stats['points']} segment points, {config.filter.particles} particles, "
            f"score {estimate.score:.3f}"
        )
        save_overlay(overlay, loaded.frame, segment, tpl, estimate.T_cam_from_obj, title=title)
    if out is not None:
        write_json(out, record)
    return EstimateRun(record, estimate, segment, tpl, loaded)


# --- template -----------------------------------------------------------------------------------------------------


def template_to_file(
    out: PathLike,
    settings: TemplateSettings,
    *,
    mesh: PathLike | None = None,
    scans: list[PathLike] = (),
    clouds: list[PathLike] = (),
    cloud_poses: list[PathLike] = (),
    min_fitness: float = 0.3,
    symmetry: str = "none",
    name: str | None = None,
    seed: int = 0,
    overwrite: bool = False,
) -> tuple[Template, dict[str, Any]]:
    """Build a template from a mesh (plus optional scans aligned to it) or from coloured clouds alone, and write
    `out` (.npz) with a .ply beside it. Returns the template and a summary (also the file's header metadata)."""
    from pointglip_data.io.jsonio import read_json
    from pointglip_data.pose.cloud import load_point_cloud
    from pointglip_data.pose.io import load_mesh, load_scan, save_template
    from pointglip_data.pose.scenes import SYMMETRIES
    from pointglip_data.pose.template import template_from_clouds, template_from_mesh

    out = Path(out)
    if out.suffix.lower() != ".npz":
        raise UsageError(f"--out {out}: the template file must end in .npz")
    if (mesh is None) == (not clouds):
        raise UsageError("give --mesh (optionally with --scan) or --cloud (one or more), not both")
    if scans and mesh is None:
        raise UsageError("--scan aligns scans to a --mesh; to build from scans alone use --cloud")
    if cloud_poses and len(cloud_poses) != len(clouds) - 1:
        raise UsageError(
            f"--cloud-pose: give one per --cloud after the first ({len(clouds) - 1}), got {len(cloud_poses)}"
        )
    if symmetry not in SYMMETRIES:
        raise UsageError(f"--symmetry {symmetry!r}: choose one of {', '.join(SYMMETRIES)}")
    refuse_existing([out, out.with_suffix(".ply")], overwrite)
    rng = np.random.default_rng(seed)
    meta: dict[str, Any] = {"settings": dataclasses.asdict(settings), "seed": seed}
    if mesh is not None:
        colored = load_mesh(mesh, symmetry)
        loaded_scans = [(*load_scan(p), np.eye(4)) for p in scans]
        template, fitness = template_from_mesh(
            colored.vertices,
            colored.triangles,
            colored.face_colors,
            settings,
            rng,
            scans=loaded_scans,
            symmetry=symmetry,
            name=name or colored.name,
            where=str(mesh),
        )
        meta.update(mesh=str(mesh), scans=[str(p) for p in scans], scan_icp_fitness=fitness)
    else:
        sources = []
        for path in clouds:
            pc = load_point_cloud(path)
            sources.append((pc.points, pc.colors / 255.0, pc.viewpoint[:3]))
        poses = [np.eye(4)]
        for path in cloud_poses:
            T = np.asarray(read_json(path, error=PoseInputError, what="pose file"), dtype=np.float64)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise PoseInputError(f"{path}: a scan pose must be a finite 4x4 matrix T_first_from_scan")
            poses.append(T)
        template, registration = template_from_clouds(
            sources,
            settings,
            rng,
            initial_poses=poses if cloud_poses else None,
            min_fitness=min_fitness,
            names=[str(p) for p in clouds],
            symmetry=symmetry,
            name=name or Path(clouds[0]).stem,
        )
        meta.update(
            clouds=[str(p) for p in clouds],
            T_first_from_scan=np.round(registration.T_first_from_scan, 9).tolist(),
            T_first_from_obj=np.round(registration.T_first_from_obj, 9).tolist(),
            pair_fitness={f"{a}-{b}": round(f, 4) for (a, b), f in registration.pair_fitness.items()},
        )
    ply = save_template(template, out, meta)
    summary = {
        "template": str(out),
        "ply": str(ply),
        "name": template.name,
        "points": int(len(template.points_obj)),
        "keypoints": int(len(template.keypoints)),
        "diameter_m": round(template.diameter, 6),
        "curvature_mean": round(float(template.curvature.mean()), 6),
    }
    if mesh is not None:
        summary["scan_icp_fitness"] = [round(f, 4) for f in meta["scan_icp_fitness"]]
    else:
        summary["pair_fitness"] = meta["pair_fitness"]
        summary["T_first_from_obj"] = meta["T_first_from_obj"]
    return template, summary


# --- render -------------------------------------------------------------------------------------------------------


def render_to_folder(
    out: PathLike, object_name: str = "l_block", seed: int = 0, noise: bool = True, overwrite: bool = False
) -> dict[str, Any]:
    """Render a synthetic frame into `out`: color.png, depth.png (16-bit mm), intrinsics.json, box.json, mesh.ply,
    scene.pcd (the same frame as an organized XYZRGB cloud, binary_compressed) and gt_pose.json (the truth)."""
    from pointglip_data.io.jsonio import write_json
    from pointglip_data.pose.cloud import organized_cloud_from_frame
    from pointglip_data.pose.io import save_color, save_depth_png, save_mesh
    from pointglip_data.pose.pcd import write_pcd
    from pointglip_data.pose.scenes import OBJECT_NAMES, SceneSettings, SensorNoise, render_benchmark_frame

    if object_name not in OBJECT_NAMES:
        raise UsageError(f"--object {object_name!r}: choose one of {', '.join(OBJECT_NAMES)}")
    out = Path(out)
    refuse_existing([out / n for n in RENDER_FILES], overwrite)
    settings = SceneSettings(noise=SensorNoise() if noise else SensorNoise.none())
    frame = render_benchmark_frame(object_name, np.random.default_rng(seed), settings)
    out.mkdir(parents=True, exist_ok=True)
    rgbd = RGBDFrame.checked(frame.color, frame.depth_m, frame.intrinsic)
    save_color(out / "color.png", frame.color)
    save_depth_png(out / "depth.png", frame.depth_m)
    write_json(out / "intrinsics.json", np.round(frame.intrinsic, 6).tolist())
    write_json(out / "box.json", frame.box_xyxy.tolist())
    save_mesh(frame.mesh, out / "mesh.ply")
    # The cloud holds the depth PNG's millimetre values, so both inputs describe the same frame.
    rgbd_mm = RGBDFrame(rgbd.color, np.rint(rgbd.depth_m * 1000).astype(np.float32) / 1000, rgbd.intrinsic)
    cloud = organized_cloud_from_frame(rgbd_mm)
    write_pcd(out / "scene.pcd", cloud.points, cloud.colors, width=cloud.width, height=cloud.height)
    truth = {
        "object": object_name,
        "symmetry": frame.mesh.symmetry,
        "T_cam_from_obj": np.round(frame.T_cam_from_object, 9).tolist(),
        "box_xyxy": frame.box_xyxy.tolist(),
        "visible_fraction": round(frame.visible_fraction, 4),
        "seed": seed,
    }
    write_json(out / "gt_pose.json", truth)
    return truth


# --- score --------------------------------------------------------------------------------------------------------


def score_pose_file(pose: PathLike, truth: PathLike, symmetry: str | None = None) -> dict[str, Any]:
    """Position and rotation error of a pose.json against a ground truth (gt_pose.json from `pose render`, or any
    JSON with "T_cam_from_obj"), and success by the benchmark's thresholds (position < 1 cm, rotation < 0.2 rad).
    The rotation error honours the object's symmetry (`symmetry`, else the truth's "symmetry" field)."""
    from pointglip_data.io.jsonio import read_json
    from pointglip_data.pose.metrics import SUCCESS_POSITION_M, SUCCESS_ROTATION_RAD, rotation_error
    from pointglip_data.pose.result import check_rigid, read_pose
    from pointglip_data.pose.scenes import SYMMETRIES

    if symmetry is not None and symmetry not in SYMMETRIES:
        raise UsageError(f"--symmetry {symmetry!r}: choose one of {', '.join(SYMMETRIES)}")
    T = read_pose(pose)
    data = read_json(truth, error=PoseInputError, what="ground-truth pose file")
    if not isinstance(data, dict) or "T_cam_from_obj" not in data:
        raise PoseInputError(f"{truth}: field 'T_cam_from_obj' missing (expected gt_pose.json from `pose render`)")
    T_true = np.asarray(data["T_cam_from_obj"], dtype=np.float64) if _numeric(data["T_cam_from_obj"]) else None
    if T_true is None:
        raise PoseInputError(f"{truth}: field 'T_cam_from_obj' must be a finite 4x4 matrix")
    check_rigid(T_true, f"{truth}: field 'T_cam_from_obj'")  # a transposed or zero-rotation truth is not scored
    sym = symmetry or data.get("symmetry", "none")
    if sym not in SYMMETRIES:
        raise PoseInputError(f"{truth}: field 'symmetry' is {sym!r}; expected one of {', '.join(SYMMETRIES)}")
    position = float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]))
    rotation = rotation_error(T[:3, :3], T_true[:3, :3], sym)
    return {
        "pose": str(pose),
        "truth": str(truth),
        "symmetry": sym,
        "position_error_m": round(position, 9),
        "rotation_error_rad": round(rotation, 9),
        "success": bool(position < SUCCESS_POSITION_M and rotation < SUCCESS_ROTATION_RAD),
        "thresholds": {"position_m": SUCCESS_POSITION_M, "rotation_rad": SUCCESS_ROTATION_RAD},
    }


def _numeric(value: object) -> bool:
    try:
        np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return False
    return True
