"""Seeded tracking results files for the tracking evaluation tests, built from a dataroot's tables with plain json.

`make_tracks(root, version, sample_tokens, seed)` perturbs the ground-truth tracks: centre jitter (some beyond the
2 m match distance), dropped boxes (holes the evaluation interpolates), id switches between two tracks of a class,
fragments (a track renamed part way), duplicate tracks next to real ones (conflicting candidates), false tracks,
and scores drawn from a few values (ties within and between tracks).
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from pointglip_data.evaluate3d.config import CATEGORY_TO_DETECTION, TRACKING_NAMES

META = {"use_camera": False, "use_lidar": True, "use_radar": False, "use_map": False, "use_external": False}


def _table(root: Path, version: str, name: str) -> list[dict]:
    return json.loads((root / version / f"{name}.json").read_text())


def gt_tracks(root: Path, version: str, sample_tokens: list[str]) -> dict[str, list[tuple[str, dict]]]:
    """instance token -> [(sample token, annotation)] in time order, tracking classes only."""
    cats = {c["token"]: c["name"] for c in _table(root, version, "category")}
    inst = {i["token"]: cats[i["category_token"]] for i in _table(root, version, "instance")}
    ts = {s["token"]: s["timestamp"] for s in _table(root, version, "sample")}
    wanted = set(sample_tokens)
    tracks: dict[str, list] = defaultdict(list)
    for a in _table(root, version, "sample_annotation"):
        name = CATEGORY_TO_DETECTION.get(inst[a["instance_token"]])
        if a["sample_token"] in wanted and name in TRACKING_NAMES:
            tracks[a["instance_token"]].append((a["sample_token"], {**a, "tracking_name": name}))
    for v in tracks.values():
        v.sort(key=lambda x: ts[x[0]])
    return dict(tracks)


def _box(token: str, xyz, a: dict, tid: str, name: str, score: float) -> dict:
    return {
        "sample_token": token,
        "translation": [float(v) for v in xyz],
        "size": a["size"],
        "rotation": a["rotation"],
        "velocity": [0.0, 0.0],
        "tracking_id": tid,
        "tracking_name": name,
        "tracking_score": float(score),
    }


def make_tracks(root: Path, version: str, sample_tokens: list[str], seed: int) -> dict:
    rng = np.random.default_rng(seed)
    results: dict[str, list] = {t: [] for t in sample_tokens}
    tracks = gt_tracks(root, version, sample_tokens)
    scores = np.array([0.3, 0.5, 0.5, 0.7, 0.9])
    by_class: dict[str, list[str]] = defaultdict(list)
    for inst, boxes in tracks.items():
        by_class[boxes[0][1]["tracking_name"]].append(inst)
    ids = {inst: f"t{k}" for k, inst in enumerate(tracks)}
    ts = {s["token"]: s["timestamp"] for s in _table(root, version, "sample")}
    # id switches: two tracks of a class exchange ids from a time on
    switch_at: dict[str, tuple[int, str]] = {}
    for insts in by_class.values():
        if len(insts) >= 2 and rng.random() < 0.7:
            a, b = rng.choice(len(insts), 2, replace=False)
            boxes_a = tracks[insts[a]]
            t = ts[boxes_a[int(rng.integers(0, len(boxes_a)))][0]]
            switch_at[insts[a]] = (t, ids[insts[b]])
            switch_at[insts[b]] = (t, ids[insts[a]])
    n_extra = 0
    for inst, boxes in tracks.items():
        name = boxes[0][1]["tracking_name"]
        base = float(rng.choice(scores))
        noisy = rng.random() < 0.5
        fragment = int(rng.integers(1, len(boxes))) if len(boxes) > 2 and rng.random() < 0.2 else None
        duplicate = rng.random() < 0.15
        for k, (token, a) in enumerate(boxes):
            if rng.random() < 0.15:
                continue  # dropped
            tid = ids[inst]
            if inst in switch_at and ts[token] >= switch_at[inst][0]:
                tid = switch_at[inst][1]
            if fragment is not None and k >= fragment:
                tid = f"{tid}-frag"
            sigma = 1.5 if rng.random() < 0.1 else 0.25
            xyz = np.array(a["translation"]) + np.r_[rng.normal(0, sigma, 2), 0.0]
            score = base + (rng.normal(0, 0.05) if noisy else 0.0)
            results[token].append(_box(token, xyz, a, tid, name, score))
            if duplicate:
                dup = np.array(a["translation"]) + np.r_[rng.normal(0, 0.6, 2), 0.0]
                results[token].append(_box(token, dup, a, f"{ids[inst]}-dup", name, 0.3))
        # false tracks: near a real object, a few frames
        if rng.random() < 0.3:
            n_extra += 1
            off = rng.uniform(-15, 15, 2)
            for token, a in boxes[: int(rng.integers(1, 4))]:
                xyz = np.array(a["translation"]) + np.r_[off, 0.0]
                results[token].append(_box(token, xyz, a, f"fp{n_extra}", name, float(rng.choice(scores))))
    for token in results:
        order = rng.permutation(len(results[token]))
        results[token] = [results[token][i] for i in order]
    return {"meta": META, "results": results}
