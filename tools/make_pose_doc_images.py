#!/usr/bin/env python
"""Make docs/img/pose_real_mug.png: the pose stage on a real sensor frame (PCL's organized stereo cloud of a mug).

    .venv/bin/python tools/make_pose_doc_images.py [--pcd PATH] [--out docs/img/pose_real_mug.png]

The mug is cut from the scene with the benchmark's box (a scan template, as `pose template --cloud` builds it),
handed over in a random object frame, and its pose estimated in the scene with the default settings; the
picture shows the estimate, the title its error against the known pose.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT.parent / "shared/fixtures/pcl-real/table_scene_mug_stereo_textured.pcd"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pcd", default=str(DEFAULT))
    p.add_argument("--out", default=str(ROOT / "docs/img/pose_real_mug.png"))
    p.add_argument("--seed", type=int, default=3)
    args = p.parse_args(argv)

    import numpy as np

    from pointglip_data.pose import PoseConfig, PoseFilter, estimate_pose, frame_from_organized_cloud, read_pcd
    from pointglip_data.pose.benchmark import PCL_MUG_BOX, cut_scan, real_trials
    from pointglip_data.pose.metrics import pose_errors
    from pointglip_data.pose.overlay import save_overlay

    frame, fit = frame_from_organized_cloud(read_pcd(args.pcd), None, args.pcd)
    config = PoseConfig()
    scan = cut_scan(frame, PCL_MUG_BOX, config.segment)
    trial = real_trials(scan, args.seed + 1, seed=args.seed)[-1]
    estimate, segment = estimate_pose(
        frame, PCL_MUG_BOX, PoseFilter(trial.template, config), np.random.default_rng(args.seed)
    )
    err = pose_errors(estimate.T_cam_from_obj, trial.T_true, trial.template.points_obj, "none", trial.template.diameter)
    title = (
        f"real stereo frame (PCL mug scene), intrinsics fitted: RMS {fit.rms_px:.4f} px; scan template in a random "
        f"frame; error {1000 * err.position_m:.2f} mm, {err.rotation_rad:.4f} rad"
    )
    save_overlay(args.out, frame, segment, trial.template, estimate.T_cam_from_obj, title=title, T_true=trial.T_true)
    from PIL import Image

    with Image.open(args.out) as img:  # a 256-colour palette keeps the page light (the crop is photo-like)
        small = img.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    small.save(args.out, optimize=True)
    print(f"wrote {args.out} ({Path(args.out).stat().st_size // 1024} KB): {title}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
