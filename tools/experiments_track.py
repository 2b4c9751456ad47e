"""Before / after table for track-refined detections, and the tracker's AMOTA, on a synthetic dataset.

    .venv/bin/python tools/experiments_track.py --work /tmp/trk-exp [--scenes 9] [--seed 7] [--velocity zero|noise]
    .venv/bin/python tools/experiments_track.py --work /tmp/trk-oracle --oracle-lift

--oracle-lift: instead of simulated detections, the oracle lift of tools/experiments_lift.py (convert's ground-truth
2D boxes of val lifted with the keyframes' lidar) on a 2-scene x 10-keyframe synthetic dataset with sweeps, split
synth_val.

Makes a synthetic dataroot (`pointglip synth`: moving and parked actors, consistent instance tokens), simulated
detections of a split (tests/evaluate3d/evaluate3d_predictions.py "perturbed": ground-truth boxes moved, resized,
turned, some dropped, false positives added; velocity zero, as a lift without motion estimate writes, or noise), tracks them
(`track_dataset(..., write_detections=...)`), and scores detections before and after refinement with evaluate3d
(mAP, NDS, mATE, mAOE, mAVE) and the tracks with evaluate3d --task tracking (AMOTA, AMOTP, IDS). Prints a markdown
table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "evaluate3d"))
sys.path.insert(0, str(ROOT / "tools"))
import numpy as np
from evaluate3d_predictions import META, scene_samples
from tracking_predictions import gt_tracks

from pointglip_data.evaluate3d import evaluate3d
from pointglip_data.evaluate3d.tracking import evaluate_tracking
from pointglip_data.synth import SynthConfig, generate
from pointglip_data.track import track_dataset


def simulated_detections(root: Path, version: str, tokens: list[str], seed: int, velocity: str) -> dict:
    """A lift-like detector on the ground truth of the 7 tracking classes: centre noise 0.3 m, yaw noise 0.2 rad
    (flipped 10% of the time), 15% of boxes missed, a score per object (uniform 0.3-1) with per-box noise 0.1, and
    per keyframe 3 false positives near real objects (score 0-0.4)."""
    rng = np.random.default_rng(seed)
    results: dict[str, list] = {t: [] for t in tokens}
    all_boxes = []
    for boxes in gt_tracks(root, version, tokens).values():
        base = rng.uniform(0.3, 1.0)
        for token, a in boxes:
            all_boxes.append((token, a))
            if rng.random() < 0.15:
                continue
            w, x, y, z = a["rotation"]
            yaw = 2 * np.arctan2(z, w) + rng.normal(0, 0.2) + (np.pi if rng.random() < 0.1 else 0.0)
            results[token].append(_det(token, np.array(a["translation"]) + np.r_[rng.normal(0, 0.3, 2), 0], a, yaw,
                                       float(np.clip(base + rng.normal(0, 0.1), 0.01, 1)), rng, velocity))  # fmt: skip
    by_token: dict[str, list] = {}
    for token, a in all_boxes:
        by_token.setdefault(token, []).append(a)
    for token, anns in by_token.items():
        for _ in range(3):
            a = anns[int(rng.integers(len(anns)))]
            xyz = np.array(a["translation"]) + np.r_[rng.uniform(-8, 8, 2), 0]
            results[token].append(_det(token, xyz, a, rng.uniform(-3, 3), rng.uniform(0, 0.4), rng, velocity))
    return {"meta": META, "results": results}


def _det(token, xyz, a, yaw, score, rng, velocity) -> dict:
    vel = [0.0, 0.0] if velocity == "zero" else rng.normal(0, 2, 2).tolist()
    return {
        "sample_token": token, "translation": [float(v) for v in xyz], "size": a["size"],
        "rotation": [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))], "velocity": vel,
        "detection_name": a["tracking_name"], "detection_score": float(score), "attribute_name": "",
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--scenes", type=int, default=9)
    ap.add_argument("--samples", type=int, default=12, help="keyframes per scene")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--split", default="synth_train", help="a split of the synthetic dataset's splits.json")
    ap.add_argument(
        "--velocity", choices=("zero", "noise"), default="zero",
        help="detections' velocity: zero (a lift without motion estimate) or the generator's N(0, 2 m/s) noise",
    )  # fmt: skip
    ap.add_argument("--oracle-lift", action="store_true", help="track the oracle lift's boxes (see above)")
    args = ap.parse_args()
    if args.oracle_lift:
        oracle_lift(args.work)
        return
    root = args.work / "synth"
    if not (root / "v1.0-synth").is_dir():
        cfg = SynthConfig(
            scenes=args.scenes, samples_per_scene=args.samples, objects_per_scene=40, sweeps=False, camera_images=False
        )
        generate(cfg, root)
    version, split = "v1.0-synth", args.split
    splits = json.loads((root / version / "splits.json").read_text())
    tokens = scene_samples(root, version, splits[split])
    dets = args.work / "boxes3d.json"
    dets.write_text(json.dumps(simulated_detections(root, version, tokens, args.seed, args.velocity)))
    run = track_dataset(
        root, version, dets, args.work / "tracks.json", split=split, overwrite=True,
        write_detections=args.work / "refined.json",
    )  # fmt: skip
    print(
        f"{len(tokens)} keyframes of {split}, {run.detections} detections, {run.tracks} tracks, velocity {args.velocity}"
    )
    report(root, version, split, dets, args.work)


def oracle_lift(work: Path) -> None:
    from experiments_lift import oracle_detections

    from pointglip_data.convert import ConvertConfig, convert_dataset
    from pointglip_data.lift import lift_dataset

    data, conv, version = work / "data", work / "conv", "v1.0-synth"
    if not (data / version).is_dir():
        generate(SynthConfig(scenes=2, samples_per_scene=10, camera_images=False), data)
    if not (conv / "manifest.json").exists():
        convert_dataset(data, version, conv, ConvertConfig(scale=0.25, classes="detection"))
    dets = oracle_detections(conv / "coco_val.json", work / "oracle_dets.json")
    lift_dataset(data, version, conv, dets, work / "boxes3d.json", split="val", overwrite=True)
    run = track_dataset(
        data, version, work / "boxes3d.json", work / "tracks.json", split="synth_val", overwrite=True,
        write_detections=work / "refined.json",
    )  # fmt: skip
    print(f"oracle lift, synth_val: {run.samples} keyframes, {run.detections} boxes, {run.tracks} tracks")
    report(data, version, "synth_val", work / "boxes3d.json", work)


def report(root: Path, version: str, split: str, dets: Path, work: Path) -> None:
    trk = evaluate_tracking(root, version, work / "tracks.json", split)
    print(
        f"tracking: AMOTA {trk.overall('amota'):.3f}, AMOTP {trk.overall('amotp'):.3f}, "
        f"IDS {trk.overall('ids'):.0f}, MOTA {trk.overall('mota'):.3f}"
    )
    print()
    print("| detections | mAP | NDS | mATE | mAOE | mAVE |")
    print("|---|---|---|---|---|---|")
    for name, path in (("as detected", dets), ("track-refined", work / "refined.json")):
        m = evaluate3d(root, version, path, split).metrics
        e = m.tp_errors
        print(
            f"| {name} | {m.mean_ap:.4f} | {m.nd_score:.4f} | {e['trans_err']:.3f} | {e['orient_err']:.3f} | "
            f"{e['vel_err']:.3f} |"
        )


if __name__ == "__main__":
    main()
