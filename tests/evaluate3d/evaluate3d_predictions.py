"""Seeded prediction files for the evaluation tests, built from a dataroot's tables with plain json (not our reader).

Kinds: "perturbed" (GT boxes moved, resized, turned, some dropped, plus near false positives), "random" (boxes
anywhere around the ego), "adversarial" (tied scores, duplicate detections, classes left empty, boxes just inside and
beyond the class ranges, far false positives, bicycles parked in racks, boxes exactly at a matching threshold,
shuffled sample order, empty samples).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from pointglip_data.evaluate3d.config import CATEGORY_TO_DETECTION, DETECTION_NAMES

ATTRS = {
    "pedestrian": ["pedestrian.moving", "pedestrian.sitting_lying_down", "pedestrian.standing"],
    "bicycle": ["cycle.with_rider", "cycle.without_rider"],
    "motorcycle": ["cycle.with_rider", "cycle.without_rider"],
    "barrier": [""],
    "traffic_cone": [""],
}
RANGE = {"pedestrian": 40, "motorcycle": 40, "bicycle": 40, "traffic_cone": 30, "barrier": 30}
META = {"use_camera": False, "use_lidar": True, "use_radar": False, "use_map": False, "use_external": False}


def _table(root: Path, version: str, name: str) -> list[dict]:
    return json.loads((root / version / f"{name}.json").read_text())


def scene_samples(root: Path, version: str, scene_names: list[str]) -> list[str]:
    scenes = {s["token"] for s in _table(root, version, "scene") if s["name"] in scene_names}
    return [s["token"] for s in _table(root, version, "sample") if s["scene_token"] in scenes]


def _quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _yaw(q: list[float]) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def make_results(root: Path, version: str, sample_tokens: list[str], kind: str, seed: int) -> dict:
    """A results dict covering exactly `sample_tokens`."""
    rng = np.random.default_rng(seed)
    cats = {c["token"]: c["name"] for c in _table(root, version, "category")}
    inst = {i["token"]: cats[i["category_token"]] for i in _table(root, version, "instance")}
    anns: dict[str, list[dict]] = {t: [] for t in sample_tokens}
    for a in _table(root, version, "sample_annotation"):
        if a["sample_token"] in anns:
            anns[a["sample_token"]].append({**a, "category": inst[a["instance_token"]]})
    sd = {d["sample_token"]: d for d in _table(root, version, "sample_data") if d["is_key_frame"]}
    poses = {p["token"]: p for p in _table(root, version, "ego_pose")}
    lidar = {}
    for d in _table(root, version, "sample_data"):
        if d["is_key_frame"] and "LIDAR_TOP" in d["filename"]:
            lidar[d["sample_token"]] = poses[d["ego_pose_token"]]["translation"]
    del sd
    emptiable = [n for n in DETECTION_NAMES if n not in ("bicycle", "motorcycle")]  # those are kept for the racks
    empty = set(rng.choice(emptiable, size=2, replace=False).tolist()) if kind == "adversarial" else set()
    results: dict[str, list[dict]] = {}
    for token in sample_tokens:
        boxes: list[dict] = []
        ego = lidar[token]

        def add(name, xyz, size, yaw, score, vel=None, attr=None, boxes=boxes, token=token):
            if name in empty or len(boxes) >= 500:
                return
            if attr is None:
                attr = str(rng.choice(ATTRS.get(name, ["vehicle.moving", "vehicle.parked", "vehicle.stopped"])))
                if rng.random() < 0.1:
                    attr = ""
            vel = vel if vel is not None else rng.normal(0, 2, 2).tolist()
            boxes.append(
                {
                    "sample_token": token,
                    "translation": [float(v) for v in xyz],
                    "size": [float(max(v, 0.05)) for v in size],
                    "rotation": _quat(float(yaw)),
                    "velocity": [float(v) for v in vel],
                    "detection_name": name,
                    "detection_score": float(score),
                    "attribute_name": attr,
                }
            )

        gts = [a for a in anns[token] if a["category"] in CATEGORY_TO_DETECTION]
        racks = [a for a in anns[token] if a["category"] == "static_object.bicycle_rack"]
        if kind in ("perturbed", "adversarial"):
            for a in gts:
                name = CATEGORY_TO_DETECTION[a["category"]]
                if rng.random() < 0.15:
                    continue
                sigma = rng.choice([0.05, 0.3, 0.8, 1.5, 3.0])
                xyz = np.array(a["translation"]) + np.r_[rng.normal(0, sigma, 2), rng.normal(0, 0.2)]
                size = np.array(a["size"]) * (1 + rng.normal(0, 0.15, 3))
                yaw = _yaw(a["rotation"]) + rng.normal(0, 0.4) + (math.pi if rng.random() < 0.1 else 0)
                score = rng.random()
                if kind == "adversarial":
                    score = float(rng.choice([0.25, 0.5, 0.5, 0.75, 1.0]))  # ties
                add(name, xyz, size, yaw, score)
                if kind == "adversarial" and rng.random() < 0.3:  # duplicate detection, same score
                    add(name, xyz + rng.normal(0, 0.1, 3), size, yaw, score)
                if kind == "adversarial" and rng.random() < 0.1:  # exactly at a matching threshold (x offset)
                    th = float(rng.choice([0.5, 1.0, 2.0, 4.0]))
                    add(name, np.array(a["translation"]) + [th, 0.0, 0.0], a["size"], yaw, 0.6)
            for _ in range(int(rng.integers(0, 6))):  # near false positives of a wrong class
                if gts:
                    a = gts[int(rng.integers(len(gts)))]
                    add(
                        str(rng.choice(DETECTION_NAMES)),
                        np.array(a["translation"]) + rng.normal(0, 1, 3),
                        a["size"],
                        rng.uniform(-3, 3),
                        rng.random() * 0.5,
                    )
        n_random = {"random": 60, "perturbed": 5, "adversarial": 15}[kind]
        for _ in range(n_random):
            name = str(rng.choice(DETECTION_NAMES))
            r = rng.uniform(0, 60) if kind != "adversarial" else rng.uniform(25, 110)  # far false positives
            th = rng.uniform(-math.pi, math.pi)
            xyz = [ego[0] + r * math.cos(th), ego[1] + r * math.sin(th), ego[2] + rng.normal(0, 1)]
            add(name, xyz, rng.uniform(0.3, 5, 3), rng.uniform(-3, 3), rng.random())
        if kind == "adversarial":
            for name in ("car", "pedestrian", "barrier"):  # just inside / just beyond the class range
                lim = RANGE.get(name, 50)
                for r in (lim - 1e-6, lim, lim + 1e-6):
                    add(name, [ego[0] + r, ego[1], ego[2]], [1, 1, 1], 0.0, 0.9)
            for a in racks:  # bicycles and motorcycles parked in racks
                add(str(rng.choice(["bicycle", "motorcycle"])), a["translation"], [0.6, 1.7, 1.2], 0.0, 0.95)
            if rng.random() < 0.2:
                boxes = []  # a sample with no predictions
        results[token] = boxes
    keys = list(results)
    out = {"meta": META, "results": results}
    if kind == "adversarial":
        rng.shuffle(keys)  # file order differs from the table order
        out["results"] = {k: results[k] for k in keys}
        # the toolkit's extensions, which the devkit must ignore: per-box extras, open-vocabulary boxes
        for boxes in results.values():
            for b in boxes[::3]:
                b["pointglip"] = {"score_2d": b["detection_score"], "quality": 1.0}
        first = keys[0]
        extra = {**(results[first][0] if results[first] else {}), "detection_name": "stroller", "attribute_name": ""}
        out["open_vocabulary_results"] = {first: [extra]} if results[first] else {}
    return out
