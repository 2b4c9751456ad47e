#!/usr/bin/env python
"""Table loading at nuScenes v1.0-trainval scale: pointglip-data's reader vs the official nuscenes-devkit.

    python tools/bench_tables.py --root /tmp/trainval-tables [--scale 1.0] [--repeat 1]

Makes (once) a dataroot holding only the 13 tables, sized like v1.0-trainval (34,149 samples, 850 scenes,
~2.6M sample_data and ego_pose rows, ~1.17M annotations, 64k instances), then loads it in fresh processes:
`NuScenes(version, dataroot)` in the devkit venv (.venv-devkit or $POINTGLIP_DEVKIT_PYTHON), and
`pointglip_data.nuscenes.open_dataset` (with full validation) in this venv. Reports wall time and peak RSS.
A one-off benchmark, not a test.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import orjson

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from pointglip_data.evaluate3d.config import ATTRIBUTE_NAMES
from pointglip_data.nuscenes.detection import CATEGORY_TO_DETECTION, DETECTION_NAMES
from pointglip_data.nuscenes.splits import scenes_of_split
from pointglip_data.synth.categories import CATEGORIES

ROOT = Path(__file__).resolve().parents[1]
VERSION = "v1.0-trainval"

CAMS = ["CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT"]
RADARS = ["RADAR_FRONT", "RADAR_FRONT_LEFT", "RADAR_FRONT_RIGHT", "RADAR_BACK_LEFT", "RADAR_BACK_RIGHT"]
CHANNELS = ["LIDAR_TOP", *CAMS, *RADARS]
# per keyframe interval: 10 lidar sweeps, 6 frames per camera, 6 per radar = 76 sample_data rows (as trainval: 2.63M)
PER_SAMPLE = {"LIDAR_TOP": 10, **{c: 6 for c in CAMS}, **{r: 6 for r in RADARS}}


def tok(*parts: object) -> str:
    return hashlib.md5("|".join(map(str, parts)).encode()).hexdigest()


class TableWriter:
    """Streams a JSON array to disk in orjson-encoded chunks, so making 2.6M rows needs little memory."""

    def __init__(self, path: Path) -> None:
        self.fh = open(path, "wb")
        self.fh.write(b"[\n")
        self.first = True

    def write(self, records: list[dict]) -> None:
        if not records:
            return
        body = b",\n".join(orjson.dumps(r, option=orjson.OPT_INDENT_2) for r in records)
        self.fh.write((b"" if self.first else b",\n") + body)
        self.first = False

    def close(self) -> None:
        self.fh.write(b"\n]\n")
        self.fh.close()


def make_tables(root: Path, scale: float) -> dict[str, int]:
    rng = np.random.default_rng(0)
    tdir = root / VERSION
    tdir.mkdir(parents=True, exist_ok=True)
    (root / "maps").mkdir(exist_ok=True)
    n_scenes = max(1, int(850 * scale))
    # the official trainval scene names (val's first), so that `--split val` selects val's 150 scenes at full size
    n_val = max(1, round(150 * scale))
    scene_names = scenes_of_split("val")[:n_val] + scenes_of_split("train")[: n_scenes - n_val]
    per_scene = 40
    n_logs = 68
    counts: dict[str, int] = {}

    def dump(name: str, records: list[dict]) -> None:
        (tdir / f"{name}.json").write_bytes(orjson.dumps(records, option=orjson.OPT_INDENT_2))
        counts[name] = len(records)

    cats = [{"token": tok("cat", i), "name": c.name, "description": "d"} for i, c in enumerate(CATEGORIES)]
    dump("category", cats)
    attrs = [{"token": tok("attr", i), "name": a, "description": "d"} for i, a in enumerate(ATTRIBUTE_NAMES)]
    dump("attribute", attrs)
    dump("visibility", [{"token": str(i + 1), "level": f"v{i}", "description": "d"} for i in range(4)])
    dump(
        "sensor",
        [
            {"token": tok("sensor", c), "channel": c, "modality": c.split("_")[0].lower().replace("cam", "camera")}
            for c in CHANNELS
        ],
    )
    logs = [
        {
            "token": tok("log", i),
            "logfile": f"log{i}",
            "vehicle": "n015",
            "date_captured": "2018-07-24",
            "location": "singapore-onenorth",
        }
        for i in range(n_logs)
    ]
    dump("log", logs)
    png = bytes.fromhex(
        "89504e470d0a1a0a0000000d4948445200000001000000010800000000"
        "3a7e9b550000000a49444154789c63600000000200015e7a9e0d0000000049454e44ae426082"
    )
    maps = []
    for m in range(4):
        fn = f"maps/{tok('map', m)}.png"
        (root / fn).write_bytes(png)
        maps.append(
            {
                "token": tok("map", m),
                "log_tokens": [lg["token"] for lg in logs[m::4]],
                "category": "semantic_prior",
                "filename": fn,
            }
        )
    dump("map", maps)
    cs = []
    for s in range(n_scenes):
        for c in CHANNELS:
            K = [[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]] if c.startswith("CAM") else []
            cs.append(
                {
                    "token": tok("cs", s, c),
                    "sensor_token": tok("sensor", c),
                    "translation": [1.0, 0.0, 1.5],
                    "rotation": [0.5, -0.5, 0.5, -0.5],
                    "camera_intrinsic": K,
                }
            )
    dump("calibrated_sensor", cs)
    scenes, samples = [], []
    for s in range(n_scenes):
        toks = [tok("sample", s, k) for k in range(per_scene)]
        scenes.append(
            {
                "token": tok("scene", s),
                "log_token": logs[s % n_logs]["token"],
                "nbr_samples": per_scene,
                "first_sample_token": toks[0],
                "last_sample_token": toks[-1],
                "name": scene_names[s],
                "description": "synthetic benchmark scene",
            }
        )
        for k in range(per_scene):
            samples.append(
                {
                    "token": toks[k],
                    "timestamp": 1_530_000_000_000_000 + s * 10**9 + k * 500_000,
                    "prev": toks[k - 1] if k else "",
                    "next": toks[k + 1] if k + 1 < per_scene else "",
                    "scene_token": tok("scene", s),
                }
            )
    dump("scene", scenes)
    dump("sample", samples)
    sd_w, ep_w = TableWriter(tdir / "sample_data.json"), TableWriter(tdir / "ego_pose.json")
    keyframe_xy: dict[tuple[int, int], list[float]] = {}  # (scene, keyframe) -> the lidar keyframe's ego x, y
    n_sd = 0
    for s in range(n_scenes):
        sd_chunk, ep_chunk = [], []
        for c in CHANNELS:
            n = PER_SAMPLE[c] * per_scene
            toks = [tok("sd", s, c, j) for j in range(n)]
            for j in range(n):
                k = j // PER_SAMPLE[c]
                ts = 1_530_000_000_000_000 + s * 10**9 + j * (500_000 // PER_SAMPLE[c])
                key = j % PER_SAMPLE[c] == 0
                cam = c.startswith("CAM")
                folder = "samples" if key else "sweeps"
                ext = "jpg" if cam else ("pcd.bin" if c == "LIDAR_TOP" else "pcd")
                sd_chunk.append(
                    {
                        "token": toks[j],
                        "sample_token": tok("sample", s, k),
                        "ego_pose_token": toks[j],
                        "calibrated_sensor_token": tok("cs", s, c),
                        "timestamp": ts,
                        "fileformat": "jpg" if cam else "pcd",
                        "is_key_frame": key,
                        "height": 900 if cam else 0,
                        "width": 1600 if cam else 0,
                        "filename": f"{folder}/{c}/n015-2018-07-24-11-22-45+0800__{c}__{ts}.{ext}",
                        "prev": toks[j - 1] if j else "",
                        "next": toks[j + 1] if j + 1 < n else "",
                    }
                )
                yaw = rng.uniform(-np.pi, np.pi)
                ep_chunk.append(
                    {
                        "token": toks[j],
                        "timestamp": ts,
                        "rotation": [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))],
                        "translation": [float(v) for v in rng.uniform(0, 2000, 2)] + [0.0],
                    }
                )
                if key and c == "LIDAR_TOP":
                    keyframe_xy[(s, k)] = ep_chunk[-1]["translation"][:2]
        sd_w.write(sd_chunk)
        ep_w.write(ep_chunk)
        n_sd += len(sd_chunk)
    sd_w.close()
    ep_w.close()
    counts["sample_data"] = counts["ego_pose"] = n_sd
    ann_w = TableWriter(tdir / "sample_annotation.json")
    instances: list[dict] = []
    results: dict[str, list[dict]] = {}
    n_ann = 0
    for s in range(n_scenes):
        # 92 instances per scene, each seen in 15 consecutive keyframes: ~34.5 boxes per sample (1.17M in all)
        chunk = []
        for i in range(92):
            first = int(rng.integers(0, per_scene - 15))
            atoks = [tok("ann", s, i, k) for k in range(15)]
            itok = tok("inst", s, i)
            instances.append(
                {
                    "token": itok,
                    "category_token": cats[int(rng.integers(0, 23))]["token"],
                    "nbr_annotations": 15,
                    "first_annotation_token": atoks[0],
                    "last_annotation_token": atoks[-1],
                }
            )
            for k in range(15):
                yaw = rng.uniform(-np.pi, np.pi)
                ex, ey = keyframe_xy[(s, first + k)]  # boxes within 50 m of the ego, as the metric keeps them
                chunk.append(
                    {
                        "token": atoks[k],
                        "sample_token": tok("sample", s, first + k),
                        "instance_token": itok,
                        "visibility_token": str(int(rng.integers(1, 5))),
                        "attribute_tokens": [tok("attr", int(rng.integers(0, 8)))],
                        "translation": [ex + float(rng.uniform(-35, 35)), ey + float(rng.uniform(-35, 35)), 1.0],
                        "size": [float(v) for v in rng.uniform(0.5, 5, 3)],
                        "rotation": [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))],
                        "prev": atoks[k - 1] if k else "",
                        "next": atoks[k + 1] if k < 14 else "",
                        "num_lidar_pts": int(rng.integers(0, 500)),
                        "num_radar_pts": int(rng.integers(0, 20)),
                    }
                )
        ann_w.write(chunk)
        n_ann += len(chunk)
        if s < n_val:
            add_results(results, chunk, cats, instances[-92:], rng, keyframe_xy, s, per_scene, scene_samples=samples)
    ann_w.close()
    counts["sample_annotation"] = n_ann
    dump("instance", instances)
    meta = {"use_camera": False, "use_lidar": True, "use_radar": False, "use_map": False, "use_external": False}
    (root / "results.json").write_bytes(orjson.dumps({"meta": meta, "results": results}))
    counts["result_boxes"] = sum(map(len, results.values()))
    return counts


FALSE_POSITIVES = 40  # per val sample, beside ~19 detections of ground-truth boxes


def add_results(results, chunk, cats, instances, rng, keyframe_xy, s, per_scene, scene_samples) -> None:
    """Detections of one val scene: each detection-class box found with probability 0.75, jittered, plus false
    positives near the ego; every sample of the scene gets a key (the devkit wants them all)."""
    det_of_cat = {c["token"]: CATEGORY_TO_DETECTION.get(c["name"]) for c in cats}
    det_of_inst = {i["token"]: det_of_cat[i["category_token"]] for i in instances}
    first_row = s * per_scene
    for k in range(per_scene):
        results.setdefault(scene_samples[first_row + k]["token"], [])
    for a in chunk:
        name = det_of_inst[a["instance_token"]]
        if name is None or rng.random() > 0.75:
            continue
        t = [a["translation"][0] + rng.normal(0, 0.5), a["translation"][1] + rng.normal(0, 0.5), 1.0]
        results[a["sample_token"]].append(_box(a["sample_token"], t, a["size"], a["rotation"], name, rng))
    for k in range(per_scene):
        token = scene_samples[first_row + k]["token"]
        ex, ey = keyframe_xy[(s, k)]
        for _ in range(FALSE_POSITIVES):
            name = DETECTION_NAMES[int(rng.integers(0, len(DETECTION_NAMES)))]
            yaw = rng.uniform(-np.pi, np.pi)
            t = [ex + float(rng.uniform(-45, 45)), ey + float(rng.uniform(-45, 45)), 1.0]
            size = [float(v) for v in rng.uniform(0.5, 5, 3)]
            results[token].append(
                _box(token, t, size, [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))], name, rng)
            )


def _box(token, translation, size, rotation, name, rng) -> dict:
    attrs = {"pedestrian": "pedestrian.moving", "bicycle": "cycle.with_rider", "motorcycle": "cycle.with_rider"}
    attr = attrs.get(name, "" if name in ("barrier", "traffic_cone") else "vehicle.moving")
    return {
        "sample_token": token,
        "translation": [float(v) for v in translation],
        "size": [float(v) for v in size],
        "rotation": [float(v) for v in rotation],
        "velocity": [0.0, 0.0],
        "detection_name": name,
        "detection_score": float(rng.random()),
        "attribute_name": attr,
    }


MEASURE = r"""
import resource, sys, time, json
t = time.perf_counter()
{body}
dt = time.perf_counter() - t
ru = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({{"seconds": dt, "cpu_seconds": ru.ru_utime + ru.ru_stime, "peak_rss_mb": ru.ru_maxrss / 1024, "check": check}}))
"""

DEVKIT = MEASURE.format(
    body="from nuscenes.nuscenes import NuScenes\nn = NuScenes(version=sys.argv[2], dataroot=sys.argv[1], verbose=False)\ncheck = [len(n.sample), len(n.sample_data), len(n.sample_annotation)]"
)
OURS = MEASURE.format(
    body="from pointglip_data.nuscenes import open_dataset\nr = open_dataset(sys.argv[1], sys.argv[2])\ncheck = [len(r.tables['sample']), len(r.tables['sample_data']), len(r.tables['sample_annotation']), r.cache.state]"
)
DEVKIT_INFO = "import sys\nfrom nuscenes.nuscenes import NuScenes\nNuScenes(version=sys.argv[2], dataroot=sys.argv[1], verbose=True)"
DEVKIT_EVAL = ROOT / "tests" / "interop" / "devkit_detection_eval.py"


def run(python: str, code: str, root: Path, env: dict[str, str] | None = None) -> dict:
    proc = subprocess.run(
        [python, "-c", code, str(root), VERSION], capture_output=True, text=True, env={**os.environ, **(env or {})}
    )
    if proc.returncode:
        raise SystemExit(f"{python} failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_process(cmd: list[str], env: dict[str, str] | None = None) -> dict:
    """A whole process, start to exit: wall seconds, its CPU seconds and peak RSS (wait4's rusage of that child)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env={**os.environ, "MPLBACKEND": "Agg", **(env or {})}
    )
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    err = proc.stderr.read().decode() if proc.stderr else ""
    if os.waitstatus_to_exitcode(status):
        raise SystemExit(f"{' '.join(cmd)} failed:\n{err[-2000:]}")
    return {"seconds": wall, "cpu_seconds": ru.ru_utime + ru.ru_stime, "peak_rss_mb": ru.ru_maxrss / 1024}


def show(name: str, res: dict) -> None:
    check = f"  {res['check']}" if "check" in res else ""
    print(
        f"{name:44s} wall {res['seconds']:7.2f} s  cpu {res['cpu_seconds']:7.2f} s  peak RSS {res['peak_rss_mb']:7.0f} MB{check}",
        flush=True,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, default=Path("/tmp/pointglip-bench-tables"))
    ap.add_argument("--scale", type=float, default=1.0, help="fraction of v1.0-trainval's size")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each warm measurement (the best is reported)")
    ap.add_argument(
        "--sections",
        default="open,cache,commands",
        help="open: the devkit's NuScenes() and ours without the cache; cache: ours cold (building it) and warm; "
        "commands: `pointglip info` and `pointglip evaluate3d --split val`, warm, against the devkit's, whole processes",
    )
    ap.add_argument(
        "--devkit-python",
        default=os.environ.get("POINTGLIP_DEVKIT_PYTHON", str(ROOT / ".venv-devkit" / "bin" / "python")),
    )
    ap.add_argument("--make-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    sections = set(args.sections.split(","))
    if args.make_only:
        print(json.dumps(make_tables(args.root, args.scale)), file=sys.stderr)
        return
    if not (args.root / "results.json").exists():
        # in a child process: a child's peak RSS (ru_maxrss) starts from its parent's at the fork, so the parent
        # that runs the measurements must stay small
        print(f"making tables in {args.root} ...", file=sys.stderr)
        make = [sys.executable, __file__, "--root", str(args.root), "--scale", str(args.scale), "--make-only"]
        subprocess.run(make, check=True)
    size_mb = sum(p.stat().st_size for p in (args.root / VERSION).glob("*.json")) / 2**20
    print(f"tables: {size_mb:.0f} MB of JSON in {args.root / VERSION}", flush=True)
    cache = args.root / VERSION / ".pointglip-cache"
    best: dict[str, dict] = {}

    def record(name: str, results: list[dict]) -> None:
        best[name] = min(results, key=lambda r: r["cpu_seconds"])
        show(name, best[name])

    if "open" in sections:
        record("nuscenes-devkit NuScenes()", [run(args.devkit_python, DEVKIT, args.root) for _ in range(args.repeat)])
        no_cache = {"POINTGLIP_NO_CACHE": "1"}
        record("open_dataset, no cache", [run(sys.executable, OURS, args.root, no_cache) for _ in range(args.repeat)])
    if "cache" in sections:
        cold = []
        for _ in range(args.repeat):
            shutil.rmtree(cache, ignore_errors=True)
            cold.append(run(sys.executable, OURS, args.root))
        record("open_dataset, cold (builds the cache)", cold)
        record(
            "open_dataset, warm (memory-mapped cache)",
            [run(sys.executable, OURS, args.root) for _ in range(max(3, args.repeat))],
        )
        entry = next(cache.iterdir())
        print(f"cache: {sum(f.stat().st_size for f in entry.iterdir()) / 2**20:.0f} MB in {entry}", flush=True)
    if "commands" in sections:
        pointglip = [sys.executable, "-m", "pointglip_data"]
        run(sys.executable, OURS, args.root)  # warm the cache (and the page cache) first
        record(
            "pointglip info (warm)",
            [run_process([*pointglip, "info", str(args.root), "--no-check-files"]) for _ in range(max(3, args.repeat))],
        )
        record(
            "nuscenes-devkit NuScenes(verbose=True)",
            [run_process([args.devkit_python, "-c", DEVKIT_INFO, str(args.root), VERSION]) for _ in range(args.repeat)],
        )
        with tempfile.TemporaryDirectory() as tmp:
            ev = [*pointglip, "evaluate3d", str(args.root), "--results", str(args.root / "results.json")]
            record(
                "pointglip evaluate3d --split val (warm)",
                [
                    run_process([*ev, "--split", "val", "--out", f"{tmp}/ours{i}", "--no-plots", "-q"])
                    for i in range(max(3, args.repeat))
                ],
            )
            devkit = []
            for i in range(args.repeat):
                jobs = Path(tmp) / f"jobs{i}.json"
                out = {"results": str(args.root / "results.json"), "split": "val", "out": f"{tmp}/devkit{i}"}
                jobs.write_text(json.dumps([out]))
                devkit.append(run_process([args.devkit_python, str(DEVKIT_EVAL), str(args.root), VERSION, str(jobs)]))
            record("nuscenes-devkit DetectionEval val", devkit)
            ours = json.loads(Path(f"{tmp}/ours0/metrics_summary.json").read_text())
            theirs = json.loads(Path(f"{tmp}/devkit0/metrics_summary.json").read_text())
            print(
                f"nd_score ours {ours['nd_score']!r} devkit {theirs['nd_score']!r}; mAP ours {ours['mean_ap']!r} devkit {theirs['mean_ap']!r}"
            )
    pairs = [
        ("nuscenes-devkit NuScenes()", "open_dataset, no cache"),
        ("nuscenes-devkit NuScenes()", "open_dataset, warm (memory-mapped cache)"),
        ("open_dataset, no cache", "open_dataset, cold (builds the cache)"),
        ("open_dataset, no cache", "open_dataset, warm (memory-mapped cache)"),
        ("nuscenes-devkit NuScenes(verbose=True)", "pointglip info (warm)"),
        ("nuscenes-devkit DetectionEval val", "pointglip evaluate3d --split val (warm)"),
    ]
    for a, b in pairs:
        if a in best and b in best:
            ra, rb = best[a], best[b]
            print(
                f"{a} / {b}: wall {ra['seconds'] / rb['seconds']:.2f}x, cpu {ra['cpu_seconds'] / rb['cpu_seconds']:.2f}x, "
                f"peak RSS {ra['peak_rss_mb'] / rb['peak_rss_mb']:.2f}x"
            )


if __name__ == "__main__":
    main()
