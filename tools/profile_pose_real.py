#!/usr/bin/env python
"""Profile one detection on the real frame (PCL's mug scene), one core, one thread: CPU time of the 2D
preprocessing and of the filter per detection (median of --repeats) and where it goes (cProfile, process time).

    taskset -c 0 .venv/bin/python tools/profile_pose_real.py --repeats 12
    PYTHONPATH=/tmp/before taskset -c 0 .venv/bin/python tools/profile_pose_real.py   # another checkout, e.g.
        # `git archive <commit> pointglip_data | tar -x -C /tmp/before`: the "before" column of docs/benchmarks.md

Only API that every version of the pose stage has is used (the frame is read with Open3D and its intrinsics fitted
here), so the same script measures the code before and after a change. The template is the mug cut from the
scene with the benchmark's box and centred (as `pose template --cloud` does); the estimate is checked against it.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

DEFAULT = Path(__file__).resolve().parents[1].parent / "shared/fixtures/pcl-real/table_scene_mug_stereo_textured.pcd"
BOX = (312.0, 222.0, 498.0, 398.0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pcd", default=str(DEFAULT), help="the organized PCD frame")
    p.add_argument("--repeats", type=int, default=12, help="timed detections (after 2 warm-up ones)")
    p.add_argument("--top", type=int, default=18, help="functions listed by own CPU time")
    p.add_argument("--no-profile", action="store_true", help="times only (no cProfile pass)")
    p.add_argument("--sort", default="tottime", help="cProfile order: tottime (own time) or cumulative")
    p.add_argument("--backend", default=None, help="scoring backend (default: the library's)")
    args = p.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    import cProfile
    import io
    import pstats
    import time

    import numpy as np
    import open3d as o3d

    import pointglip_data.pose.config as cfg_mod
    from pointglip_data.pose.config import PoseConfig, TemplateSettings
    from pointglip_data.pose.particle_filter import PoseFilter
    from pointglip_data.pose.records import RGBDFrame
    from pointglip_data.pose.rotations import rotation_angle
    from pointglip_data.pose.segment import segment_object
    from pointglip_data.pose.template import build_template

    cloud = o3d.io.read_point_cloud(args.pcd, remove_nan_points=False, remove_infinite_points=False)
    h, w = 480, 640
    pts = np.asarray(cloud.points).reshape(h, w, 3)
    color = np.clip(np.rint(np.asarray(cloud.colors) * 255), 0, 255).astype(np.uint8).reshape(h, w, 3)
    ok = np.all(np.isfinite(pts), axis=2)
    v, u = np.nonzero(ok)
    q = pts[v, u]
    (fx, cx), *_ = np.linalg.lstsq(np.column_stack([q[:, 0] / q[:, 2], np.ones(len(q))]), u, rcond=None)
    (fy, cy), *_ = np.linalg.lstsq(np.column_stack([q[:, 1] / q[:, 2], np.ones(len(q))]), v, rcond=None)
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    frame = RGBDFrame.checked(color, np.where(ok, pts[..., 2], 0).astype(np.float32), K)
    box = np.array(BOX)
    config = PoseConfig()
    if args.backend:
        from dataclasses import replace

        config = replace(config, filter=replace(config.filter, backend=args.backend))
    seg = segment_object(frame, box, config.segment, np.random.default_rng(0))
    centre = seg.points_cam.mean(axis=0)
    template = build_template(seg.points_cam - centre, seg.colors, None, TemplateSettings(), np.random.default_rng(0))
    pose_filter = PoseFilter(template, config)

    def detect(i: int) -> tuple[float, float, float, float]:
        rng = np.random.default_rng(i)
        t0 = time.process_time()
        segment = segment_object(frame, box, config.segment, rng, "box", pose_filter.color_match)
        t1 = time.process_time()
        T = pose_filter.estimate(segment, rng).T_cam_from_obj
        t2 = time.process_time()
        return (
            1000 * (t1 - t0),
            1000 * (t2 - t1),
            float(np.linalg.norm(T[:3, 3] - centre)),
            float(rotation_angle(T[:3, :3], np.eye(3))),
        )

    for i in range(2):  # warm-up: compiled kernels, caches
        detect(1000 + i)
    rows = np.array([detect(i) for i in range(args.repeats)])
    pre, flt = rows[:, 0], rows[:, 1]
    version = getattr(cfg_mod, "BACKENDS", None)
    print(
        f"{args.repeats} detections, 3000 particles, one core: preprocess {np.median(pre):.1f} ms "
        f"(min {pre.min():.1f}), filter {np.median(flt):.1f} ms (min {flt.min():.1f}), total "
        f"{np.median(pre + flt):.1f} ms (min {(pre + flt).min():.1f}) CPU; error {1000 * rows[:, 2].mean():.2f} mm, "
        f"{rows[:, 3].mean():.4f} rad; segment {len(seg.points_cam)} points, template {len(template.points_obj)}; "
        f"backend {config.filter.backend} ({'compiled kernels' if version else 'numpy only'}); "
        f"load average {os.getloadavg()[0]:.2f}; code from {Path(cfg_mod.__file__).parents[2]}"
    )
    if not args.no_profile:
        prof = cProfile.Profile(time.process_time)
        prof.enable()
        for i in range(args.repeats):
            detect(i)
        prof.disable()
        text = io.StringIO()
        pstats.Stats(prof, stream=text).sort_stats(args.sort).print_stats(args.top)
        print(f"cProfile (process time, {args.repeats} detections; per detection = column / {args.repeats}):")
        print("\n".join(line for line in text.getvalue().splitlines() if line.strip()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
