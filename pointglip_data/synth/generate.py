"""Write a synthetic dataset in the official nuScenes layout: `generate(SynthConfig(...), out_dir)`.

DIR/
  v1.0-synth/*.json          the 13 tables (the official devkit loads them unchanged)
  samples/LIDAR_TOP/*.pcd.bin, sweeps/LIDAR_TOP/*.pcd.bin, samples/CAM_*/*.jpg, maps/*.png
  v1.0-synth/splits.json     the devkit's custom splits: synth_train / synth_val scene names
  synthetic/config.json      how it was made; synthetic/splits.json: train/val scene names
  synthetic/visibility.parquet  per (sample, camera, annotation): ground-truth visible fraction in that camera

Each scene draws from its own random streams (seed, scene index), so scenes can be made in parallel and the same
arguments always give byte-identical files.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
import re
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from pointglip_data import __version__
from pointglip_data.errors import OutputError, UsageError
from pointglip_data.geometry.boxes3d import points_in_boxes, transform_boxes
from pointglip_data.geometry.transforms import (
    apply_transform,
    invert_transform,
    make_transform,
    matrix_to_quaternion,
    yaw_to_quaternion,
)
from pointglip_data.io.atomic import atomic_write_bytes
from pointglip_data.io.images import encode_image
from pointglip_data.io.jsonio import dumps_json, write_json
from pointglip_data.nuscenes.pcd import encode_pcd_bin
from pointglip_data.synth import rig
from pointglip_data.synth.categories import ATTRIBUTES, CATEGORIES, VISIBILITY_LEVELS
from pointglip_data.synth.layout import SceneLayout, actor_shapes, make_scene, merge_shapes
from pointglip_data.synth.sensors import (
    World,
    camera_ray_grid,
    cast_camera,
    render_camera,
    simulate_sweep,
    visible_fraction,
)

DEFAULT_VERSION = "v1.0-synth"
SCENE_START_US = 1_600_000_000_000_000
ANNOTATION_RANGE = 70.0  # metres from the ego within which objects are annotated (if seen by lidar or a camera)


MAX_SCENES = 1000
MAX_SAMPLES_PER_SCENE = 400
MAX_OBJECTS_PER_SCENE = 2000
MAX_KEYFRAMES = 50_000  # scenes x samples per scene
VERSION_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


@dataclass(frozen=True)
class SynthConfig:
    """Settings of one synthetic dataset (recorded in synthetic/config.json)."""

    scenes: int = 2
    samples_per_scene: int = 10
    seed: int = 0
    version: str = DEFAULT_VERSION
    objects_per_scene: int = 60
    sweeps: bool = True  # write the 20 Hz sweeps between keyframes (sweeps/LIDAR_TOP)
    camera_images: bool = True
    visibility_stride: int = 4  # pixels per ray of the visibility ray cast
    jpeg_quality: int = 90
    val_scenes: int | None = None  # default: max(1, scenes // 5) when scenes >= 2, else 0

    def validate(self) -> None:
        if self.scenes < 1:
            raise UsageError(f"--scenes must be >= 1, got {self.scenes}")
        if self.samples_per_scene < 1:
            raise UsageError(f"--samples-per-scene must be >= 1, got {self.samples_per_scene}")
        if self.objects_per_scene < 0:
            raise UsageError(f"--objects must be >= 0, got {self.objects_per_scene}")
        for option, value, most, why in (
            ("--scenes", self.scenes, MAX_SCENES, "nuScenes trainval has 850"),
            ("--samples-per-scene", self.samples_per_scene, MAX_SAMPLES_PER_SCENE, "a nuScenes scene has about 40"),
            ("--objects", self.objects_per_scene, MAX_OBJECTS_PER_SCENE, "a busy nuScenes scene has about 300"),
        ):
            if value > most:
                raise UsageError(f"{option} {value} is more than the {most} allowed ({why})")
        if self.scenes * self.samples_per_scene > MAX_KEYFRAMES:
            raise UsageError(
                f"--scenes {self.scenes} x --samples-per-scene {self.samples_per_scene} = "
                f"{self.scenes * self.samples_per_scene} keyframes, more than the {MAX_KEYFRAMES} allowed "
                "(nuScenes trainval has about 34,000)"
            )
        if self.visibility_stride < 1:
            raise UsageError(f"visibility_stride must be >= 1, got {self.visibility_stride}")
        if not 0 <= self.jpeg_quality <= 100:
            raise UsageError(f"jpeg_quality must be between 0 and 100, got {self.jpeg_quality}")
        if not VERSION_NAME.fullmatch(self.version) or self.version in (".", ".."):
            raise UsageError(
                f"--version {self.version!r}: the table folder's name must be one plain name (letters, digits, '.', "
                "'_', '-'; no path separator), e.g. v1.0-synth"
            )
        if self.val_scenes is not None and not 0 <= self.val_scenes <= self.scenes:
            raise UsageError(f"--val-scenes must be between 0 and {self.scenes}, got {self.val_scenes}")

    @property
    def num_val_scenes(self) -> int:
        if self.val_scenes is not None:
            return self.val_scenes
        return max(1, self.scenes // 5) if self.scenes >= 2 else 0


def coverage_categories(config: SynthConfig, index: int) -> list:
    """The classes scene `index` must show, so that every class is in the train *and* the val split.

    With G = min(train scenes, val scenes) (at least 1), class j goes to the scenes i with i mod G == j mod G: every
    residue appears among the first (train) and among the last (val) scenes.
    """
    n_val = config.num_val_scenes
    groups = max(1, min(config.scenes - n_val, n_val))
    return [c for j, c in enumerate(CATEGORIES) if j % groups == index % groups]


def token(seed: int, *parts: object) -> str:
    """A deterministic 32-hex token, unique per (seed, parts)."""
    return hashlib.md5("|".join([str(seed), *map(str, parts)]).encode()).hexdigest()


def scene_name(index: int) -> str:
    return f"synth-{index + 1:04d}"


# ---------------------------------------------------------------------------------------------------- the world
def world_at(layout: SceneLayout, t: float) -> World:
    """All solid geometry of a scene at time `t` (seconds from its start), global frame."""
    parts, centers, sizes, rotations, colours, refl = [], [], [], [], [], []
    for a in layout.actors:
        c, yaw = a.pose(layout.path, t)
        parts.append(actor_shapes(a, c[0], float(yaw[0]), a.index))
        centers.append(c[0])
        sizes.append(a.size_wlh)
        rotations.append(yaw_to_quaternion(yaw[0]))
        colours.append(a.colour_bgr)
        refl.append(a.category.reflectivity)
    sc = layout.scenery.shapes
    parts.append(sc)
    nb = len(sc.box_center)
    b_size = np.stack([2 * sc.box_half[:, 1], 2 * sc.box_half[:, 0], 2 * sc.box_half[:, 2]], axis=1)
    b_rot = matrix_to_quaternion(sc.box_rot) if nb else np.zeros((0, 4))
    p_size = np.stack([2 * sc.cyl_radius, 2 * sc.cyl_radius, 2 * sc.cyl_half_height], axis=1)
    p_rot = np.tile([1.0, 0, 0, 0], (len(sc.cyl_center), 1))
    return World(
        shapes=merge_shapes(parts),
        bounds_center=np.concatenate([np.array(centers).reshape(-1, 3), sc.box_center, sc.cyl_center]),
        bounds_size=np.concatenate([np.array(sizes).reshape(-1, 3), b_size, p_size]),
        bounds_rotation=np.concatenate([np.array(rotations).reshape(-1, 4), b_rot, p_rot]),
        colours_bgr=np.concatenate([np.array(colours, dtype=np.float64).reshape(-1, 3), layout.scenery.colours_bgr]),
        reflectivity=np.concatenate([np.array(refl, dtype=np.float64), layout.scenery.reflectivity]),
        num_actors=len(layout.actors),
    )


def ego_transform(layout: SceneLayout, t: float) -> np.ndarray:
    xy, yaw = layout.ego_pose(t)
    return make_transform(yaw_to_quaternion(yaw[0]), [xy[0, 0], xy[0, 1], 0.0])


def clear_line_of_sight(layout: SceneLayout, times: np.ndarray, rounds: int = 3) -> SceneLayout:
    """Drop the actors that hide every view of a class-coverage actor, so that each of the 23 classes is seen.

    A coverage actor that no camera sees at any of `times` loses its occluders (other, non-coverage actors that are
    the first hit inside its footprint); repeated a few times because the next occluder may stand behind.
    """
    for _ in range(rounds):
        coverage = [a.index for a in layout.actors if a.coverage]
        seen = dict.fromkeys(coverage, False)
        views: list[tuple[World, np.ndarray, np.ndarray, np.ndarray, int]] = []
        for t in times:
            world = world_at(layout, float(t))
            T_ego = ego_transform(layout, float(t))
            for spec in rig.CAMERA_SPECS:
                T_cam = T_ego @ make_transform(spec.rotation, spec.translation)
                result = cast_camera(world, T_cam, spec.K, rig.IMAGE_WIDTH, rig.IMAGE_HEIGHT, 8)
                visible, unoccluded = visible_fraction(result, world.num_actors)
                for i in coverage:
                    if visible[i]:
                        seen[i] = True
                    elif unoccluded[i]:
                        views.append((world, T_cam, spec.K, result.hit, i))
        hidden = {i for i, ok in seen.items() if not ok}
        drop: set[int] = set()
        for world, T_cam, K, hit, i in views:
            if i in hidden:
                drop |= {
                    o
                    for o in _occluders_of(world, T_cam, K, i, hit)
                    if o < len(layout.actors) and not layout.actors[o].coverage
                }
        if not drop:
            return layout
        keep = [a for a in layout.actors if a.index not in drop]
        layout = dataclasses.replace(
            layout,
            actors=[dataclasses.replace(a, index=i) for i, a in enumerate(keep)],
            scenery=_renumber_scenery(layout.scenery, -len(drop)),
        )
    return layout


def _occluders_of(world: World, T_cam: np.ndarray, K: np.ndarray, obj: int, hit: np.ndarray) -> set[int]:
    from pointglip_data.synth.raycast import object_distance

    shapes = world.shapes.transformed(invert_transform(T_cam))
    dirs = camera_ray_grid(K, rig.IMAGE_WIDTH, rig.IMAGE_HEIGHT, 8)
    mask = np.isfinite(object_distance(dirs, shapes, obj))
    return {int(h) for h in np.unique(hit[mask]) if h >= 0 and h != obj}


def _renumber_scenery(scenery, offset: int):
    sh = scenery.shapes
    return dataclasses.replace(
        scenery, shapes=dataclasses.replace(sh, box_obj=sh.box_obj + offset, cyl_obj=sh.cyl_obj + offset)
    )


def road_polygons(layout: SceneLayout) -> tuple[np.ndarray, np.ndarray]:
    """Ground quads (Q, 4, 3) global and their BGR colours (Q, 3): asphalt, sidewalks, lane markings."""
    path = layout.path
    polys = []
    s_values = np.arange(path.s[0], path.s[-1] - 4.0, 4.0)
    strips = [
        (-layout.road_half_width, layout.road_half_width, (70, 72, 75)),
        (layout.road_half_width, layout.sidewalk_outer, (150, 155, 160)),
        (-layout.sidewalk_outer, -layout.road_half_width, (150, 155, 160)),
    ]
    for s0 in s_values:
        for d0, d1, colour in strips:
            polys.append((_quad(path, s0, s0 + 4.0, d0, d1), colour))
        polys.append((_quad(path, s0, s0 + 4.0, -0.1, 0.1), (40, 200, 230)))  # centre line
        if int(s0) % 12 == 0:
            for d in (-3.5, 3.5):
                polys.append((_quad(path, s0, s0 + 3.0, d - 0.08, d + 0.08), (235, 235, 235)))
    return np.array([p for p, _ in polys]).reshape(-1, 4, 3), np.array([c for _, c in polys]).reshape(-1, 3)


def _quad(path, s0: float, s1: float, d0: float, d1: float) -> np.ndarray:
    xy, _ = path.pose(np.array([s0, s1, s1, s0]), np.array([d0, d0, d1, d1]))
    return np.concatenate([xy, np.full((4, 1), 0.01)], axis=1)


# ---------------------------------------------------------------------------------------------------- one scene
@dataclass
class SceneRows:
    """The table rows and side-file rows one scene contributes."""

    tables: dict[str, list[dict[str, Any]]]
    visibility: list[dict[str, Any]]


def generate_scene(config: SynthConfig, index: int, out: Path) -> SceneRows:
    """Simulate scene `index` and write its sensor files under `out`; return its table rows."""
    seed = config.seed
    n = config.samples_per_scene
    layout_rng = np.random.default_rng([seed, index, 0])
    jitter_rng = np.random.default_rng([seed, index, 3])
    must = coverage_categories(config, index)
    duration = (n - 1) / rig.KEYFRAME_RATE_HZ
    layout = make_scene(layout_rng, index, duration, config.objects_per_scene, must)
    layout = clear_line_of_sight(layout, np.linspace(0.0, duration, min(n, 4)))
    logfile = f"synth{seed}-{scene_name(index)}"
    start_us = SCENE_START_US + index * 1_000_000_000
    rows: dict[str, list[dict[str, Any]]] = {k: [] for k in _SCENE_TABLES}
    rows["calibrated_sensor"], cs_tokens = _calibrated_sensor_rows(seed, index)
    T_ego_from_lidar = make_transform(rig.LIDAR_SPEC.rotation, rig.LIDAR_SPEC.translation)
    ego_body = _ego_body_in_lidar(invert_transform(T_ego_from_lidar))
    roads = road_polygons(layout)
    steps_per_key = rig.LIDAR_RATE_HZ // rig.KEYFRAME_RATE_HZ if config.sweeps else 1
    n_sweeps = (n - 1) * steps_per_key + 1
    sample_tokens = [token(seed, "sample", index, k) for k in range(n)]
    sample_ts: list[int] = []
    lidar_sd: list[dict[str, Any]] = []
    ann_by_actor: dict[int, list[dict[str, Any]]] = {}
    vis_rows: list[dict[str, Any]] = []
    add_ego_pose = functools.partial(_append_ego_pose, rows["ego_pose"])
    for j in range(n_sweeps):
        is_key = j % steps_per_key == 0
        k = j // steps_per_key if is_key else None
        ts = _sweep_timestamp(j, steps_per_key, start_us, is_key, jitter_rng)
        t = (ts - start_us) * 1e-6
        T_global_from_ego = ego_transform(layout, t)
        T_global_from_lidar = T_global_from_ego @ T_ego_from_lidar
        world = world_at(layout, t)
        points = simulate_sweep(np.random.default_rng([seed, index, 1, j]), world, T_global_from_lidar, ego_body)
        folder = "samples" if is_key else "sweeps"
        filename = f"{folder}/LIDAR_TOP/{logfile}__LIDAR_TOP__{ts}.pcd.bin"
        atomic_write_bytes(out / filename, encode_pcd_bin(points), fsync=False)
        sd_token = token(seed, "sample_data", index, "LIDAR_TOP", j)
        add_ego_pose(sd_token, ts, T_global_from_ego)
        nearest_key = min(round(j / steps_per_key), n - 1)
        lidar_sd.append(
            _lidar_sample_data_row(sd_token, sample_tokens[nearest_key], cs_tokens["LIDAR_TOP"], ts, is_key, filename)
        )
        if not is_key:
            continue
        sample_ts.append(ts)
        _keyframe(
            config,
            layout,
            index,
            k,
            ts,
            start_us,
            points,
            T_global_from_lidar,
            T_global_from_ego,
            world,
            roads,
            sample_tokens[k],
            logfile,
            cs_tokens,
            rows,
            ann_by_actor,
            vis_rows,
            add_ego_pose,
            jitter_rng,
            out,
        )
    _link(lidar_sd)
    rows["sample_data"] = lidar_sd + rows["sample_data"]
    rows["sample"] = _sample_rows(sample_tokens, sample_ts, token(seed, "scene", index))
    rows["sample_annotation"], rows["instance"] = _annotation_and_instance_rows(layout, ann_by_actor)
    _add_log_scene_map(config, index, layout, sample_tokens, len(ann_by_actor), rows, out)
    return SceneRows(rows, vis_rows)


# the per-scene tables, in the order generate_scene fills them
_SCENE_TABLES = (
    "calibrated_sensor",
    "ego_pose",
    "sample",
    "sample_data",
    "sample_annotation",
    "instance",
    "log",
    "scene",
    "map",
)


def _calibrated_sensor_rows(seed: int, index: int) -> tuple[list[dict[str, Any]], dict[str, str]]:
    """Scene `index`'s calibrated_sensor rows (lidar, then the cameras) and their tokens by channel."""
    cs_rows = []
    cs_tokens = {}
    for spec in (rig.LIDAR_SPEC, *rig.CAMERA_SPECS):
        cs_tokens[spec.channel] = token(seed, "calibrated_sensor", index, spec.channel)
        cs_rows.append(
            {
                "token": cs_tokens[spec.channel],
                "sensor_token": spec.token,
                "translation": list(spec.translation),
                "rotation": list(spec.rotation),
                "camera_intrinsic": [list(r) for r in spec.intrinsic] if spec.intrinsic else [],
            }
        )
    return cs_rows, cs_tokens


def _ego_body_in_lidar(T_lidar_from_ego: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ego's own body as a box in the lidar frame: (centre (3,), half-size lwh (3,), rotation (3, 3))."""
    return (
        apply_transform(T_lidar_from_ego, np.array([rig.EGO_BODY_CENTER]))[0],
        0.5 * np.array(rig.EGO_BODY_SIZE_LWH),
        T_lidar_from_ego[:3, :3],
    )


def _append_ego_pose(ego_rows: list[dict[str, Any]], tok: str, ts: int, T: np.ndarray) -> None:
    """Append the ego_pose row `tok` at `ts` (us) for T_global_from_ego `T` (4, 4)."""
    ego_rows.append(
        {
            "token": tok,
            "timestamp": ts,
            "rotation": matrix_to_quaternion(T[:3, :3]).tolist(),
            "translation": T[:3, 3].tolist(),
        }
    )


def _sweep_timestamp(j: int, steps_per_key: int, start_us: int, is_key: bool, jitter_rng: np.random.Generator) -> int:
    """Timestamp (us) of sweep j: on the lidar clock, jittered by +-400 us (one draw) unless a keyframe or the first."""
    t = j / (steps_per_key * rig.KEYFRAME_RATE_HZ)
    return start_us + round(t * 1e6) + (0 if is_key or j == 0 else int(jitter_rng.integers(-400, 401)))


def _lidar_sample_data_row(
    sd_token: str, sample_token: str, cs_token: str, ts: int, is_key: bool, filename: str
) -> dict[str, Any]:
    """The sample_data row of one lidar sweep (prev/next are linked later)."""
    return {
        "token": sd_token,
        "sample_token": sample_token,
        "ego_pose_token": sd_token,
        "calibrated_sensor_token": cs_token,
        "timestamp": ts,
        "fileformat": "pcd",
        "is_key_frame": is_key,
        "height": 0,
        "width": 0,
        "filename": filename,
        "prev": "",
        "next": "",
    }


def _sample_rows(sample_tokens: list[str], sample_ts: list[int], scene_token: str) -> list[dict[str, Any]]:
    """The scene's sample rows, linked prev/next in time order."""
    n = len(sample_tokens)
    return [
        {
            "token": tok,
            "timestamp": sample_ts[k],
            "prev": sample_tokens[k - 1] if k > 0 else "",
            "next": sample_tokens[k + 1] if k + 1 < n else "",
            "scene_token": scene_token,
        }
        for k, tok in enumerate(sample_tokens)
    ]


def _annotation_and_instance_rows(
    layout: SceneLayout, ann_by_actor: dict[int, list[dict[str, Any]]]
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(sample_annotation rows linked per instance, instance rows), in actor order; unannotated actors are skipped."""
    annotations: list[dict[str, Any]] = []
    instances: list[dict[str, Any]] = []
    for a in layout.actors:
        anns = ann_by_actor.get(a.index)
        if not anns:
            continue
        _link(anns)
        annotations += anns
        instances.append(
            {
                "token": anns[0]["instance_token"],
                "category_token": a.category.token,
                "nbr_annotations": len(anns),
                "first_annotation_token": anns[0]["token"],
                "last_annotation_token": anns[-1]["token"],
            }
        )
    return annotations, instances


def _add_log_scene_map(
    config: SynthConfig,
    index: int,
    layout: SceneLayout,
    sample_tokens: list[str],
    n_annotated: int,
    rows: dict[str, list[dict[str, Any]]],
    out: Path,
) -> None:
    """Append scene `index`'s log, scene and map rows, and write its map mask PNG under `out`."""
    seed = config.seed
    name = scene_name(index)
    log_token = token(seed, "log", index)
    map_token = token(seed, "map", index)
    rows["log"].append(
        {
            "token": log_token,
            "logfile": f"synth{seed}-{name}",
            "vehicle": "synth",
            "date_captured": "2020-09-13",
            "location": "synth-city",
        }
    )
    rows["scene"].append(
        {
            "token": token(seed, "scene", index),
            "log_token": log_token,
            "nbr_samples": config.samples_per_scene,
            "first_sample_token": sample_tokens[0],
            "last_sample_token": sample_tokens[-1],
            "name": name,
            "description": f"synthetic drive, {n_annotated} annotated objects, ego {layout.ego_speed:.1f} m/s",
        }
    )
    map_file = f"maps/{map_token}.png"
    atomic_write_bytes(out / map_file, _map_png(layout), fsync=False)
    rows["map"].append(
        {"token": map_token, "log_tokens": [log_token], "category": "semantic_prior", "filename": map_file}
    )


def _keyframe(
    config,
    layout,
    index,
    k,
    ts,
    start_us,
    points,
    T_global_from_lidar,
    T_global_from_ego,
    world,
    roads,
    sample_token,
    logfile,
    cs_tokens,
    rows,
    ann_by_actor,
    vis_rows,
    add_ego_pose,
    jitter_rng,
    out,
) -> None:
    """Cameras, visibility and annotations of keyframe k (lidar already simulated at `ts`)."""
    n_actors = len(layout.actors)
    visible = np.zeros(n_actors, dtype=np.int64)
    unoccluded = np.zeros(n_actors, dtype=np.int64)
    per_camera: list[tuple[str, np.ndarray, np.ndarray]] = []
    for spec in rig.CAMERA_SPECS:
        cam_ts, T_ego_cam, filename, vis_c, unocc_c = _camera_frame(
            config, layout, spec, ts, start_us, roads, logfile, jitter_rng, out
        )
        visible += vis_c
        unoccluded += unocc_c
        per_camera.append((spec.channel, vis_c, unocc_c))
        sd_token = token(config.seed, "sample_data", index, spec.channel, k)
        add_ego_pose(sd_token, cam_ts, T_ego_cam)
        rows["sample_data"].append(
            _camera_sample_data_row(config, index, k, spec.channel, sd_token, sample_token, cs_tokens, cam_ts, filename)
        )
    # annotations at the lidar (sample) timestamp
    boxes = _sample_boxes(layout, (ts - start_us) * 1e-6, points, T_global_from_lidar, T_global_from_ego[:2, 3])
    _annotate(config, layout, index, k, sample_token, boxes, visible, unoccluded, per_camera, ann_by_actor, vis_rows)


def _camera_frame(
    config, layout, spec, ts, start_us, roads, logfile, jitter_rng, out
) -> tuple[int, np.ndarray, str, np.ndarray, np.ndarray]:
    """Render (and write) one camera of a keyframe; return (timestamp, T_global_from_ego, filename, visible, unoccluded).

    Draws the camera's timestamp jitter from `jitter_rng` (one draw per call, in rig order).
    """
    cam_ts = ts + spec.time_offset_us + int(jitter_rng.integers(-800, 801))
    t_cam = (cam_ts - start_us) * 1e-6
    T_ego_cam = ego_transform(layout, t_cam)
    T_global_from_cam = T_ego_cam @ make_transform(spec.rotation, spec.translation)
    world_cam = world_at(layout, t_cam)
    K = spec.K
    filename = f"samples/{spec.channel}/{logfile}__{spec.channel}__{cam_ts}.jpg"
    if config.camera_images:
        img = render_camera(world_cam, roads, T_global_from_cam, K, rig.IMAGE_WIDTH, rig.IMAGE_HEIGHT)
        jpeg = encode_image(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, config.jpeg_quality], where=filename)
        atomic_write_bytes(out / filename, jpeg, fsync=False)
    cast = cast_camera(world_cam, T_global_from_cam, K, rig.IMAGE_WIDTH, rig.IMAGE_HEIGHT, config.visibility_stride)
    vis_c, unocc_c = visible_fraction(cast, world_cam.num_actors)
    return cam_ts, T_ego_cam, filename, vis_c, unocc_c


def _camera_sample_data_row(
    config, index, k, channel, sd_token, sample_token, cs_tokens, cam_ts, filename
) -> dict[str, Any]:
    """The sample_data row of camera `channel` at keyframe k (prev/next tokens are the neighbouring keyframes')."""
    seed = config.seed
    return {
        "token": sd_token,
        "sample_token": sample_token,
        "ego_pose_token": sd_token,
        "calibrated_sensor_token": cs_tokens[channel],
        "timestamp": cam_ts,
        "fileformat": "jpg",
        "is_key_frame": True,
        "height": rig.IMAGE_HEIGHT,
        "width": rig.IMAGE_WIDTH,
        "filename": filename,
        "prev": token(seed, "sample_data", index, channel, k - 1) if k > 0 else "",
        "next": token(seed, "sample_data", index, channel, k + 1) if k + 1 < config.samples_per_scene else "",
    }


@dataclass(frozen=True)
class _SampleBoxes:
    """Every actor's box at a sample time: global centres (A, 3), sizes wlh (A, 3), global quaternions (A, 4), lidar
    point counts (A,) and whether it lies within ANNOTATION_RANGE of the ego (A,)."""

    centers: np.ndarray
    sizes: np.ndarray
    rot_global: np.ndarray
    counts: np.ndarray
    near: np.ndarray


def _sample_boxes(
    layout: SceneLayout, t: float, points: np.ndarray, T_global_from_lidar: np.ndarray, ego_xy: np.ndarray
) -> _SampleBoxes:
    """The actors' boxes at scene time `t` (s), counted against the sweep `points` (N, >=3) in the lidar frame."""
    actors = layout.actors
    poses = [a.pose(layout.path, t) for a in actors]
    centers = np.array([p[0][0] for p in poses]).reshape(-1, 3)
    yaws = np.array([p[1][0] for p in poses])
    sizes = np.array([a.size_wlh for a in actors]).reshape(-1, 3)
    rot_global = yaw_to_quaternion(yaws).reshape(-1, 4)
    T_lidar_from_global = invert_transform(T_global_from_lidar)
    centers_l, rot_l = transform_boxes(T_lidar_from_global, centers, rot_global)
    counts = points_in_boxes(points[:, :3], centers_l, sizes, rot_l).sum(axis=1) if len(actors) else np.zeros(0, int)
    near = np.linalg.norm(centers[:, :2] - ego_xy, axis=1) <= ANNOTATION_RANGE if len(actors) else np.zeros(0, bool)
    return _SampleBoxes(centers, sizes, rot_global, counts, near)


def _annotate(
    config, layout, index, k, sample_token, boxes, visible, unoccluded, per_camera, ann_by_actor, vis_rows
) -> None:
    """Append an annotation (and its per-camera visibility rows) for each near actor seen by lidar or a camera."""
    seed = config.seed
    attr_tokens = {name: token(seed, "attribute", name) for name, _ in ATTRIBUTES}
    for a in layout.actors:
        i = a.index
        if not boxes.near[i] or (boxes.counts[i] == 0 and visible[i] == 0):
            continue
        frac = visible[i] / unoccluded[i] if unoccluded[i] else 0.0
        vis_token = next(tok for tok, _, _, upper in VISIBILITY_LEVELS if frac <= upper + 1e-12)
        ann_token = token(seed, "sample_annotation", index, i, k)
        ann_by_actor.setdefault(i, []).append(
            {
                "token": ann_token,
                "sample_token": sample_token,
                "instance_token": token(seed, "instance", index, i),
                "visibility_token": vis_token,
                "attribute_tokens": [attr_tokens[a.attribute]] if a.attribute else [],
                "translation": boxes.centers[i].tolist(),
                "size": [float(v) for v in boxes.sizes[i]],
                "rotation": boxes.rot_global[i].tolist(),
                "prev": "",
                "next": "",
                "num_lidar_pts": int(boxes.counts[i]),
                "num_radar_pts": 0,
            }
        )
        vis_rows.extend(_visibility_rows(sample_token, ann_token, i, per_camera))


def _visibility_rows(
    sample_token: str, ann_token: str, i: int, per_camera: list[tuple[str, np.ndarray, np.ndarray]]
) -> list[dict[str, Any]]:
    """One visibility row per camera for actor `i`: its visible / unoccluded ray counts and their ratio."""
    return [
        {
            "sample_token": sample_token,
            "camera": channel,
            "sample_annotation_token": ann_token,
            "visible_rays": int(vis_c[i]),
            "unoccluded_rays": int(unocc_c[i]),
            "visible_fraction": float(vis_c[i] / unocc_c[i]) if unocc_c[i] else 0.0,
        }
        for channel, vis_c, unocc_c in per_camera
    ]


def _link(rows: list[dict[str, Any]]) -> None:
    for a, b in zip(rows[:-1], rows[1:]):
        a["next"] = b["token"]
        b["prev"] = a["token"]


def _map_png(layout: SceneLayout, resolution: float = 0.1) -> bytes:
    """The semantic prior (road and sidewalks = 255) as a PNG in the devkit's map-mask convention."""
    path = layout.path
    left, _ = path.pose(path.s, np.full(path.s.shape, layout.sidewalk_outer))
    right, _ = path.pose(path.s, np.full(path.s.shape, -layout.sidewalk_outer))
    extent = np.maximum(left.max(axis=0), right.max(axis=0)) + 80.0
    w, h = int(np.ceil(extent[0] / resolution)), int(np.ceil(extent[1] / resolution))
    mask = np.zeros((h, w), dtype=np.uint8)
    outline = np.concatenate([left, right[::-1]])
    px = np.stack([outline[:, 0] / resolution, h - outline[:, 1] / resolution], axis=1)
    cv2.fillPoly(mask, [np.round(px).astype(np.int32)], 255)
    return encode_image(".png", mask, [cv2.IMWRITE_PNG_COMPRESSION, 3], where="map mask")


# ---------------------------------------------------------------------------------------------------- dataset
def static_tables(config: SynthConfig) -> dict[str, list[dict[str, Any]]]:
    seed = config.seed
    return {
        "category": [{"token": c.token, "name": c.name, "description": c.description} for c in CATEGORIES],
        "attribute": [{"token": token(seed, "attribute", n), "name": n, "description": d} for n, d in ATTRIBUTES],
        "visibility": [{"description": d, "token": t, "level": lvl} for t, lvl, d, _ in VISIBILITY_LEVELS],
        "sensor": [
            {"token": s.token, "channel": s.channel, "modality": s.modality}
            for s in (rig.LIDAR_SPEC, *rig.CAMERA_SPECS)
        ],
    }


def generate(
    config: SynthConfig,
    out: str | os.PathLike[str],
    *,
    workers: int = 1,
    overwrite: bool = False,
    on_scene: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Write the dataset to `out`; returns a summary (scenes, keyframes, sweeps, annotations per category)."""
    config.validate()
    root = Path(out)
    table_root = root / config.version
    _prepare_output(root, table_root, overwrite)
    results = _generate_scenes(config, root, workers, on_scene)
    tables = _merge_tables(config, results)
    for name, records in tables.items():
        atomic_write_bytes(table_root / f"{name}.json", dumps_json(records), fsync=False)
    _write_visibility(root / "synthetic" / "visibility.parquet", [r for res in results for r in res.visibility])
    _write_splits_and_config(config, root, table_root)
    return _summary(config, root, tables)


def _prepare_output(root: Path, table_root: Path, overwrite: bool) -> None:
    """Refuse an existing dataset unless `overwrite`; create `root` and check it is writable (OutputError)."""
    if table_root.exists() and any(table_root.iterdir()) and not overwrite:
        raise OutputError(f"{table_root}: a dataset is already there (use --overwrite to replace it)")
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{root}: cannot create output folder ({exc.strerror or exc})") from None
    if not os.access(root, os.W_OK):
        raise OutputError(f"{root}: output folder is not writable")


def _generate_scenes(
    config: SynthConfig, root: Path, workers: int, on_scene: Callable[[int], None] | None
) -> list[SceneRows]:
    """Every scene's rows in scene order (in a process pool when `workers` > 1); `on_scene(i)` after each."""
    results: list[SceneRows] = []
    if workers > 1 and config.scenes > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(generate_scene, config, i, root) for i in range(config.scenes)]
            for i, f in enumerate(futures):
                results.append(f.result())
                if on_scene:
                    on_scene(i)
    else:
        for i in range(config.scenes):
            results.append(generate_scene(config, i, root))
            if on_scene:
                on_scene(i)
    return results


def _merge_tables(config: SynthConfig, results: list[SceneRows]) -> dict[str, list[dict[str, Any]]]:
    """The 13 tables: the static ones, then each per-scene table concatenated in scene order."""
    tables = static_tables(config)
    for name in (
        "calibrated_sensor",
        "ego_pose",
        "log",
        "scene",
        "sample",
        "sample_data",
        "sample_annotation",
        "instance",
        "map",
    ):
        tables[name] = [r for res in results for r in res.tables[name]]
    return tables


def _write_splits_and_config(config: SynthConfig, root: Path, table_root: Path) -> None:
    """Write synthetic/splits.json, the devkit's VERSION/splits.json and synthetic/config.json."""
    n_val = config.num_val_scenes
    names = [scene_name(i) for i in range(config.scenes)]
    write_json(
        root / "synthetic" / "splits.json", {"train": names[: len(names) - n_val], "val": names[len(names) - n_val :]}
    )
    # the devkit's custom splits (DATAROOT/VERSION/splits.json), under names it does not predefine, so its
    # DetectionEval (and `pointglip evaluate3d --split synth_val`) runs on this dataset unchanged
    write_json(table_root / "splits.json", custom_splits(names, n_val))
    write_json(
        root / "synthetic" / "config.json",
        {"generator": "pointglip-data synth", "toolkit_version": __version__, "config": asdict(config)},
    )


def _summary(config: SynthConfig, root: Path, tables: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """What `generate` returns: counts of scenes, keyframes, sweeps, images, annotations and annotations per category."""
    per_cat: dict[str, int] = {}
    cat_name = {c.token: c.name for c in CATEGORIES}
    inst_cat = {r["token"]: cat_name[r["category_token"]] for r in tables["instance"]}
    for a in tables["sample_annotation"]:
        per_cat[inst_cat[a["instance_token"]]] = per_cat.get(inst_cat[a["instance_token"]], 0) + 1
    return {
        "dataroot": str(root),
        "version": config.version,
        "scenes": config.scenes,
        "keyframes": len(tables["sample"]),
        "lidar_sweeps": sum(1 for r in tables["sample_data"] if r["fileformat"] == "pcd"),
        "camera_images": sum(1 for r in tables["sample_data"] if r["fileformat"] == "jpg")
        if config.camera_images
        else 0,
        "annotations": len(tables["sample_annotation"]),
        "instances": len(tables["instance"]),
        "categories": dict(sorted(per_cat.items())),
    }


CUSTOM_SPLIT_NAMES = ("synth_train", "synth_val")


def custom_splits(scene_names: list[str], n_val: int) -> dict[str, list[str]]:
    """{"synth_train": [...], "synth_val": [...]}: the last `n_val` scenes are the validation split."""
    cut = len(scene_names) - n_val
    return {CUSTOM_SPLIT_NAMES[0]: scene_names[:cut], CUSTOM_SPLIT_NAMES[1]: scene_names[cut:]}


def _write_visibility(path: Path, rows: list[dict[str, Any]]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = [
        "sample_token",
        "camera",
        "sample_annotation_token",
        "visible_rays",
        "unoccluded_rays",
        "visible_fraction",
    ]
    types = [pa.string(), pa.string(), pa.string(), pa.int64(), pa.int64(), pa.float64()]
    table = pa.table({c: pa.array([r[c] for r in rows], type=t) for c, t in zip(columns, types)})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd")
    atomic_write_bytes(path, sink.getvalue().to_pybytes(), fsync=False)
