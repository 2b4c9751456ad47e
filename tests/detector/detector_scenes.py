"""Small depth-rendering scenes in `convert`'s COCO layout, made in tmp_path for fast detector tests.

Each image is a pinhole view over a ground plane with a few objects of five classes standing on it, each with its
own silhouette and metric size (a car's body and cabin, a tall truck box, a thin pedestrian with a head, a cone, a
low wide barrier), rendered as `convert` renders depth: 8-bit inverse-depth grey, 3 channels, lidar-like row gaps,
plus a 16-bit `depth_file` (metres x 256). Boxes are the visible extent of each object (occlusion by nearer ones).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from pointglip_data.io.jsonio import write_json

# name: (width m, height m, silhouette)
CLASSES = {
    "car": (1.9, 1.6, "car"),
    "truck": (2.6, 3.4, "box"),
    "pedestrian": (0.7, 1.8, "person"),
    "traffic cone": (0.45, 0.75, "cone"),
    "barrier": (2.2, 0.9, "box"),
}
Z_MIN, Z_MAX = 1.0, 80.0
CAM_HEIGHT = 1.7


def inverse_depth_grey(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) metres, 0 = no return -> (H, W, 3) uint8 inverse-depth rendering."""
    inv = np.where(depth_m > 0, 1.0 / np.maximum(depth_m, Z_MIN), 0.0)
    grey = np.where(depth_m > 0, 20 + 235 * (inv - 1 / Z_MAX) / (1 / Z_MIN - 1 / Z_MAX), 0)
    grey = np.clip(grey, 0, 255).astype(np.uint8)
    return np.repeat(grey[:, :, None], 3, axis=2)


def _silhouette(kind: str, u0: float, v0: float, u1: float, v1: float, uu: np.ndarray, vv: np.ndarray) -> np.ndarray:
    """Boolean mask of one object's silhouette inside its box (u0, v0)-(u1, v1)."""
    w, h = u1 - u0, v1 - v0
    inside = (uu >= u0) & (uu < u1) & (vv >= v0) & (vv < v1)
    if kind == "car":  # body below 55 %, narrower cabin above
        body = inside & (vv >= v0 + 0.45 * h)
        cabin = inside & (uu >= u0 + 0.2 * w) & (uu < u1 - 0.15 * w)
        return body | cabin
    if kind == "person":  # head disc on a narrower torso and legs
        head = ((uu - (u0 + u1) / 2) ** 2 / (0.3 * w) ** 2 + (vv - (v0 + 0.1 * h)) ** 2 / (0.1 * h) ** 2) <= 1
        torso = inside & (vv >= v0 + 0.18 * h) & (np.abs(uu - (u0 + u1) / 2) <= 0.45 * w)
        return head | torso
    if kind == "cone":  # triangle on a base
        frac = np.clip((vv - v0) / max(h, 1e-6), 0, 1)
        return inside & (np.abs(uu - (u0 + u1) / 2) <= 0.5 * w * (0.25 + 0.75 * frac))
    return inside


def render_scene(rng: np.random.Generator, width: int, height: int, n_objects: int):
    """One scene: (depth metres (H, W), annotations [(class name, [x, y, w, h], visible fraction)])."""
    f = 0.8 * width
    cx, cy = width / 2, height * 0.48
    vv, uu = np.mgrid[0:height, 0:width].astype(np.float64)
    with np.errstate(divide="ignore"):
        ground = np.where(vv > cy + 1, f * CAM_HEIGHT / (vv - cy), 0.0)
    ground[ground > Z_MAX] = 0.0
    depth = ground.copy()
    if rng.random() < 0.7:  # a far wall of buildings behind the scene
        wall_z = rng.uniform(35, 60)
        wall_top = cy - f * rng.uniform(4, 12) / wall_z
        wall = (vv >= wall_top) & ((depth == 0) | (depth > wall_z))
        depth[wall] = wall_z
    names = list(CLASSES)
    objects = []
    for _ in range(n_objects):
        name = names[int(rng.integers(len(names)))]
        w_m, h_m, kind = CLASSES[name]
        w_m *= rng.uniform(0.9, 1.1)
        h_m *= rng.uniform(0.9, 1.1)
        z = rng.uniform(5, 30)
        x = rng.uniform(-0.45, 0.45) * z * width / f
        objects.append((z, name, kind, x, w_m, h_m))
    objects.sort(key=lambda o: -o[0])  # far first; nearer ones overwrite (z-buffer)
    owner = np.full((height, width), -1, dtype=np.int64)
    full_masks = []
    for i, (z, _name, kind, x, w_m, h_m) in enumerate(objects):
        u0, u1 = cx + f * (x - w_m / 2) / z, cx + f * (x + w_m / 2) / z
        v1 = cy + f * CAM_HEIGHT / z
        v0 = cy + f * (CAM_HEIGHT - h_m) / z
        mask = _silhouette(kind, u0, v0, u1, v1, uu, vv)
        full_masks.append(mask)
        surface = z + 0.15 * (uu - (u0 + u1) / 2) ** 2 / max((u1 - u0) ** 2, 1.0)  # slightly rounded front
        depth[mask] = surface[mask]
        owner[mask] = i
    annotations = []
    for i, (_z, name, *_rest) in enumerate(objects):
        full = full_masks[i].sum()
        visible = owner == i
        if full == 0 or visible.sum() < 0.3 * full or visible.sum() < 12:
            continue
        ys, xs = np.nonzero(visible)
        x0, y0, x1, y1 = xs.min(), ys.min(), xs.max() + 1, ys.max() + 1
        annotations.append((name, [float(x0), float(y0), float(x1 - x0), float(y1 - y0)], float(visible.sum() / full)))
    # Lidar-like sampling: returns on rows of beams only, each beam a couple of pixels tall after splatting.
    beams = (np.arange(height) % 3) != 2
    depth = depth * beams[:, None] * (rng.random((height, width)) > 0.05)
    depth = np.where(depth > 0, depth * (1 + rng.normal(0, 0.005, depth.shape)), 0.0)
    return depth, annotations


def make_depth_dataset(
    root: Path,
    *,
    n_train: int = 40,
    n_val: int = 30,
    seed: int = 0,
    width: int = 320,
    height: int = 180,
    objects: tuple[int, int] = (2, 6),
) -> tuple[Path, Path]:
    """Write `root/coco_train.json`, `root/coco_val.json` and their images; returns the two paths."""
    rng = np.random.default_rng(seed)
    categories = [{"id": i + 1, "name": n, "nuscenes_name": n.replace(" ", "_")} for i, n in enumerate(CLASSES)]
    cat_id = {c["name"]: c["id"] for c in categories}
    paths = []
    image_id, ann_id = 1, 1
    for split, count in (("train", n_train), ("val", n_val)):
        images, annotations = [], []
        for k in range(count):
            depth, anns = render_scene(rng, width, height, int(rng.integers(objects[0], objects[1] + 1)))
            token = f"{split}{k:04d}"
            rel = f"images/CAM_FRONT/{token}.png"
            rel_depth = f"depth/CAM_FRONT/{token}.png"
            for r, pixels in ((rel, inverse_depth_grey(depth)), (rel_depth, np.round(depth * 256).astype(np.uint16))):
                (root / r).parent.mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(root / r), pixels)
            images.append(
                {
                    "id": image_id,
                    "file_name": rel,
                    "width": width,
                    "height": height,
                    "sample_token": token,
                    "camera": "CAM_FRONT",
                    "depth_file": rel_depth,
                    "cam_intrinsic": [[0.8 * width, 0, width / 2], [0, 0.8 * width, height * 0.48], [0, 0, 1]],
                }
            )
            for name, bbox, vis in anns:
                annotations.append(
                    {
                        "id": ann_id,
                        "image_id": image_id,
                        "category_id": cat_id[name],
                        "bbox": bbox,
                        "area": bbox[2] * bbox[3],
                        "iscrowd": 0,
                        "visibility": vis,
                    }
                )
                ann_id += 1
            image_id += 1
        path = root / f"coco_{split}.json"
        write_json(path, {"images": images, "annotations": annotations, "categories": categories})
        paths.append(path)
    return paths[0], paths[1]


def tiny_config(**overrides):
    """Settings that train in about a second per epoch on 12 small images (one thread: tiny tensors gain nothing from
    two, and a second thread stalls badly when other processes share the cores)."""
    from pointglip_data.detector.config import ModelConfig, TrainConfig

    model = overrides.pop("model", ModelConfig(image_max_side=128))
    base = dict(model=model, epochs=2, batch_size=4, min_steps_per_epoch=1, warmup_iters=2, val_max_images=0, threads=1)
    base.update(overrides)
    return TrainConfig(**base)
