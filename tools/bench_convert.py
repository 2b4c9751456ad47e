#!/usr/bin/env python
"""Conversion speed: pointglip-data vs the devkit-based way, on the synthetic dataset and the real fixture.

    python tools/bench_convert.py [--synthetic DIR] [--real ../shared/fixtures/nuscenes-real] [--repeat 3]
                                  [--baseline REV] [--dataset DIR] [--sections compute,e2e,...]

Measures, in one run:
  compute     read + project + densify (K=5) + splat 4x4 + 2D boxes + culling, no encoding (process_keyframe)
  end to end  `convert_dataset` writing every file (16-bit PNG, 8-bit PNG rendering, COCO, tensors, manifest),
              and with --renderings none, and --format sparse, and one keyframe at a time (no write thread);
              wall and CPU seconds of all processes and threads per keyframe (CPU: the per-core figure) and the
              peak resident memory of a worker
for one process and for 2 worker processes; `--baseline REV` runs the same compute and end-to-end jobs with the
package as it was at git revision REV (extracted to a temporary folder, run in a subprocess), side by side;
`paired` (with --baseline) times the compute of REV and of this tree in two processes that take turns, pass by
pass, and reports the median of the per-pair ratios (the steadier figure where the machine's speed drifts), and
`paired-e2e` the same for whole conversions with the defaults (CPU seconds); `goals` the same against the code
issue 15's goals were set against (GOALS_REV), each goal restated as the speed-up over that code it asks for;
`dataset` converts a synthetic dataset of 200 keyframes end to end with the defaults and projects the time for
nuScenes trainval (34,149 keyframes) on 1, 8 and 32 cores; the same job done the way a user would without this toolkit
(nuscenes-devkit's map_pointcloud_to_image per camera plus a plain numpy 4x4 splat, no densification, run in
the devkit venv), and pointglip-data on that same reduced job (K=0); where the time goes (cProfile by stage);
and the encoders (PNG levels, JPEG, sparse). Prints a Markdown report; a benchmark, not a test.
CPU seconds per keyframe are reported beside wall time: on a shared machine they are the steadier figure.
"""

from __future__ import annotations

import argparse
import cProfile
import importlib
import json
import os
import pstats
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import zlib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pointglip_data.convert import ConvertConfig, class_map, convert_dataset
from pointglip_data.convert.allocator import keep_freed_memory
from pointglip_data.convert.encode import (
    PNG_PARAMS,
    PngRows,
    _colours,
    _tile_rows,
    encode_depth_png,
    encode_depth_pngs,
    encode_rendering_png,
    quantise_depth,
    render_depth,
)
from pointglip_data.convert.keyframe import DepthBuffers, process_keyframe
from pointglip_data.convert.png import LEVEL, _deflater
from pointglip_data.convert.sparse import encode_sparse
from pointglip_data.cores import machine_cores
from pointglip_data.nuscenes import open_dataset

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


def _reader(root: str, version: str):
    if (root, version) not in _READERS:
        _READERS[(root, version)] = open_dataset(root, version)
    return _READERS[(root, version)]


def compute_rate(root: Path, version: str, config: ConvertConfig, repeat: int) -> dict:
    """Median per-keyframe wall and CPU seconds of read + process_keyframe, one process (with the allocator
    settings a conversion uses)."""
    keep_freed_memory()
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
    with ProcessPoolExecutor(max_workers=workers, initializer=keep_freed_memory) as pool:
        list(pool.map(_compute_job, jobs[:workers]))  # warm up: tables and numba kernels in each worker
        for _ in range(repeat):
            t0 = time.perf_counter()
            list(pool.map(_compute_job, jobs))
            walls.append((time.perf_counter() - t0) / len(jobs))
    return {"keyframes": len(jobs), "wall_per_kf": statistics.median(walls)}


def _cpu_all() -> float:
    """CPU seconds of this process and of its finished children (pool workers count once the pool has closed)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def end_to_end_rate(
    root: Path, version: str, config: ConvertConfig, workers: int, repeat: int, write_thread: bool | None = None
) -> dict:
    """Median wall and CPU seconds (all processes and threads) per keyframe of `convert_dataset`, and the output
    size."""
    walls, cpus = [], []
    kw = {"splits": ["all"], "workers": workers, "write_thread": write_thread}
    with tempfile.TemporaryDirectory() as tmp:
        convert_dataset(root, version, Path(tmp) / "warm", config, **kw)
        for i in range(repeat):
            t0, c0 = time.perf_counter(), _cpu_all()
            m = convert_dataset(root, version, Path(tmp) / f"r{i}", config, **kw)
            n = sum(1 for k in m["keyframes"].values() if k["status"] == "done")
            walls.append((time.perf_counter() - t0) / n)
            cpus.append((_cpu_all() - c0) / n)
        size = sum(f.stat().st_size for f in (Path(tmp) / "r0").rglob("*") if f.is_file() and ".work" not in f.parts)
    return {
        "keyframes": n,
        "wall_per_kf": statistics.median(walls),
        "cpu_per_kf": statistics.median(cpus),
        "bytes_per_kf": size / n,
        "peak_rss_mb": max(resource.getrusage(w).ru_maxrss for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
        / 1024,
    }


# what the compute workers of a revision run first: the allocator settings a conversion uses, where it has them
ALLOCATOR = """try:
    from pointglip_data.convert.allocator import keep_freed_memory
    keep_freed_memory()
except ImportError:
    pass
"""

BASELINE_SCRIPT = (
    r"""
import json, resource, sys, tempfile, time
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from pointglip_data.convert import ConvertConfig, class_map, convert_dataset
from pointglip_data.convert.keyframe import DepthBuffers, process_keyframe
from pointglip_data.nuscenes import open_dataset
"""
    + ALLOCATOR
    + r"""root, version, repeat, fmt = sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5]
reader = open_dataset(root, version)
config = ConvertConfig()
classes = class_map(config.classes, reader.category_names)
kfs = list(reader.keyframes())
buffers = DepthBuffers()
process_keyframe(kfs[0], reader.load_lidar(kfs[0].lidar), config, classes, buffers)
cpus = []
for _ in range(repeat):
    c0 = time.process_time()
    for kf in kfs:
        process_keyframe(kf, reader.load_lidar(kf.lidar), config, classes, buffers)
    cpus.append((time.process_time() - c0) / len(kfs))
out = {"compute_cpu_per_kf": sorted(cpus)[len(cpus) // 2]}
cfg = ConvertConfig(format=fmt)
with tempfile.TemporaryDirectory() as tmp:
    convert_dataset(root, version, Path(tmp) / "warm", cfg, splits=["all"])
    cpus = []
    for i in range(repeat):
        c0 = time.process_time()
        convert_dataset(root, version, Path(tmp) / f"r{i}", cfg, splits=["all"])
        cpus.append((time.process_time() - c0) / len(kfs))
    out["e2e_cpu_per_kf"] = sorted(cpus)[len(cpus) // 2]
print(json.dumps(out))
"""
)


def _extract(rev: str, dest: str) -> bool:
    """The package as it was at git revision `rev`, extracted under `dest`; False (and git's message) if not."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "pointglip_data"], capture_output=True)
    if archive.returncode:
        print(archive.stderr.decode(), file=sys.stderr)
        return False
    subprocess.run(["tar", "-x", "-C", dest], input=archive.stdout, check=True)
    return True


def baseline_rates(rev: str, root: Path, version: str, repeat: int, fmt: str) -> tuple[dict, dict] | None:
    """Compute and end-to-end CPU seconds per keyframe (one process) of the package at git revision `rev` and of
    this working tree, run at the same time in two subprocesses so that both see the same machine load."""
    with tempfile.TemporaryDirectory() as tmp:
        if not _extract(rev, tmp):
            return None
        procs = [
            subprocess.Popen(
                [sys.executable, "-c", BASELINE_SCRIPT, code, str(root), version, str(repeat), fmt],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for code in (tmp, str(ROOT))
        ]
        outs = [p.communicate() for p in procs]
    if any(p.returncode for p in procs):
        print(*(e for _, e in outs), file=sys.stderr)
        return None
    before, after = (json.loads(o.strip().splitlines()[-1]) for o, _ in outs)
    return before, after


PAIRED_WORKER = (
    r"""
import shutil, sys, tempfile, time
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from pointglip_data.convert import ConvertConfig, class_map, convert_dataset
from pointglip_data.convert.keyframe import DepthBuffers, process_keyframe
from pointglip_data.nuscenes import open_dataset
"""
    + ALLOCATOR
    + r"""root, version, job = sys.argv[2], sys.argv[3], sys.argv[4]
reader = open_dataset(root, version)
config = ConvertConfig()
classes = class_map(config.classes, reader.category_names)
kfs = list(reader.keyframes())
lidars = [reader.load_lidar(kf.lidar) for kf in kfs]
buffers = DepthBuffers()
tmp = Path(tempfile.mkdtemp())


def convert():  # every file, as `pointglip convert` writes them; CPU seconds (the per-core figure)
    out = tmp / "out"
    c0 = time.process_time()
    convert_dataset(root, version, out, config, splits=["all"])
    cpu = time.process_time() - c0
    shutil.rmtree(out)
    return cpu


if job == "e2e":
    convert()  # compile or load the kernels
else:
    for kf, points in zip(kfs, lidars):  # compile or load the kernels, size the buffers
        process_keyframe(kf, points, config, classes, buffers)
print("ready", flush=True)
reps = max(1, 20 // len(kfs))
for _ in sys.stdin:
    if job == "e2e":
        print(sum(convert() for _ in range(reps)) / (reps * len(kfs)), flush=True)
        continue
    t0 = time.perf_counter()
    for _ in range(reps):
        for kf, points in zip(kfs, lidars):
            process_keyframe(kf, points, config, classes, buffers)
    print((time.perf_counter() - t0) / (reps * len(kfs)), flush=True)
shutil.rmtree(tmp)
"""
)


def paired_rates(rev: str, root: Path, version: str, passes: int, job: str = "compute") -> dict | None:
    """`process_keyframe` (job "compute": defaults, lidar already read; wall seconds) or `convert_dataset`
    (job "e2e": defaults, every file written; CPU seconds) of revision `rev` and of this working tree, in two
    processes that take turns, `passes` passes over the keyframes each (the order alternates): on a machine whose
    speed drifts within seconds, the ratio of two passes run back to back is steadier than either rate.
    Returns the median seconds per keyframe of each and the median and quartiles of the per-pair ratios."""
    with tempfile.TemporaryDirectory() as tmp:
        if not _extract(rev, tmp):
            return None
        workers = [
            subprocess.Popen(
                [sys.executable, "-c", PAIRED_WORKER, code, str(root), version, job],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
            )
            for code in (tmp, str(ROOT))
        ]
        try:
            if any(w.stdout is None or w.stdout.readline().strip() != "ready" for w in workers):
                return None
            times: tuple[list[float], list[float]] = ([], [])
            for i in range(passes):
                for k in (0, 1) if i % 2 == 0 else (1, 0):
                    workers[k].stdin.write("go\n")  # type: ignore[union-attr]
                    workers[k].stdin.flush()  # type: ignore[union-attr]
                    times[k].append(float(workers[k].stdout.readline()))  # type: ignore[union-attr]
        finally:
            for w in workers:
                if w.stdin:
                    w.stdin.close()
                w.wait()
    ratios = sorted(b / a for b, a in zip(*times))
    q = statistics.quantiles(ratios, n=4) if len(ratios) > 1 else [ratios[0]] * 3
    return {
        "passes": passes,
        "baseline_per_kf": statistics.median(times[0]),
        "per_kf": statistics.median(times[1]),
        "ratio_median": q[1],
        "ratio_q1": q[0],
        "ratio_q3": q[2],
    }


TRAINVAL_KEYFRAMES = 34_149

# Issue 15's goals, per core: compute >= 50 kf/s, end to end with the defaults >= 10 kf/s. The issue set them on a
# machine where the code of GOALS_REV (the first wave's last commit) ran at the rates below (this benchmark,
# `--repeat 1`). On another machine the goals are those rates times the speed-up they ask for: the `goals` section
# takes turns with GOALS_REV on this machine and compares the paired ratio with that speed-up.
GOALS_REV = "3aba724"
GOALS = {  # (dataset, job): (kf/s of GOALS_REV where the goals were set, the goal in kf/s)
    ("synthetic", "compute"): (12.6, 50.0),
    ("synthetic", "e2e"): (2.3, 10.0),
    ("real fixture", "compute"): (11.3, 50.0),
    ("real fixture", "e2e"): (1.9, 10.0),
}


def dataset_rate(root: Path, version: str, workers: int = 1, write_thread: bool | None = None) -> dict:
    """One end-to-end conversion of a whole dataset with the default settings, with `workers` processes (one:
    with the write thread where it may use two cores, unless `write_thread` is False)."""
    with tempfile.TemporaryDirectory() as tmp:
        # includes start-up (reading the tables, loading the cached compiled kernels), as a user would see it
        t0, c0 = time.perf_counter(), _cpu_all()
        m = convert_dataset(
            root, version, Path(tmp) / "out", ConvertConfig(), workers=workers, write_thread=write_thread
        )
        wall, cpu = time.perf_counter() - t0, _cpu_all() - c0
    n = sum(1 for k in m["keyframes"].values() if k["status"] == "done")
    return {"keyframes": n, "wall_s": wall, "cpu_s": cpu}


def stage_profile(root: Path, version: str, config: ConvertConfig) -> list[tuple[str, float]]:
    reader = _reader(str(root), version)
    classes = class_map(config.classes, reader.category_names)
    kfs = list(reader.keyframes())
    buffers = DepthBuffers()
    process_keyframe(kfs[0], reader.load_lidar(kfs[0].lidar), config, classes, buffers)  # load the kernels
    prof = cProfile.Profile()
    prof.enable()
    for kf in kfs:
        process_keyframe(kf, reader.load_lidar(kf.lidar), config, classes, buffers)
    prof.disable()
    stats = pstats.Stats(prof).stats
    wanted = {
        "load_pcd_bin": "read .pcd.bin",
        "prepare_points": "clean + cap points",
        "ring_neighbours": "ring neighbours for densification (sort + pairs)",
        "project_densify_splat_into": "per camera: transform, densify (K=5), project, splat 4x4 (compiled)",
        "written": "per camera: clear the previous keyframe's tiles this one did not write",
        "_box_images": "box poses, outlines and image bounds, six cameras at once",
        "count_points_in_boxes": "points in 3D boxes per camera",
        "image_bounds": "2D boxes (hull x image)",
        "to": "camera transforms",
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
    rows_skipped: list[str] = []

    def bench(name: str, fn) -> None:
        fn()
        t0 = time.process_time()  # CPU time: steadier than wall time on a shared machine
        for _ in range(10):
            out = fn()
        rows.append((name, 1000 * (time.process_time() - t0) / 10, len(out) / 1024))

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
    bench(
        "16-bit PNG as written (encode_depth_png: png.py, zlib-ng level 2, Sub filter)", lambda: encode_depth_png(depth)
    )
    img = render_depth(depth, "inverse", 2.0, 80.0)
    bench(
        "8-bit 3-channel rendering + PNG, OpenCV (before)",
        lambda: cv2.imencode(".png", render_depth(depth, "inverse", 2.0, 80.0), PNG_PARAMS)[1],
    )
    bench(
        "8-bit rendering + PNG as written (encode_rendering_png: grey, one channel)",
        lambda: encode_rendering_png(depth, "inverse", 2.0, 80.0),
    )
    view = res.views[0]
    png_rows = PngRows()
    bench(
        "both PNGs of a camera as convert writes them (encode_depth_pngs, only the splat's written tiles)",
        lambda: b"".join(
            encode_depth_pngs(view.depth_map, None, ("inverse", 2.0, 80.0), view.tiles, 32, png_rows)  # type: ignore[arg-type]
        ),
    )
    bench("8-bit 3-channel PNG only, OpenCV level 1", lambda: cv2.imencode(".png", img, PNG_PARAMS)[1])
    lines = png_rows.get(q.shape[0], q.shape[1], 2)
    colour = _colours("inverse", 2.0, 80.0)
    no_rendering = np.zeros((0, 1), np.uint8)
    _tile_rows(depth, view.tiles, 32, False, lines, no_rendering, colour)
    raw = lines.tobytes()
    _tile_rows(depth, view.tiles, 32, True, lines, no_rendering, colour)

    def depth_rows() -> bytes:
        _tile_rows(depth, view.tiles, 32, False, lines, no_rendering, colour)
        _tile_rows(depth, view.tiles, 32, True, lines, no_rendering, colour)
        return raw

    bench("16-bit rows only (quantise + Sub filter of the written tiles, compiled; and clearing them)", depth_rows)
    bench("deflate of those rows: zlib level 1", lambda: zlib.compress(raw, 1))
    be = q.astype(">u2").view(np.uint8).reshape(q.shape[0], -1)
    for fname, ftype, filtered in (
        ("None", 0, be),
        ("Up", 2, np.concatenate([be[:1], be[1:] - be[:-1]])),
    ):  # the other PNG filters, on the same rows (Sub is what png.py writes)
        other = np.concatenate([np.full((be.shape[0], 1), ftype, np.uint8), filtered], axis=1).tobytes()
        bench(
            f"deflate (zlib-ng level 2) of the rows with filter {fname}", lambda o=other: _deflater.compress(o, LEVEL)
        )
    for name, module, call in (
        ("ISA-L (isal) level 1", "isal.isal_zlib", lambda m: m.compress(raw, 1)),
        ("ISA-L (isal) level 3", "isal.isal_zlib", lambda m: m.compress(raw, 3)),
        ("libdeflate (deflate) level 1", "deflate", lambda m: m.zlib_compress(raw, 1)),
        ("libdeflate (deflate) level 6", "deflate", lambda m: m.zlib_compress(raw, 6)),
        ("zlib-ng (zlib_ng) level 1", "zlib_ng.zlib_ng", lambda m: m.compress(raw, 1)),
        ("zlib-ng (zlib_ng) level 2 (used)", "zlib_ng.zlib_ng", lambda m: m.compress(raw, 2)),
    ):
        try:
            mod = importlib.import_module(module)
        except ImportError:
            rows_skipped.append(name)
            continue
        bench(f"deflate of those rows: {name}", lambda mod=mod, call=call: call(mod))
    bench("8-bit JPEG q=95 (lossy; not used)", lambda: cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])[1])
    bench("sparse .npz (format 2), the whole keyframe (6 cameras)", lambda: encode_sparse(res.views, 4, 4, "weighted"))
    for name in rows_skipped:
        rows.append((f"{name}: not installed", float("nan"), float("nan")))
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


SECTIONS = ("baseline", "paired", "paired-e2e", "goals", "compute", "e2e", "devkit", "profile", "encoders", "dataset")


def _rate(r: dict | None, key: str = "wall_per_kf") -> str:
    return f"{1 / r[key]:.1f} kf/s" if r else "n/a"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--synthetic", type=Path, default=Path(tempfile.gettempdir()) / "pointglip-bench-synth")
    ap.add_argument("--real", type=Path, default=ROOT.parent / "shared" / "fixtures" / "nuscenes-real")
    ap.add_argument("--dataset", type=Path, default=Path(tempfile.gettempdir()) / "pointglip-bench-synth-200")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--baseline", default=None, help="git revision to time side by side (e.g. the last release)")
    ap.add_argument("--sections", default=",".join(SECTIONS), help=f"comma-separated subset of {', '.join(SECTIONS)}")
    ap.add_argument(
        "--devkit-python",
        default=os.environ.get("POINTGLIP_DEVKIT_PYTHON", str(ROOT / ".venv-devkit" / "bin" / "python")),
    )
    args = ap.parse_args()
    sections = set(args.sections.split(","))
    if not (args.synthetic / "v1.0-synth").exists():
        from pointglip_data.synth import SynthConfig, generate

        generate(SynthConfig(scenes=2, samples_per_scene=10, sweeps=False), args.synthetic, workers=2)
    datasets = [("synthetic", args.synthetic, "v1.0-synth")]
    if (args.real / "v1.0-mini").exists():
        datasets.append(("real fixture", args.real, "v1.0-mini"))
    full, reduced = ConvertConfig(), ConvertConfig(interp_points=0)
    print(f"machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.1f} at start\n")
    results: dict = {}
    print("| dataset | job | pointglip-data | baseline / devkit way | ratio |")
    print("|---|---|---|---|---|")
    for name, root, version in datasets:
        r = results[name] = {}
        if "compute" in sections:
            r["compute_1"] = c1 = compute_rate(root, version, full, args.repeat)
            r["compute_k0"] = c0 = compute_rate(root, version, reduced, args.repeat)
            r["compute_2"] = c2 = compute_rate_workers(root, version, full, 2, args.repeat)
        if "baseline" in sections and args.baseline:
            pair = r["baseline"] = baseline_rates(args.baseline, root, version, args.repeat, "png")
            if pair:
                before, after = pair
                for key, label in (("compute_cpu_per_kf", "compute, K=5"), ("e2e_cpu_per_kf", "end to end, defaults")):
                    print(
                        f"| {name} | {label}, 1 process, CPU, run at the same time as {args.baseline} "
                        f"| {1 / after[key]:.1f} kf/s | {1 / before[key]:.1f} kf/s ({args.baseline}) "
                        f"| **{before[key] / after[key]:.1f}x** |"
                    )
        if "paired" in sections and args.baseline:
            pr = r["paired"] = paired_rates(args.baseline, root, version, max(10, 10 * args.repeat))
            if pr:
                print(
                    f"| {name} | compute, K=5, 1 process, {pr['passes']} passes taking turns with {args.baseline} "
                    f"| {1 / pr['per_kf']:.1f} kf/s | {1 / pr['baseline_per_kf']:.1f} kf/s ({args.baseline}) "
                    f"| **{pr['ratio_median']:.2f}x** paired median (quartiles {pr['ratio_q1']:.2f}-"
                    f"{pr['ratio_q3']:.2f}) |"
                )
        if "paired-e2e" in sections and args.baseline:
            pe = r["paired_e2e"] = paired_rates(args.baseline, root, version, max(10, 10 * args.repeat), "e2e")
            if pe:
                print(
                    f"| {name} | end to end, defaults, 1 process, CPU, {pe['passes']} passes taking turns with "
                    f"{args.baseline} | {1 / pe['per_kf']:.1f} kf/s | {1 / pe['baseline_per_kf']:.1f} kf/s "
                    f"({args.baseline}) | **{pe['ratio_median']:.2f}x** paired median (quartiles "
                    f"{pe['ratio_q1']:.2f}-{pe['ratio_q3']:.2f}) |"
                )
        if "goals" in sections:
            for job, label in (("compute", "compute, K=5, 1 process"), ("e2e", "end to end, defaults, CPU")):
                then, goal = GOALS[(name, job)]
                g = r[f"goals_{job}"] = paired_rates(GOALS_REV, root, version, max(10, 10 * args.repeat), job)
                if g:
                    need = goal / then
                    print(
                        f"| {name} | issue 15's goal, {label}: {goal:.0f} kf/s = {need:.2f}x {GOALS_REV} "
                        f"({then} kf/s where it was set) | **{g['ratio_median']:.2f}x** {GOALS_REV}, taking turns "
                        f"(quartiles {g['ratio_q1']:.2f}-{g['ratio_q3']:.2f}; {1 / g['per_kf']:.1f} against "
                        f"{1 / g['baseline_per_kf']:.1f} kf/s here) | {then * g['ratio_median']:.1f} kf/s there "
                        f"| {'met' if g['ratio_median'] >= need else 'not met'} "
                        f"({g['ratio_median'] / need:.2f}x the goal) |"
                    )
        if "compute" in sections:
            print(f"| {name} | compute, 1 process, K=5 | {_rate(c1)} wall, {_rate(c1, 'cpu_per_kf')} cpu | | |")
            print(f"| {name} | compute, 1 process, K=0 | {_rate(c0)} wall, {_rate(c0, 'cpu_per_kf')} cpu | | |")
            print(f"| {name} | compute, 2 workers, K=5 | {_rate(c2)} wall | | |")
        if "e2e" in sections:
            jobs = {
                "e2e_1": ("end to end, PNG + renderings 1600x900 (defaults), 1 process", full, 1),
                "e2e_1_seq": (
                    "end to end, defaults, 1 process, one keyframe at a time (no write thread)",
                    full,
                    1,
                    False,
                ),
                "e2e_2": ("end to end, PNG + renderings 1600x900 (defaults), 2 workers", full, 2),
                "e2e_none": (
                    "end to end, 16-bit PNG only (--renderings none), 1 process",
                    ConvertConfig(renderings="none"),
                    1,
                ),
                "e2e_none_2": (
                    "end to end, 16-bit PNG only (--renderings none), 2 workers",
                    ConvertConfig(renderings="none"),
                    2,
                ),
                "e2e_sparse": ("end to end, --format sparse, 1 process", ConvertConfig(format="sparse"), 1),
                "e2e_half": (
                    "end to end, PNG + renderings 800x450 (--scale 0.5), 1 process",
                    ConvertConfig(scale=0.5),
                    1,
                ),
            }
            base = r.get("baseline")[0] if r.get("baseline") else None
            for key, (label, cfg, workers, *thread) in jobs.items():
                e = r[key] = end_to_end_rate(root, version, cfg, workers, args.repeat, *thread)
                cell = f"{_rate(e)} wall, {_rate(e, 'cpu_per_kf')} per CPU-s, {e['bytes_per_kf'] / 1024:.0f} KiB/kf"
                ratio = ""
                if key == "e2e_1" and base:
                    cell_b = f"{1 / base['e2e_cpu_per_kf']:.1f} kf/s per CPU-s ({args.baseline})"
                    ratio = f"**{base['e2e_cpu_per_kf'] / e['cpu_per_kf']:.1f}x** cpu"
                else:
                    cell_b = ""
                print(f"| {name} | {label} | {cell}, peak RSS {e['peak_rss_mb']:.0f} MB | {cell_b} | {ratio} |")
        if "devkit" in sections and "compute" in sections:
            dk = r["devkit"] = devkit_rate(root, version, args.devkit_python, args.repeat)
            if dk:
                print(
                    f"| {name} | the devkit way (K=0) against compute K=0 | {_rate(c0)} wall | {_rate(dk)} wall | "
                    f"{dk['wall_per_kf'] / c0['wall_per_kf']:.1f}x wall, {dk['cpu_per_kf'] / c0['cpu_per_kf']:.1f}x cpu |"
                )
                print(
                    f"| {name} | the devkit way (K=0) against compute K=5 | {_rate(c1)} wall | {_rate(dk)} wall | "
                    f"{dk['wall_per_kf'] / c1['wall_per_kf']:.1f}x wall, {dk['cpu_per_kf'] / c1['cpu_per_kf']:.1f}x cpu |"
                )
    if "dataset" in sections:
        if not (args.dataset / "v1.0-synth").exists():
            from pointglip_data.synth import SynthConfig, generate

            generate(
                SynthConfig(scenes=10, samples_per_scene=20, sweeps=False, camera_images=False), args.dataset, workers=2
            )
        d = results["dataset"] = dataset_rate(args.dataset, "v1.0-synth")
        per_core = d["keyframes"] / d["cpu_s"]
        print(
            f"\nwhole dataset: {d['keyframes']} synthetic keyframes, defaults (PNG + renderings, 1600x900), one process:"
            f" {d['keyframes'] / d['wall_s']:.1f} kf/s wall, {per_core:.1f} kf/s per CPU-second; nuScenes trainval"
            f" ({TRAINVAL_KEYFRAMES:,} keyframes), assuming linear scaling with --workers:"
        )
        for cores in (1, 8, 32):
            print(f"  {cores:>2} cores: {TRAINVAL_KEYFRAMES / (per_core * cores) / 60:.1f} min")
        # the same conversion with one worker per core of this machine: the scaling with --workers, in wall time,
        # against one process working one keyframe at a time (the write thread already uses a second core)
        cores = machine_cores()
        if cores > 1:
            d1 = results["dataset_seq"] = dataset_rate(args.dataset, "v1.0-synth", write_thread=False)
            d2 = results["dataset_workers"] = dataset_rate(args.dataset, "v1.0-synth", workers=cores)
            print(
                f"  one process, one keyframe at a time: {d1['keyframes'] / d1['wall_s']:.1f} kf/s wall"
                f" ({d1['keyframes'] / d1['cpu_s']:.1f} per CPU-second)\n"
                f"  with --workers {cores} here: {d2['keyframes'] / d2['wall_s']:.1f} kf/s wall"
                f" ({d1['wall_s'] / d2['wall_s']:.2f}x one keyframe at a time, {d['wall_s'] / d2['wall_s']:.2f}x with"
                f" the write thread; {d2['keyframes'] / d2['cpu_s']:.1f} kf/s per CPU-second, load average"
                f" {os.getloadavg()[0]:.1f})"
            )
    if "profile" in sections:
        print("\nwhere the time goes (synthetic, compute, ms per keyframe, cProfile):\n")
        print("| stage | ms |\n|---|---|")
        for stage, ms in stage_profile(args.synthetic, "v1.0-synth", full):
            print(f"| {stage} | {ms:.1f} |")
    if "encoders" in sections:
        print("\nencoders (one 1600x900 camera map):\n")
        print("| encoder | ms | KiB |\n|---|---|---|")
        for enc, ms, kib in encoders(args.synthetic, "v1.0-synth"):
            print(f"| {enc} | {ms:.1f} | {kib:.0f} |")
    print(f"\nload average {os.getloadavg()[0]:.1f} at the end")
    print("\n" + json.dumps(results))


if __name__ == "__main__":
    main()
