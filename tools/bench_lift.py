#!/usr/bin/env python
"""Lift throughput: keyframes per second per core, six cameras, ~100 detections per keyframe, beside the
per-detection way a user would write it without this toolkit (one run, the same jobs, the same points).

    python tools/bench_lift.py [--work /tmp/bench-lift] [--real ../shared/fixtures/nuscenes-real] [--repeat 3]

Data: a synthetic dataset (2 scenes x 10 keyframes, with sweeps) converted at --scale 0.5, and the real fixture
(2 keyframes); detections per keyframe: its ground-truth 2D boxes, jittered copies of them and random boxes, up to
--per-keyframe (default 100), spread over the six cameras. Timed, per keyframe, with the dataset already open:
  pointglip   lift.run_job: load convert's points, RANSAC ground plane, all frusta, clustering, cluster choice,
              rectangle fits, priors, velocity from an earlier sweep, merge, cap, the JSON-ready boxes
  peer        the same points; Open3D's segment_plane for the ground; then a Python loop over detections: frustum
              mask, scikit-learn's DBSCAN (eps 0.5, min_samples 3), the largest cluster, cv2.minAreaRect, the
              prior's size (the training-free "2D detector + DBSCAN + rotating calipers" recipe); no velocity
CPU seconds (time.process_time) are the figure to compare on a shared machine; the load average is printed.
Prints a Markdown report. A benchmark, not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pointglip_data.convert import ConvertConfig, convert_dataset
from pointglip_data.convert.keyframe import output_camera, project_to_camera
from pointglip_data.lift import LiftConfig
from pointglip_data.lift.inputs import load_convert, load_detections
from pointglip_data.lift.pipeline import keyframe_points, make_jobs, run_job
from pointglip_data.lift.priors import priors_from_coco
from pointglip_data.nuscenes import CAMERAS, open_dataset, transform_sensor_to_sensor


def make_detections(coco: dict, per_keyframe: int, seed: int) -> list[dict]:
    """Ground-truth boxes, jittered copies and random boxes: `per_keyframe` detections per keyframe."""
    rng = np.random.default_rng(seed)
    by_sample: dict[str, list[dict]] = {}
    for im in coco["images"]:
        by_sample.setdefault(im["sample_token"], []).append(im)
    anns: dict[int, list[dict]] = {}
    for a in coco["annotations"]:
        anns.setdefault(a["image_id"], []).append(a)
    cats = [c["id"] for c in coco["categories"]]
    out = []
    for images in by_sample.values():
        dets = []
        for im in images:
            for a in anns.get(im["id"], []):
                dets.append({"image_id": im["id"], "category_id": a["category_id"], "bbox": a["bbox"], "score": 0.9})
        while len(dets) < per_keyframe:
            im = images[int(rng.integers(len(images)))]
            if dets and rng.random() < 0.5:  # a jittered copy of a box of this keyframe
                src = dets[int(rng.integers(len(dets)))]
                x, y, w, h = src["bbox"]
                jit = rng.normal(0, 0.1, 4) * [w, h, w, h]
                box = [x + jit[0], y + jit[1], max(1.0, w + jit[2]), max(1.0, h + jit[3])]
                dets.append({**src, "bbox": box, "score": float(rng.uniform(0.05, 0.9))})
            else:
                w, h = rng.uniform(5, im["width"] / 3), rng.uniform(5, im["height"] / 2)
                x, y = rng.uniform(0, im["width"] - w), rng.uniform(0, im["height"] - h)
                dets.append(
                    {
                        "image_id": im["id"],
                        "category_id": int(rng.choice(cats)),
                        "bbox": [x, y, w, h],
                        "score": float(rng.uniform(0.01, 0.5)),
                    }
                )
        out += dets[:per_keyframe]
    return out


def peer_keyframe(job) -> int:
    """The per-detection way: Open3D ground plane, then per box: mask, DBSCAN, largest cluster, minAreaRect."""
    import cv2
    import open3d as o3d
    from sklearn.cluster import DBSCAN

    kf = job.keyframe
    pts = keyframe_points(kf, job.sweeps, job.convert)
    T_ego = kf.lidar.calibration.T_ego_from_sensor
    ego = pts @ T_ego[:3, :3].T + T_ego[:3, 3]
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(ego))
    _, inliers = pcd.segment_plane(distance_threshold=0.25, ransac_n=3, num_iterations=128)
    keep = np.ones(len(ego), dtype=bool)
    keep[inliers] = False
    made = 0
    proj = {}
    for c in np.unique(job.camera):
        data = kf.cameras[CAMERAS[c]]
        _, _, K = output_camera(data, job.convert.scale)
        proj[c] = project_to_camera(pts, transform_sensor_to_sensor(kf.lidar, data), K, job.convert.min_depth)
    for d in range(len(job.score)):
        uv, depth, rows = proj[job.camera[d]]
        x0, y0, x1, y1 = job.xyxy[d]
        m = (uv[:, 0] >= x0) & (uv[:, 0] <= x1) & (uv[:, 1] >= y0) & (uv[:, 1] <= y1) & keep[rows]
        p = ego[rows[m]]
        if len(p) < 3:
            continue
        labels = DBSCAN(eps=0.5, min_samples=3).fit_predict(p)
        if (labels >= 0).sum() == 0:
            continue
        best = np.bincount(labels[labels >= 0]).argmax()
        obj = p[labels == best]
        (cx, cy), (w, l), angle = cv2.minAreaRect(obj[:, :2].astype(np.float32))
        made += 1
    return made


def timed(fn, jobs, repeat: int) -> tuple[float, float, int]:
    """Median wall and CPU seconds per keyframe over `repeat` passes, and the boxes of the last pass."""
    walls, cpus, boxes = [], [], 0
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        boxes = 0
        for job in jobs:
            r = fn(job)
            boxes += r if isinstance(r, int) else len(r["boxes"])
        walls.append((time.perf_counter() - w0) / len(jobs))
        cpus.append((time.process_time() - c0) / len(jobs))
    return statistics.median(walls), statistics.median(cpus), boxes


def parallel(jobs, workers: int) -> float:
    w0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=workers) as pool:
        list(pool.map(run_job, jobs, chunksize=2))
    return (time.perf_counter() - w0) / len(jobs)


def dataset_jobs(root: Path, version: str, conv: Path, split: str, work: Path, per_keyframe: int) -> list:
    coco = json.loads((conv / f"coco_{split}.json").read_text())
    dets_path = work / f"dets_{split}.json"
    dets_path.write_text(json.dumps(make_detections(coco, per_keyframe, 0)))
    reader = open_dataset(root, version)
    folder = load_convert(conv)
    dets = load_detections(dets_path, folder)
    other = [s for s in folder.coco_files if s != split]  # a benchmark: priors from the other split's box3d
    priors = priors_from_coco(folder.coco_files[other[0]])
    return make_jobs(reader, folder, dets, folder.splits[split], priors, LiftConfig())


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, default=Path("/tmp/bench-lift"))
    p.add_argument("--real", type=Path, default=ROOT.parent / "shared" / "fixtures" / "nuscenes-real")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--per-keyframe", type=int, default=100)
    p.add_argument("--scale", type=float, default=0.5)
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    from pointglip_data.synth import SynthConfig, generate

    args.work.mkdir(parents=True, exist_ok=True)
    synth = args.work / "data"
    if not (synth / "v1.0-synth").is_dir():
        generate(SynthConfig(scenes=2, samples_per_scene=10, camera_images=False), synth)
    cfg = ConvertConfig(scale=args.scale, classes="detection", interp_points=0)
    sets = [("synthetic", synth, "v1.0-synth", args.work / "conv", "train")]
    if (args.real / "v1.0-mini").is_dir():
        sets.append(("real fixture", args.real, "v1.0-mini", args.work / "rconv", None))
    rows = []
    for name, root, version, conv, split in sets:
        if not (conv / "manifest.json").exists():
            convert_dataset(root, version, conv, cfg)
        splits = [split] if split else list(load_convert(conv).splits)
        jobs = [j for s in splits for j in dataset_jobs(root, version, conv, s, args.work, args.per_keyframe)]
        dets = sum(len(j.score) for j in jobs) / len(jobs)
        run_job(jobs[0]), peer_keyframe(jobs[0])  # warm-up: numba's cache load, imports
        ours = timed(run_job, jobs, args.repeat)
        peer = timed(peer_keyframe, jobs, args.repeat)
        par = parallel(jobs * max(1, 8 // len(jobs)), args.workers) if args.workers > 1 else float("nan")
        rows.append((name, len(jobs), dets, ours, peer, par))
    load = os.getloadavg()
    print(f"load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}; {os.cpu_count()} CPUs; scale {args.scale}\n")
    print("| dataset | keyframes | detections / kf | pointglip lift | per-detection peer | ratio (CPU) |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, n, dets, ours, peer, _ in rows:
        print(
            f"| {name} | {n} | {dets:.0f} | {1 / ours[0]:.1f} kf/s wall, **{1 / ours[1]:.1f} kf per CPU-s** "
            f"({ours[2]} boxes) | {1 / peer[0]:.1f} kf/s wall, {1 / peer[1]:.1f} kf per CPU-s ({peer[2]} boxes) "
            f"| {peer[1] / ours[1]:.1f}x |"
        )
    for name, *_, par in rows:
        print(f"\n{name}: {args.workers} workers: {1 / par:.1f} kf/s wall (pointglip lift)")


if __name__ == "__main__":
    main()
