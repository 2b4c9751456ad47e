"""One-off generator for the evaluate3d benchmark: a nuScenes-val-sized dataroot (tables only) and a results file.

    .venv/bin/python tools/make_detection_bench_data.py --out /tmp/det-bench [--scenes 150] [--preds-per-sample 500]

Writes OUT/v1.0-trainval/*.json (the 13 tables, every field the devkit and our reader read), OUT/maps/*.png (1x1
placeholders: the devkit opens the map masks when it loads the tables) and OUT/results.json. The scenes carry the
names of the official `val` split's 150 scenes, 40 or 41 keyframes each (6,019 in all with --scenes 150, like
nuScenes val), so both evaluators run the official `val` split unchanged. Per scene, ~23 tracked objects per keyframe
(~140k boxes) of the 10 detection classes in nuScenes' proportions, plus a few non-detection objects and bicycle
racks, moving linearly (so GT velocities are defined), 0-70 m from a moving ego; point counts fall with distance,
about 8% are 0 (removed by the metric). Predictions: each GT box detected with probability 0.75 at a perturbed
position, size and yaw, then false positives up to `--preds-per-sample` boxes per sample (500, the devkit's cap).
Only what the metric needs is written (no lidar files: neither evaluator reads them).
"""

from __future__ import annotations

import argparse
import hashlib
import math
import sys
from pathlib import Path

import numpy as np
import orjson

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from pointglip_data.evaluate3d.config import ATTRIBUTE_NAMES, DETECTION_NAMES
from pointglip_data.nuscenes.splits import scenes_of_split

# category, detection class (None: not evaluated), share of objects, size (w, l, h), speed m/s when moving
CLASSES = [
    ("vehicle.car", "car", 0.43, (1.95, 4.62, 1.73), 8.0),
    ("human.pedestrian.adult", "pedestrian", 0.19, (0.67, 0.73, 1.77), 1.3),
    ("movable_object.barrier", "barrier", 0.13, (2.53, 0.50, 0.98), 0.0),
    ("movable_object.trafficcone", "traffic_cone", 0.085, (0.41, 0.41, 1.07), 0.0),
    ("vehicle.truck", "truck", 0.08, (2.51, 6.93, 2.84), 6.0),
    ("vehicle.trailer", "trailer", 0.02, (2.90, 12.29, 3.87), 5.0),
    ("vehicle.bus.rigid", "bus", 0.014, (2.95, 11.19, 3.49), 6.0),
    ("vehicle.construction", "construction_vehicle", 0.013, (2.85, 6.37, 3.19), 1.0),
    ("vehicle.motorcycle", "motorcycle", 0.011, (0.77, 2.11, 1.47), 6.0),
    ("vehicle.bicycle", "bicycle", 0.011, (0.60, 1.70, 1.28), 3.0),
    ("animal", None, 0.004, (0.36, 0.73, 0.51), 1.0),
    ("movable_object.debris", None, 0.004, (0.5, 0.5, 0.3), 0.0),
]
RACK = ("static_object.bicycle_rack", (2.5, 8.0, 1.2))
ATTRS = {
    "pedestrian": ["pedestrian.moving", "pedestrian.standing", "pedestrian.sitting_lying_down"],
    "bicycle": ["cycle.with_rider", "cycle.without_rider"],
    "motorcycle": ["cycle.with_rider", "cycle.without_rider"],
}
VEHICLE_ATTRS = ["vehicle.moving", "vehicle.parked", "vehicle.stopped"]
PNG_1x1 = bytes.fromhex(
    "89504e470d0a1a0a0000000d4948445200000001000000010800000000"
    "3a7e9b550000000a49444154789c6360000000020001e221bc330000000049454e44ae426082"
)


def tok(*parts) -> str:
    return hashlib.md5(":".join(map(str, parts)).encode()).hexdigest()


def quat(yaw: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], -1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--scenes", type=int, default=150, help="how many of the 150 val scenes (150: 6,019 samples)")
    ap.add_argument("--preds-per-sample", type=int, default=500)
    ap.add_argument("--objects", type=int, default=23, help="tracked objects per scene (boxes per keyframe)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    root: Path = args.out
    version = "v1.0-trainval"
    (root / version).mkdir(parents=True, exist_ok=True)
    (root / "maps").mkdir(exist_ok=True)

    names = scenes_of_split("val")[: args.scenes]
    n_samples = [41 if i < 19 else 40 for i in range(len(names))]
    cats = [c[0] for c in CLASSES] + [RACK[0]]
    tables: dict[str, list] = {k: [] for k in ("sample", "sample_data", "ego_pose", "scene", "log", "map")}
    tables["category"] = [{"token": tok("cat", c), "name": c, "description": c} for c in cats]
    tables["attribute"] = [{"token": tok("attr", a), "name": a, "description": a} for a in ATTRIBUTE_NAMES]
    tables["visibility"] = [
        {"token": str(i + 1), "level": lv, "description": lv}
        for i, lv in enumerate(["v0-40", "v40-60", "v60-80", "v80-100"])
    ]
    tables["sensor"] = [{"token": tok("sensor"), "channel": "LIDAR_TOP", "modality": "lidar"}]
    cs = tok("cs")
    tables["calibrated_sensor"] = [
        {"token": cs, "sensor_token": tok("sensor"), "translation": [0.94, 0.0, 1.84],
         "rotation": [math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)], "camera_intrinsic": []}
    ]  # fmt: skip
    instances, anns = [], []
    results: dict[str, list] = {}
    share = np.array([c[2] for c in CLASSES])
    share = share / share.sum()
    for si, name in enumerate(names):
        log = tok("log", si)
        tables["log"].append(
            {
                "token": log,
                "logfile": name,
                "vehicle": "bench",
                "date_captured": "2018-08-01",
                "location": "boston-seaport",
            }
        )
        tables["map"].append(
            {
                "token": tok("map", si),
                "log_tokens": [log],
                "category": "semantic_prior",
                "filename": f"maps/{tok('map', si)}.png",
            }
        )
        (root / "maps" / f"{tok('map', si)}.png").write_bytes(PNG_1x1)
        n = n_samples[si]
        s_tok = [tok("sample", si, k) for k in range(n)]
        t0 = 1_533_000_000_000_000 + si * 100_000_000
        ts = t0 + np.arange(n) * 500_000 + rng.integers(-2000, 2000, n)
        heading = rng.uniform(-math.pi, math.pi)
        ego_speed = rng.uniform(0, 8)
        ego = np.stack(
            [
                600 + ego_speed * (ts - t0) * 1e-6 * math.cos(heading),
                1600 + ego_speed * (ts - t0) * 1e-6 * math.sin(heading),
            ],
            -1,
        )
        tables["scene"].append(
            {"token": tok("scene", si), "log_token": log, "nbr_samples": n, "first_sample_token": s_tok[0],
             "last_sample_token": s_tok[-1], "name": name, "description": "bench"}
        )  # fmt: skip
        for k in range(n):
            tables["sample"].append(
                {"token": s_tok[k], "timestamp": int(ts[k]), "prev": s_tok[k - 1] if k else "",
                 "next": s_tok[k + 1] if k + 1 < n else "", "scene_token": tok("scene", si)}
            )  # fmt: skip
            ep = tok("ep", si, k)
            tables["ego_pose"].append(
                {"token": ep, "timestamp": int(ts[k]), "rotation": quat(np.array(heading)).tolist(),
                 "translation": [float(ego[k, 0]), float(ego[k, 1]), 0.0]}
            )  # fmt: skip
            sd = tok("sd", si, k)
            tables["sample_data"].append(
                {"token": sd, "sample_token": s_tok[k], "ego_pose_token": ep, "calibrated_sensor_token": cs,
                 "timestamp": int(ts[k]), "fileformat": "pcd", "is_key_frame": True, "height": 0, "width": 0,
                 "filename": f"samples/LIDAR_TOP/{sd}.pcd.bin", "prev": tok("sd", si, k - 1) if k else "",
                 "next": tok("sd", si, k + 1) if k + 1 < n else ""}
            )  # fmt: skip
        # tracked objects: start around the ego path, move linearly
        m = args.objects
        cls = rng.choice(len(CLASSES), size=m, p=share)
        n_racks = int(rng.integers(0, 3))
        start = ego[rng.integers(0, n, m)] + rng.uniform(-60, 60, (m, 2))
        yaw = rng.uniform(-math.pi, math.pi, m)
        moving = rng.random(m) < 0.5
        speed = np.array([CLASSES[c][4] for c in cls]) * moving * rng.uniform(0.3, 1.3, m)
        base_size = np.array([CLASSES[c][3] for c in cls]) * rng.uniform(0.85, 1.15, (m, 3))
        rack_centres = ego[n // 2] + rng.uniform(-25, 25, (n_racks, 2))
        sample_preds: list[list] = [[] for _ in range(n)]
        for j in range(m + n_racks):
            is_rack = j >= m
            cat = RACK[0] if is_rack else CLASSES[cls[j]][0]
            det = None if is_rack else CLASSES[cls[j]][1]
            it = tok("inst", si, j)
            a_toks = [tok("ann", si, j, k) for k in range(n)]
            if is_rack:
                pos = np.repeat(rack_centres[j - m][None], n, 0)
                size, yj = np.array(RACK[1]), rng.uniform(-math.pi, math.pi)
                vel = np.zeros(2)
            else:
                vel = speed[j] * np.array([math.cos(yaw[j]), math.sin(yaw[j])])
                pos = start[j] + (ts - t0)[:, None] * 1e-6 * vel
                size, yj = base_size[j], yaw[j]
            dist = np.linalg.norm(pos - ego, axis=1)
            pts = rng.poisson(np.clip(4000 / np.maximum(dist, 1) ** 1.6, 0.05, 5000))
            pts[rng.random(n) < 0.05] = 0
            if det in ("bicycle", "motorcycle") and n_racks and j % 2 == 0:  # parked in a rack: filtered out
                pos, vel = np.repeat(rack_centres[j % n_racks][None], n, 0), np.zeros(2)
            attr = ""
            if det in ATTRS:
                attr = str(rng.choice(ATTRS[det]))
            elif det is not None and det not in ("barrier", "traffic_cone"):
                attr = "vehicle.moving" if moving[j] else str(rng.choice(VEHICLE_ATTRS[1:]))
            instances.append(
                {"token": it, "category_token": tok("cat", cat), "nbr_annotations": n,
                 "first_annotation_token": a_toks[0], "last_annotation_token": a_toks[-1]}
            )  # fmt: skip
            rot = quat(np.array(yj)).tolist()
            z = float(size[2] / 2)
            for k in range(n):
                anns.append(
                    {"token": a_toks[k], "sample_token": s_tok[k], "instance_token": it,
                     "visibility_token": str(int(rng.integers(1, 5))),
                     "attribute_tokens": [tok("attr", attr)] if attr else [],
                     "translation": [float(pos[k, 0]), float(pos[k, 1]), z], "size": [float(v) for v in size],
                     "rotation": rot, "prev": a_toks[k - 1] if k else "", "next": a_toks[k + 1] if k + 1 < n else "",
                     "num_lidar_pts": int(pts[k]), "num_radar_pts": int(rng.integers(0, 3)) if det else 0}
                )  # fmt: skip
                if det is not None and rng.random() < 0.75:
                    sigma = rng.choice([0.1, 0.3, 0.7, 1.5])
                    p = [pos[k, 0] + rng.normal(0, sigma), pos[k, 1] + rng.normal(0, sigma), z + rng.normal(0, 0.2)]
                    sample_preds[k].append(
                        (det, p, size * rng.uniform(0.8, 1.2, 3), yj + rng.normal(0, 0.3), vel + rng.normal(0, 1, 2),
                         float(rng.beta(4, 2)), attr if rng.random() < 0.8 else "")
                    )  # fmt: skip
        for k in range(n):
            preds = sample_preds[k]
            n_fp = max(0, args.preds_per_sample - len(preds))
            fp_cls = rng.choice(len(CLASSES) - 2, size=n_fp, p=share[:-2] / share[:-2].sum())
            r = rng.uniform(0, 70, n_fp)
            th = rng.uniform(-math.pi, math.pi, n_fp)
            fx, fy = ego[k, 0] + r * np.cos(th), ego[k, 1] + r * np.sin(th)
            for q in range(n_fp):
                c = CLASSES[fp_cls[q]]
                preds.append(
                    (c[1], [fx[q], fy[q], 1.0], np.array(c[3]) * rng.uniform(0.8, 1.2, 3), rng.uniform(-3, 3),
                     rng.normal(0, 2, 2), float(rng.beta(1, 4)), "")
                )  # fmt: skip
            results[s_tok[k]] = [
                {"sample_token": s_tok[k], "translation": [float(v) for v in p], "size": [float(v) for v in sz],
                 "rotation": quat(np.array(y)).tolist(), "velocity": [float(v) for v in ve], "detection_name": d,
                 "detection_score": sc, "attribute_name": at}
                for d, p, sz, y, ve, sc, at in preds[: args.preds_per_sample]
            ]  # fmt: skip
    tables["instance"] = instances
    tables["sample_annotation"] = anns
    for name, records in tables.items():
        (root / version / f"{name}.json").write_bytes(orjson.dumps(records))
    meta = {"use_camera": False, "use_lidar": True, "use_radar": False, "use_map": False, "use_external": False}
    (root / "results.json").write_bytes(orjson.dumps({"meta": meta, "results": results}))
    print(
        f"{root}: {len(tables['scene'])} scenes, {len(tables['sample'])} samples, {len(anns)} annotations, "
        f"{sum(map(len, results.values()))} predictions"
    )


if __name__ == "__main__":
    assert set(d for _, d, *_ in CLASSES if d) == set(DETECTION_NAMES)
    main()
