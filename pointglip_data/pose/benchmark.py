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
from pointglip_data.geometry.transforms import make_transform
from pointglip_data.pose.baselines import FpfhTemplate, icp_point_to_plane, prepare_fpfh, ransac_fpfh
from pointglip_data.pose.config import PoseConfig, TemplateSettings
from pointglip_data.pose.kernels import warm_up
from pointglip_data.pose.likelihood import TemplateField, build_field
from pointglip_data.pose.metrics import PoseErrors, pose_errors
from pointglip_data.pose.particle_filter import PoseFilter, visible_centroid_translations
from pointglip_data.pose.records import RGBDFrame, Segment, Template
from pointglip_data.pose.rotations import random_rotations
from pointglip_data.pose.scenes import OBJECT_NAMES, RenderedFrame, SceneSettings, make_object, render_benchmark_frame
from pointglip_data.pose.segment import segment_object
from pointglip_data.pose.template import template_from_mesh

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


def initial_guess(template: Template, bf: BenchFrame, segment: Segment) -> np.ndarray:
    """The baselines' start T_cam_from_obj: the frame's random rotation, translated like a particle of the filter
    (the visible template part's centroid on the segment's centroid). The filter starts from the same centroid,
    with uniformly random rotations."""
    R = bf.guess_rotation
    t = visible_centroid_translations(template, R[None], segment.centroid[None])[0]
    return make_transform(R, t)


def run_method(method: str, config: PoseConfig, bank: TemplateBank, bf: BenchFrame, seed: int) -> FrameResult:
    """Run one method ("pf" or a baseline name) on one frame. The segment comes from the same seeded generator
    for every method, so all see the same points."""
    rng = np.random.default_rng((seed, bf.index, 1))
    template = bank.template(bf.object_name)
    use_box = config.use_box or method != "pf"
    # Every method gets the segment the filter would: the cluster choice weighs the template's colours (unless the
    # configuration switches the HSV criterion off).
    pose_filter = bank.pose_filter(bf.object_name, config)
    try:
        with _Clock() as pre:
            segment = segment_object(
                bf.frame,
                bf.box_xyxy if use_box else None,
                config.segment,
                rng,
                f"frame {bf.index}",
                pose_filter.color_match,
            )
    except PoseInputError as exc:
        return FrameResult(method, bf.index, bf.object_name, None, pre.cpu, 0.0, pre.cpu, pre.wall, str(exc))
    fpfh = bank.fpfh_template(bf.object_name) if method.startswith("ransac") else None
    guess = initial_guess(template, bf, segment) if method == "icp" else None
    with _Clock() as run:
        if method == "pf":
            T = pose_filter.estimate(segment, rng, scene=not use_box).T_cam_from_obj
        elif method == "icp":
            T = icp_point_to_plane(segment, template, guess)
        elif method == "ransac_fpfh":
            T = ransac_fpfh(segment, fpfh, seed=seed * 100003 + bf.index)
        elif method == "ransac_fpfh_icp":
            T = icp_point_to_plane(segment, template, ransac_fpfh(segment, fpfh, seed=seed * 100003 + bf.index))
        else:
            raise ValueError(f"unknown method {method!r}")
    errors = pose_errors(T, bf.rendered.T_cam_from_object, template.points_obj, template.symmetry, template.diameter)
    return FrameResult(
        method, bf.index, bf.object_name, errors, pre.cpu, run.cpu, pre.cpu + run.cpu, pre.wall + run.wall
    )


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
