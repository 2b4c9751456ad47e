"""The synthetic pose benchmark: rendered frames with ground truth, the particle filter at several particle counts
with and without the 2D preprocessing, the ablation, and the Open3D baselines on the same frames, segments and
initial guesses. Used by `tools/bench_pose.py` (full run) and the tests (a small run).

Timing: each stage is timed by both the wall clock and this process's CPU time; pin the run to one core and one
thread (the tool does) so the CPU time is the one-core cost even on a busy machine.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

import numpy as np

from pointglip_data.errors import PoseInputError
from pointglip_data.geometry.transforms import apply_transform, invert_transform, make_transform
from pointglip_data.pose.baselines import FpfhTemplate, icp_point_to_plane, prepare_fpfh, ransac_fpfh
from pointglip_data.pose.config import PoseConfig, SegmentSettings, TemplateSettings
from pointglip_data.pose.kernels import warm_up
from pointglip_data.pose.likelihood import TemplateField, build_field
from pointglip_data.pose.metrics import PoseErrors, pose_errors
from pointglip_data.pose.particle_filter import PoseFilter, visible_centroid_translations
from pointglip_data.pose.records import RGBDFrame, Segment, Template
from pointglip_data.pose.rotations import random_rotations
from pointglip_data.pose.scenes import OBJECT_NAMES, RenderedFrame, SceneSettings, make_object, render_benchmark_frame
from pointglip_data.pose.segment import segment_object
from pointglip_data.pose.template import template_from_clouds, template_from_mesh

PARTICLE_COUNTS = (200, 500, 800, 1000, 3000, 5000, 10000)
BASELINES = ("icp", "ransac_fpfh", "ransac_fpfh_icp")
# LikelihoodSettings changes of each ablation row.
ABLATIONS: dict[str, dict[str, bool]] = {
    "all criteria": {},
    "without distance": {"use_distance": False},
    "without curvature": {"use_curvature": False},
    "without hsv": {"use_hsv": False},
    "distance only": {"use_curvature": False, "use_hsv": False},
    "plus free space (extension)": {"use_free_space": True},
}


@dataclass(frozen=True)
class BenchFrame:
    """A rendered frame, the detector-like box given to every method, and the rotation guess given to ICP."""

    index: int
    object_name: str
    rendered: RenderedFrame
    frame: RGBDFrame
    box_xyxy: np.ndarray
    guess_rotation: np.ndarray


def detector_box(tight_xyxy: np.ndarray, width: int, height: int, rng: np.random.Generator) -> np.ndarray:
    """A box like a 2D detector's around a tight one: each side pushed out by 3-12 % of the size, the whole box
    shifted by N(0, 3 %), clipped to the image."""
    x1, y1, x2, y2 = np.asarray(tight_xyxy, dtype=np.float64)
    size = np.array([x2 - x1, y2 - y1, x2 - x1, y2 - y1])
    grow = rng.uniform(0.03, 0.12, 4) * size * np.array([-1, -1, 1, 1])
    shift = np.tile(rng.normal(0.0, 0.03, 2) * size[:2], 2)
    box = np.array([x1, y1, x2, y2]) + grow + shift
    return np.clip(box, 0, [width, height, width, height])


def make_frames(
    n_frames: int, seed: int, settings: SceneSettings = SceneSettings(), objects: Iterable[str] = OBJECT_NAMES
) -> list[BenchFrame]:
    """`n_frames` frames cycling over `objects`, each from its own seeded generator (seed, index)."""
    objects = tuple(objects)
    frames = []
    for i in range(n_frames):
        rng = np.random.default_rng((seed, i))
        name = objects[i % len(objects)]
        rendered = render_benchmark_frame(name, rng, settings)
        frame = RGBDFrame.checked(rendered.color, rendered.depth_m, rendered.intrinsic, where=f"frame {i}")
        box = detector_box(rendered.box_xyxy, frame.width, frame.height, rng)
        frames.append(BenchFrame(i, name, rendered, frame, box, random_rotations(1, rng)[0]))
    return frames


@dataclass
class TemplateBank:
    """Templates of the benchmark objects with their precomputed structures (built once, not timed)."""

    settings: TemplateSettings = field(default_factory=TemplateSettings)
    seed: int = 0
    templates: dict[str, Template] = field(default_factory=dict)
    fields: dict[tuple, TemplateField] = field(default_factory=dict)
    fpfh: dict[str, FpfhTemplate] = field(default_factory=dict)

    def template(self, name: str) -> Template:
        if name not in self.templates:
            mesh = make_object(name)
            self.templates[name], _ = template_from_mesh(
                mesh.vertices,
                mesh.triangles,
                mesh.face_colors,
                self.settings,
                np.random.default_rng(self.seed),
                symmetry=mesh.symmetry,
                name=name,
            )
        return self.templates[name]

    def pose_filter(self, name: str, config: PoseConfig) -> PoseFilter:
        key = (name, config.likelihood)
        if key not in self.fields:
            self.fields[key] = build_field(self.template(name), config.likelihood)
        return PoseFilter(self.template(name), config, self.fields[key])

    def fpfh_template(self, name: str) -> FpfhTemplate:
        if name not in self.fpfh:
            self.fpfh[name] = prepare_fpfh(self.template(name))
        return self.fpfh[name]


@dataclass(frozen=True)
class FrameResult:
    """One method on one frame: errors, and times in ms (CPU time of this process and wall clock)."""

    method: str
    frame: int
    object_name: str
    errors: PoseErrors | None
    preprocess_ms: float
    filter_ms: float
    total_ms: float
    total_wall_ms: float
    failure: str = ""


class _Clock:
    """CPU and wall time of a block, in ms."""

    def __enter__(self) -> _Clock:
        self.cpu0, self.wall0 = time.process_time(), time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.cpu = 1000 * (time.process_time() - self.cpu0)
        self.wall = 1000 * (time.perf_counter() - self.wall0)


def initial_guess(template: Template, guess_rotation: np.ndarray, segment: Segment) -> np.ndarray:
    """The baselines' start T_cam_from_obj: the frame's random rotation, translated like a particle of the filter
    (the visible template part's centroid on the segment's centroid). The filter starts from the same centroid,
    with uniformly random rotations."""
    R = guess_rotation
    t = visible_centroid_translations(template, R[None], segment.centroid[None])[0]
    return make_transform(R, t)


def run_on_frame(
    method: str,
    pose_filter: PoseFilter,
    fpfh: FpfhTemplate | None,
    frame: RGBDFrame,
    box_xyxy: np.ndarray,
    guess_rotation: np.ndarray,
    T_true: np.ndarray,
    rng: np.random.Generator,
    ransac_seed: int,
    index: int,
    object_name: str,
) -> FrameResult:
    """One method ("pf" or a baseline name) on one frame with a known pose. Every method gets the segment the
    filter would (the cluster choice weighs the template's colours unless the HSV criterion is off)."""
    config = pose_filter.config
    template = pose_filter.template
    use_box = config.use_box or method != "pf"
    try:
        with _Clock() as pre:
            segment = segment_object(
                frame, box_xyxy if use_box else None, config.segment, rng, f"frame {index}", pose_filter.color_match
            )
    except PoseInputError as exc:
        return FrameResult(method, index, object_name, None, pre.cpu, 0.0, pre.cpu, pre.wall, str(exc))
    guess = initial_guess(template, guess_rotation, segment) if method == "icp" else None
    with _Clock() as run:
        if method == "pf":
            T = pose_filter.estimate(segment, rng, scene=not use_box).T_cam_from_obj
        elif method == "icp":
            T = icp_point_to_plane(segment, template, guess)
        elif method == "ransac_fpfh":
            T = ransac_fpfh(segment, fpfh, seed=ransac_seed)
        elif method == "ransac_fpfh_icp":
            T = icp_point_to_plane(segment, template, ransac_fpfh(segment, fpfh, seed=ransac_seed))
        else:
            raise ValueError(f"unknown method {method!r}")
    errors = pose_errors(T, T_true, template.points_obj, template.symmetry, template.diameter)
    return FrameResult(method, index, object_name, errors, pre.cpu, run.cpu, pre.cpu + run.cpu, pre.wall + run.wall)


def run_method(method: str, config: PoseConfig, bank: TemplateBank, bf: BenchFrame, seed: int) -> FrameResult:
    """Run one method ("pf" or a baseline name) on one rendered frame. The segment comes from the same seeded
    generator for every method, so all see the same points."""
    return run_on_frame(
        method,
        bank.pose_filter(bf.object_name, config),
        bank.fpfh_template(bf.object_name) if method.startswith("ransac") else None,
        bf.frame,
        bf.box_xyxy,
        bf.guess_rotation,
        bf.rendered.T_cam_from_object,
        np.random.default_rng((seed, bf.index, 1)),
        seed * 100003 + bf.index,
        bf.index,
        bf.object_name,
    )


# --- the real frame -----------------------------------------------------------------------------------------------

# The mug in PCL's table_scene_mug_stereo_textured.pcd (shared/fixtures/pcl-real), pixels [x1, y1, x2, y2]: the
# whole mug with its handle and a margin, as a detector would box it.
PCL_MUG_BOX = np.array([312.0, 222.0, 498.0, 398.0])


@dataclass(frozen=True)
class RealTrial:
    """The object cut from a real frame and handed over in a random object frame: its template, the true
    T_cam_from_obj (the random frame's inverse, composed with the template's centring) and a random rotation
    guess for ICP."""

    index: int
    template: Template
    T_true: np.ndarray
    guess_rotation: np.ndarray


def cut_scan(frame: RGBDFrame, box_xyxy: np.ndarray, settings: SegmentSettings, seed: int = 0) -> Segment:
    """The object's points inside a box (table removed, one cluster), as a user who scanned it would have them."""
    return segment_object(frame, box_xyxy, settings, np.random.default_rng(seed), "box")


def real_trials(
    scan: Segment,
    n: int,
    seed: int,
    settings: TemplateSettings = TemplateSettings(),
    noise_m: float = 0.0005,
    name: str = "mug",
) -> list[RealTrial]:
    """`n` templates from one scan, each in its own random object frame (uniform rotation, N(0, 10 cm) offset)
    with N(0, noise_m) noise on the points, built from the scan alone (`template_from_clouds`)."""
    trials = []
    for i in range(n):
        rng = np.random.default_rng((seed, i, 7))
        T_scan_from_cam = make_transform(random_rotations(1, rng)[0], rng.normal(0.0, 0.1, 3))
        points = apply_transform(T_scan_from_cam, scan.points_cam) + rng.normal(0.0, noise_m, scan.points_cam.shape)
        template, registration = template_from_clouds(
            [(points, scan.colors, T_scan_from_cam[:3, 3])], settings, rng, name=name
        )
        T_true = invert_transform(T_scan_from_cam) @ registration.T_first_from_obj
        trials.append(RealTrial(i, template, T_true, random_rotations(1, rng)[0]))
    return trials


def run_real_rows(
    specs: list[tuple[str, str, PoseConfig]],
    frame: RGBDFrame,
    box_xyxy: np.ndarray,
    trials: list[RealTrial],
    seed: int,
    progress: Callable[[], None] | None = None,
) -> dict[str, list[FrameResult]]:
    """Each (label, method, config) on the real frame once per trial (template fields and FPFH built outside the
    clocks)."""
    warm_up()
    out: dict[str, list[FrameResult]] = {label: [] for label, _, _ in specs}
    fields: dict[tuple, TemplateField] = {}
    for trial in trials:
        fpfh = prepare_fpfh(trial.template)
        for label, method, config in specs:
            key = (trial.index, config.likelihood)
            if key not in fields:
                fields[key] = build_field(trial.template, config.likelihood)
            pose_filter = PoseFilter(trial.template, config, fields[key])
            rng = np.random.default_rng((seed, trial.index, 1))
            out[label].append(
                run_on_frame(
                    method,
                    pose_filter,
                    fpfh,
                    frame,
                    box_xyxy,
                    trial.guess_rotation,
                    trial.T_true,
                    rng,
                    seed * 100003 + trial.index,
                    trial.index,
                    trial.template.name,
                )
            )
            if progress is not None:
                progress()
    return out


def run_rows(
    specs: list[tuple[str, str, PoseConfig]],
    frames: list[BenchFrame],
    bank: TemplateBank,
    seed: int,
    progress: Callable[[], None] | None = None,
) -> dict[str, list[FrameResult]]:
    """Run each (label, method, config) on every frame; returns results by label."""
    warm_up()  # compiled kernels load before any clock starts
    out: dict[str, list[FrameResult]] = {label: [] for label, _, _ in specs}
    for bf in frames:
        for label, method, config in specs:
            out[label].append(run_method(method, config, bank, bf, seed))
            if progress is not None:
                progress()
    return out


def summarise(results: list[FrameResult]) -> dict[str, float]:
    """Table row: mean/median position (mm) and rotation (rad) errors, success and ADD-S rates, times (ms)."""
    ok = [r for r in results if r.errors is not None]
    n = len(results)
    pos = np.array([r.errors.position_m * 1000 for r in ok]) if ok else np.array([np.nan])
    rot = np.array([r.errors.rotation_rad for r in ok]) if ok else np.array([np.nan])

    def pct(values: list[float], q: float) -> float:
        return float(np.percentile(values, q)) if values else float("nan")

    pre = [r.preprocess_ms for r in ok]
    flt = [r.filter_ms for r in ok]
    tot = [r.total_ms for r in ok]
    wall = [r.total_wall_ms for r in ok]
    return {
        "frames": n,
        "failed": n - len(ok),
        "pos_mean_mm": float(pos.mean()),
        "pos_median_mm": float(np.median(pos)),
        "rot_mean_rad": float(rot.mean()),
        "rot_median_rad": float(np.median(rot)),
        "success": sum(r.errors.success for r in ok) / n if n else float("nan"),
        "add_s_recall": sum(r.errors.add_s_ok for r in ok) / n if n else float("nan"),
        "pre_median_ms": pct(pre, 50),
        "filter_median_ms": pct(flt, 50),
        "total_mean_ms": float(np.mean(tot)) if tot else float("nan"),
        "total_median_ms": pct(tot, 50),
        "total_p95_ms": pct(tot, 95),
        "wall_median_ms": pct(wall, 50),
    }


def particle_specs(config: PoseConfig, counts: Iterable[int], use_box: bool) -> list[tuple[str, str, PoseConfig]]:
    tag = "box" if use_box else "no box"
    return [(f"PF {n} ({tag})", "pf", replace(config, use_box=use_box).with_filter(particles=n)) for n in counts]


def ablation_specs(config: PoseConfig, particles: int = 3000) -> list[tuple[str, str, PoseConfig]]:
    base = replace(config, use_box=True).with_filter(particles=particles)
    return [(f"ablation: {name}", "pf", base.with_likelihood(**changes)) for name, changes in ABLATIONS.items()]


def baseline_specs(config: PoseConfig) -> list[tuple[str, str, PoseConfig]]:
    names = {
        "icp": "Open3D ICP point-to-plane",
        "ransac_fpfh": "Open3D RANSAC+FPFH",
        "ransac_fpfh_icp": "Open3D RANSAC+FPFH+ICP",
    }
    return [(names[m], m, replace(config, use_box=True)) for m in BASELINES]
