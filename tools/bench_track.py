"""The tracker's CPU time per keyframe at a given number of boxes per keyframe (issue 30: <= 1 ms at 200).

Scenes of 40 keyframes (0.5 s apart, nuScenes' rate) with N objects of the 7 tracking classes moving at their
class's speeds, detected with centre noise, 10% missed, 10% false positives, velocities from the detector with noise;
times `track_scene_arrays` (association, update, births and deaths; no file reading or writing).

usage: python tools/bench_track.py [--boxes 200] [--scenes 20] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from pointglip_data.evaluate3d.config import DETECTION_NAMES, TRACKING_NAMES
from pointglip_data.track import DEFAULT_TRACK_SETTINGS, track_scene_arrays

SPEED = {"car": 8, "truck": 6, "bus": 6, "trailer": 4, "pedestrian": 1.2, "motorcycle": 9, "bicycle": 4}


def make_scene(rng: np.random.Generator, boxes: int, frames: int = 40):
    labels = rng.choice([DETECTION_NAMES.index(n) for n in TRACKING_NAMES], size=boxes)
    speed = np.array([SPEED[DETECTION_NAMES[c]] for c in labels]) * rng.random(boxes)
    heading = rng.random(boxes) * 2 * np.pi
    vel = np.c_[np.cos(heading), np.sin(heading)] * speed[:, None]
    start = rng.uniform(-60, 60, (boxes, 2))
    times = np.arange(frames) * 0.5
    f, c, v, lab, sc = [], [], [], [], []
    for k, t in enumerate(times):
        seen = rng.random(boxes) > 0.1
        pos = start[seen] + vel[seen] * t + rng.normal(0, 0.2, (seen.sum(), 2))
        n_fp = boxes // 10
        fp = rng.uniform(-60, 60, (n_fp, 2))
        f.append(np.full(seen.sum() + n_fp, k))
        c.append(np.r_[pos, fp])
        v.append(np.r_[vel[seen] + rng.normal(0, 0.3, (seen.sum(), 2)), np.zeros((n_fp, 2))])
        lab.append(np.r_[labels[seen], rng.choice(labels, n_fp)])
        sc.append(np.r_[rng.uniform(0.3, 1, seen.sum()), rng.uniform(0, 0.4, n_fp)])
    centre = np.concatenate(c)
    return (
        np.concatenate(f),
        times,
        np.c_[centre, np.zeros(len(centre))],
        np.concatenate(v),
        np.concatenate(lab),
        np.concatenate(sc),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--boxes", type=int, default=200, help="objects per keyframe (plus 10%% false positives)")
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    scenes = [make_scene(rng, args.boxes) for _ in range(args.scenes)]
    frames = sum(len(s[1]) for s in scenes)
    boxes = sum(len(s[0]) for s in scenes)
    best = np.inf
    for _ in range(args.repeat):
        t0 = time.process_time()
        for s in scenes:
            track_scene_arrays(*s, DEFAULT_TRACK_SETTINGS)
        best = min(best, time.process_time() - t0)
    out = {
        "keyframes": frames,
        "boxes_per_keyframe": boxes / frames,
        "cpu_ms_per_keyframe": 1000 * best / frames,
        "repeat": args.repeat,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
