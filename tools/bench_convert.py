#!/usr/bin/env python
"""Conversion speed: pointglip-data vs the devkit-based way, on the synthetic dataset and the real fixture.

    python tools/bench_convert.py [--synthetic DIR] [--real ../shared/fixtures/nuscenes-real] [--repeat 3]

Measures, in one run:
  compute     read + project + densify (K=5) + splat 4x4 + 2D boxes + culling, no encoding (process_keyframe)
  end to end  `convert_dataset` writing every file (16-bit PNG, 8-bit PNG rendering, COCO, tensors, manifest)
for one process and for 2 worker processes; the same job done the way a user would without this toolkit
(nuscenes-devkit's map_pointcloud_to_image per camera plus a plain numpy 4x4 splat, no densification, run in
the devkit venv), and pointglip-data on that same reduced job (K=0); where the time goes (cProfile by stage);
and the encoders (PNG levels, JPEG, sparse). Prints a Markdown report; a benchmark, not a test.
CPU seconds per keyframe are reported beside wall time: on a shared machine they are the steadier figure.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pointglip_data.convert import ConvertConfig, class_map, convert_dataset  # noqa: E402
from pointglip_data.convert.encode import PNG_PARAMS, encode_depth_png, encode_png, quantise_depth, render_depth  # noqa: E402
from pointglip_data.convert.keyframe import DepthBuffers, process_keyframe  # noqa: E402
from pointglip_data.convert.sparse import encode_sparse  # noqa: E402
from pointglip_data.nuscenes import open_dataset  # noqa: E402

DEVKIT_SCRIPT = r"""
import json, sys, time, resource
import numpy as np
from nuscenes.nuscenes import NuScenes
CAMS = ["CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT"]

def splat(uv, depth, w, h, s=4):
    # the plain numpy way: every point adds a tent-weighted s x s window with np.bincount
    r = s / 2 + 0.5
    x0 = np.floor(uv[0] - s / 2 + 0.5).astype(np.int64)
    y0 = np.floor(uv[1] - s / 2 + 0.5).astype(np.int64)
    acc = np.zeros(w * h); accd = np.zeros(w * h)
    for jy in range(s):
        y = y0 + jy
        wy = 1 - np.abs(y + 0.5 - uv[1]) / r
        for jx in range(s):
            x = x0 + jx
            ok = (x >= 0) & (x < w) & (y >= 0) & (y < h)
            wt = (wy * (1 - np.abs(x + 0.5 - uv[0]) / r))[ok]
            idx = (y * w + x)[ok]
            acc += np.bincount(idx, weights=wt, minlength=w * h)
            accd += np.bincount(idx, weights=wt * depth[ok], minlength=w * h)
    out = np.zeros(w * h, np.float32)
    m = acc > 0
    out[m] = accd[m] / acc[m]
    return out.reshape(h, w)

nusc = NuScenes(version=sys.argv[2], dataroot=sys.argv[1], verbose=False)
repeat = int(sys.argv[3])
samples = [s for s in nusc.sample if all(nusc.get("sample_data", s["data"][c])["filename"] for c in CAMS)]
times, cpus = [], []
for _ in range(repeat):
    t0, c0 = time.perf_counter(), time.process_time()
    n = 0
    for s in samples:
        try:
            for c in CAMS:
                pts, depth, im = nusc.explorer.map_pointcloud_to_image(s["data"]["LIDAR_TOP"], s["data"][c])
                splat(pts[:2], depth, im.size[0], im.size[1])
            n += 1
        except FileNotFoundError:
            continue
    times.append((time.perf_counter() - t0) / max(n, 1)); cpus.append((time.process_time() - c0) / max(n, 1))
print(json.dumps({"keyframes": n, "wall_per_kf": sorted(times)[len(times) // 2], "cpu_per_kf": sorted(cpus)[len(cpus) // 2]}))
"""


def _compute_job(args: tuple[str, str, str, dict]) -> int:
    root, version, token, cfg = args
    reader = _reader(root, version)
    config = ConvertConfig(**cfg)
    kf = reader.keyframe(token)
    process_keyframe(
        kf, reader.load_lidar(kf.lidar), config, class_map(config.classes, reader.category_names), _BUFFERS
    )
    return 1


_READERS: dict = {}
_BUFFERS = DepthBuffers()


def _reader(root: str, version: str):  # noqa: ANN202
    if (root, version) not in _READERS:
        _READERS[(root, version)] = open_dataset(root, version)
    return _READERS[(root, version)]


def compute_rate(root: Path, version: str, config: ConvertConfig, repeat: int) -> dict:
    """Median per-keyframe wall and CPU seconds of read + process_keyframe, one process."""
    reader = _reader(str(root), version)
    classes = class_map(config.classes, reader.category_names)
    kfs = list(reader.keyframes())
    buffers = DepthBuffers()
    process_keyframe(kfs[0], reader.load_lidar(kfs[0].lidar), config, classes, buffers)  # compile the numba kernels
    walls, cpus = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        for kf in kfs:
            process_keyframe(kf, reader.load_lidar(kf.lidar), config, classes, buffers)
        walls.append((time.perf_counter() - t0) / len(kfs))
        cpus.append((time.process_time() - c0) / len(kfs))
    return {"keyframes": len(kfs), "wall_per_kf": statistics.median(walls), "cpu_per_kf": statistics.median(cpus)}


def compute_rate_workers(root: Path, version: str, config: ConvertConfig, workers: int, repeat: int) -> dict:
    reader = _reader(str(root), version)
    jobs = [(str(root), version, t, config.as_dict()) for t in reader.sample_tokens]
    walls = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        list(pool.map(_compute_job, jobs[:workers]))  # warm up: tables and numba kernels in each worker
        for _ in range(repeat):
            t0 = time.perf_counter()
            list(pool.map(_compute_job, jobs))
            walls.append((time.perf_counter() - t0) / len(jobs))
    return {"keyframes": len(jobs), "wall_per_kf": statistics.median(walls)}


def end_to_end_rate(root: Path, version: str, config: ConvertConfig, workers: int, repeat: int) -> dict:
    walls, cpus = [], []
    with tempfile.TemporaryDirectory() as tmp:
        convert_dataset(root, version, Path(tmp) / "warm", config, splits=["all"], workers=workers)
        for i in range(repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            m = convert_dataset(root, version, Path(tmp) / f"r{i}", config, splits=["all"], workers=workers)
            n = sum(1 for k in m["keyframes"].values() if k["status"] == "done")
            walls.append((time.perf_counter() - t0) / n)
            cpus.append((time.process_time() - c0) / n)
    return {"keyframes": n, "wall_per_kf": statistics.median(walls), "cpu_per_kf_main_process": statistics.median(cpus)}


def stage_profile(root: Path, version: str, config: ConvertConfig) -> list[tuple[str, float]]:
    reader = _reader(str(root), version)
    classes = class_map(config.classes, reader.category_names)
    kfs = list(reader.keyframes())
    buffers = DepthBuffers()
    prof = cProfile.Profile()
    prof.enable()
    for kf in kfs:
        process_keyframe(kf, reader.load_lidar(kf.lidar), config, classes, buffers)
    prof.disable()
    stats = pstats.Stats(prof).stats
    wanted = {
        "load_pcd_bin": "read .pcd.bin",
        "prepare_points": "clean + cap points",
        "ring_pair_indices": "ring neighbours for densification (sort + pairs)",
        "project_densify_splat": "per camera: transform, densify (K=5), project, splat 4x4 (one compiled pass)",
        "count_points_in_boxes": "points in 3D boxes per camera",
        "convex_bounds_in_image": "2D boxes (hull x image)",
        "visible_fractions": "occlusion culling",
    }
    total = sum(v[3] for k, v in stats.items() if k[2] == "process_keyframe")
    total += sum(v[3] for k, v in stats.items() if k[2] == "load_pcd_bin")
    rows = []
    for (_, _, fn), v in stats.items():
        if fn in wanted:
            rows.append((wanted[fn], 1000 * v[3] / len(kfs)))
    rows.append(("total per keyframe", 1000 * total / len(kfs)))
    return rows


def encoders(root: Path, version: str) -> list[tuple[str, float, float]]:
    reader = _reader(str(root), version)
    kf = reader.keyframe(reader.sample_tokens[0])
    res = process_keyframe(kf, reader.load_lidar(kf.lidar), ConvertConfig(), class_map("raw", reader.category_names))
    depth = res.views[0].depth_map
    q = quantise_depth(depth)
    rows = []

    def bench(name: str, fn) -> None:  # noqa: ANN001
        fn()
        t0 = time.perf_counter()
        for _ in range(10):
            out = fn()
        rows.append((name, 1000 * (time.perf_counter() - t0) / 10, len(out) / 1024))

    for level in (0, 1, 3, 6, 9):
        bench(
            f"16-bit PNG, zlib level {level}",
            lambda lv=level: cv2.imencode(".png", q, [cv2.IMWRITE_PNG_COMPRESSION, lv])[1],
        )
    bench(
        "16-bit PNG, level 1, RLE strategy",
        lambda: cv2.imencode(
            ".png", q, [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
        )[1],
    )
    bench("16-bit PNG as written (encode_depth_png)", lambda: encode_depth_png(depth))
    img = render_depth(depth, "inverse", 2.0, 80.0)
    bench("8-bit 3-channel rendering + PNG", lambda: encode_png(render_depth(depth, "inverse", 2.0, 80.0)))
    bench("8-bit 3-channel PNG only", lambda: cv2.imencode(".png", img, PNG_PARAMS)[1])
    bench("8-bit JPEG q=95 (lossy; not used)", lambda: cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])[1])
    bench(
        "sparse .npz, all 6 cameras / 6",
        lambda: encode_sparse(res.views, 4, 4, "weighted")[: len(encode_sparse(res.views, 4, 4, "weighted")) // 6],
    )
    return rows


def devkit_rate(root: Path, version: str, python: str, repeat: int) -> dict | None:
    if not Path(python).exists():
        return None
    proc = subprocess.run(
        [python, "-c", DEVKIT_SCRIPT, str(root), version, str(repeat)], capture_output=True, text=True
    )
    if proc.returncode:
        print(proc.stderr, file=sys.stderr)
        return None
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--synthetic", type=Path, default=Path(tempfile.gettempdir()) / "pointglip-bench-synth")
    ap.add_argument("--real", type=Path, default=ROOT.parent / "shared" / "fixtures" / "nuscenes-real")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--devkit-python",
        default=os.environ.get("POINTGLIP_DEVKIT_PYTHON", str(ROOT / ".venv-devkit" / "bin" / "python")),
    )
    args = ap.parse_args()
    if not (args.synthetic / "v1.0-synth").exists():
        from pointglip_data.synth import SynthConfig, generate

        generate(SynthConfig(scenes=2, samples_per_scene=10, sweeps=False), args.synthetic, workers=2)
    datasets = [("synthetic", args.synthetic, "v1.0-synth")]
    if (args.real / "v1.0-mini").exists():
        datasets.append(("real fixture", args.real, "v1.0-mini"))
    full, reduced = ConvertConfig(), ConvertConfig(interp_points=0)
    print(f"machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.1f} at start\n")
    print("| dataset | job | pointglip-data | devkit way | ratio |")
    print("|---|---|---|---|---|")
    results = {}
    for name, root, version in datasets:
        c1 = compute_rate(root, version, full, args.repeat)
        c0 = compute_rate(root, version, reduced, args.repeat)
        c2 = compute_rate_workers(root, version, full, 2, args.repeat)
        e1 = end_to_end_rate(root, version, full, 1, args.repeat)
        e2 = end_to_end_rate(root, version, full, 2, args.repeat)
        es = end_to_end_rate(root, version, ConvertConfig(format="sparse"), 1, args.repeat)
        eh = end_to_end_rate(root, version, ConvertConfig(scale=0.5), 1, args.repeat)
        dk = devkit_rate(root, version, args.devkit_python, args.repeat)
        results[name] = {
            "compute_1": c1,
            "compute_k0": c0,
            "compute_2": c2,
            "e2e_1": e1,
            "e2e_2": e2,
            "e2e_sparse": es,
            "e2e_half": eh,
            "devkit": dk,
        }

        def rate(r: dict, key: str = "wall_per_kf") -> str:
            return f"{1 / r[key]:.1f} kf/s" if r else "n/a"

        dk_cell = f"{rate(dk)} wall, {rate(dk, 'cpu_per_kf')} cpu" if dk else "n/a"
        print(f"| {name} | compute, 1 process, K=5 | {rate(c1)} wall, {rate(c1, 'cpu_per_kf')} cpu | | |")
        print(
            f"| {name} | compute, 1 process, K=0 (the devkit way's job) | {rate(c0)} wall, {rate(c0, 'cpu_per_kf')} cpu | {dk_cell} | "
            + (
                f"{dk['wall_per_kf'] / c0['wall_per_kf']:.1f}x wall, {dk['cpu_per_kf'] / c0['cpu_per_kf']:.1f}x cpu |"
                if dk
                else "|"
            )
        )
        if dk:
            print(
                f"| {name} | compute, K=5 vs the devkit way (K=0) | {rate(c1)} wall | {rate(dk)} wall | {dk['wall_per_kf'] / c1['wall_per_kf']:.1f}x wall, {dk['cpu_per_kf'] / c1['cpu_per_kf']:.1f}x cpu |"
            )
        print(f"| {name} | compute, 2 workers, K=5 | {rate(c2)} wall | | |")
        print(
            f"| {name} | end to end, PNG 1600x900, 1 process | {rate(e1)} wall, {rate(e1, 'cpu_per_kf_main_process')} cpu | | |"
        )
        print(f"| {name} | end to end, PNG 1600x900, 2 workers | {rate(e2)} wall | | |")
        print(
            f"| {name} | end to end, PNG 800x450 (--scale 0.5), 1 process | {rate(eh)} wall, {rate(eh, 'cpu_per_kf_main_process')} cpu | | |"
        )
        print(
            f"| {name} | end to end, --format sparse, 1 process | {rate(es)} wall, {rate(es, 'cpu_per_kf_main_process')} cpu | | |"
        )
    print("\nwhere the time goes (synthetic, compute, ms per keyframe, cProfile):\n")
    print("| stage | ms |\n|---|---|")
    for stage, ms in stage_profile(args.synthetic, "v1.0-synth", full):
        print(f"| {stage} | {ms:.1f} |")
    print("\nencoders (one 1600x900 camera map):\n")
    print("| encoder | ms | KiB |\n|---|---|---|")
    for enc, ms, kib in encoders(args.synthetic, "v1.0-synth"):
        print(f"| {enc} | {ms:.1f} | {kib:.0f} |")
    print(f"\nload average {os.getloadavg()[0]:.1f} at the end")
    print("\n" + json.dumps(results))


if __name__ == "__main__":
    main()
