"""Write a COCO file with the layout of `convert`'s coco_train.json and nuScenes-like statistics.

Used by docs/fewshot.md's worked example (until convert's own output of the synthetic dataset replaces it) and by
tools/bench_fewshot.py at nuScenes scale. Six images per keyframe (one per camera); objects follow nuScenes' class
frequencies (cars dominate, bicycles are rare); an object near a camera's edge shows in the neighbouring camera as
well (the same instance_token, a second box), as in real six-camera rigs.

    python tools/fewshot_nuscenes_like_coco.py --keyframes 200 --out /tmp/coco_train.json
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

CAMERAS = (
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_BACK_RIGHT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_FRONT_LEFT",
)  # ring order
# Prompt name, raw nuScenes name, share of nuScenes' train boxes (approximate, detection classes).
CLASSES = (
    ("car", "vehicle.car", 0.43),
    ("pedestrian", "human.pedestrian.adult", 0.20),
    ("barrier", "movable_object.barrier", 0.13),
    ("traffic cone", "movable_object.trafficcone", 0.08),
    ("truck", "vehicle.truck", 0.08),
    ("trailer", "vehicle.trailer", 0.025),
    ("bus", "vehicle.bus.rigid", 0.015),
    ("construction vehicle", "vehicle.construction", 0.015),
    ("motorcycle", "vehicle.motorcycle", 0.011),
    ("bicycle", "vehicle.bicycle", 0.009),
)


def nuscenes_like_coco(
    keyframes: int, seed: int = 0, objects_per_keyframe: float = 30.0, edge_share: float = 0.25
) -> dict:
    """The COCO dict: `keyframes` x 6 images; about `objects_per_keyframe` objects each, `edge_share` of them seen
    by two adjacent cameras."""
    rng = np.random.default_rng(seed)
    share = np.array([c[2] for c in CLASSES])
    share = share / share.sum()
    n_obj = rng.poisson(objects_per_keyframe, size=keyframes)
    total = int(n_obj.sum())
    obj_keyframe = np.repeat(np.arange(keyframes), n_obj)
    obj_class = rng.choice(len(CLASSES), size=total, p=share)
    obj_camera = rng.integers(0, 6, size=total)
    obj_twice = rng.random(total) < edge_share
    obj_instance = rng.integers(0, max(1, keyframes * 4), size=total)  # tracks recur across keyframes
    # One box per (object, camera it shows in): the second camera is the ring neighbour.
    box_obj = np.concatenate([np.arange(total), np.flatnonzero(obj_twice)])
    box_cam = np.concatenate([obj_camera, (obj_camera[obj_twice] + 1) % 6])
    order = np.lexsort((box_obj, box_cam, obj_keyframe[box_obj]))
    box_obj, box_cam = box_obj[order], box_cam[order]
    n_box = len(box_obj)
    xy = rng.uniform([0, 200], [1500, 800], size=(n_box, 2)).round(2)
    wh = rng.uniform([8, 8], [400, 300], size=(n_box, 2)).round(2)
    vis = rng.uniform(0.3, 1.0, size=n_box).round(3)
    pts = rng.integers(1, 800, size=n_box)
    depth = rng.uniform(2, 60, size=n_box).round(3)

    images = []
    for k in range(keyframes):
        for j, cam in enumerate(CAMERAS):
            images.append(
                {
                    "id": k * 6 + j + 1,
                    "file_name": f"images/{cam}/k{k:06d}.png",
                    "width": 1600,
                    "height": 900,
                    "sample_token": f"sample{k:06d}",
                    "sample_data_token": f"sd{k:06d}{j}",
                    "camera": cam,
                    "timestamp": 1_533_151_603_000_000 + 500_000 * k + 12_500 * j,
                    "cam_intrinsic": [[1266.417, 0.0, 816.267], [0.0, 1266.417, 491.507], [0.0, 0.0, 1.0]],
                }
            )
    image_of_box = obj_keyframe[box_obj] * 6 + box_cam + 1
    annotations = [
        {
            "id": i + 1,
            "image_id": int(image_of_box[i]),
            "category_id": int(obj_class[box_obj[i]]) + 1,
            "bbox": [float(xy[i, 0]), float(xy[i, 1]), float(wh[i, 0]), float(wh[i, 1])],
            "area": round(float(wh[i, 0] * wh[i, 1]), 2),
            "iscrowd": 0,
            "sample_annotation_token": f"sa{int(box_obj[i]):08d}",
            "instance_token": f"inst{int(obj_instance[box_obj[i]]):07d}",
            "visibility": float(vis[i]),
            "num_points": int(pts[i]),
            "depth": float(depth[i]),
            "box3d": [0.0] * 11,
        }
        for i in range(n_box)
    ]
    categories = [{"id": i + 1, "name": n, "nuscenes_name": raw} for i, (n, raw, _) in enumerate(CLASSES)]
    return {
        "info": {"description": "nuScenes-like COCO (convert layout), tools/fewshot_nuscenes_like_coco.py"},
        "images": images,
        "annotations": annotations,
        "categories": categories,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--keyframes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    from pointglip_data.io.jsonio import write_json

    data = nuscenes_like_coco(args.keyframes, args.seed)
    write_json(args.out, data, indent=False)
    print(f"{args.out}: {len(data['images'])} images, {len(data['annotations'])} boxes")


if __name__ == "__main__":
    main()
