"""Two baselines that show what the detector's numbers mean; both run through `pointglip detect --backend ...`.

- `random-boxes`: boxes placed at random, sized like the training boxes when a training COCO file is given
  (`--size-prior`), with random scores; its AP is the floor any detector must clear.
- `depth-blob`: a non-learned detector of objects in the depth map: pixels lifted (with the camera intrinsic) to a
  height above the road, connected where their depths agree, boxed and scored by how solid each blob is. It knows
  no classes, so every blob is reported once for each prompted class: it measures how far geometry alone goes.
"""

from __future__ import annotations

import cv2
import numpy as np

from pointglip_data.detector.depthgeom import lift, read_depth
from pointglip_data.detector.records import CocoImage, Detections

RANDOM_BOXES_PER_CLASS = 20


class RandomBoxesBaseline:
    """Uniformly placed boxes per class and image; seeded per image, so results do not depend on batching."""

    name = "random-boxes"
    class_names = None

    def __init__(self, seed: int = 0, train_json: str | None = None) -> None:
        self.seed = seed
        self.relative_sizes = None  # (N, 2) training box (w / W, h / H)
        if train_json is not None:
            from pointglip_data.detector.data import load_coco

            coco = load_coco(train_json, check_files=False)
            sizes = [
                b.boxes_xywh[:, 2:] / np.array([im.width, im.height])
                for im in coco.images
                for b in [coco.boxes[im.id]]
                if len(b.boxes_xywh)
            ]
            if sizes:
                self.relative_sizes = np.concatenate(sizes)

    def known_names(self, names: list[str]) -> list[str]:
        return list(names)

    def predict(self, images: list[CocoImage], names: list[str]) -> list[Detections]:
        out = []
        n = RANDOM_BOXES_PER_CLASS * len(names)
        for image in images:
            rng = np.random.default_rng([self.seed, image.id])
            if self.relative_sizes is not None:
                wh = self.relative_sizes[rng.integers(len(self.relative_sizes), size=n)]
            else:
                wh = np.exp(rng.uniform(np.log(0.02), np.log(0.5), size=(n, 2)))
            wh = wh * np.array([image.width, image.height])
            xy = rng.uniform(0, 1, size=(n, 2)) * (np.array([image.width, image.height]) - wh).clip(min=0)
            boxes = np.concatenate((xy, xy + wh), axis=1)
            out.append(
                Detections(boxes, rng.uniform(0, 1, n), np.repeat(np.arange(len(names)), RANDOM_BOXES_PER_CLASS))
            )
        return out


class DepthBlobBaseline:
    """Blobs of above-ground surface in the depth map (see the module docstring); no learning, no classes."""

    name = "depth-blob"
    class_names = None

    def known_names(self, names: list[str]) -> list[str]:
        return list(names)

    def predict(self, images: list[CocoImage], names: list[str]) -> list[Detections]:
        out = []
        for image in images:
            depth, _metric = read_depth(image)
            k = np.asarray(image.intrinsic) if image.intrinsic is not None else None
            boxes, scores = depth_blobs(depth, k)
            c = len(names)
            out.append(
                Detections(np.repeat(boxes, c, axis=0), np.repeat(scores, c), np.tile(np.arange(c), len(scores)))
            )
        return out


def depth_blobs(
    depth: np.ndarray, intrinsic: np.ndarray | None = None, *, depth_step: float = 0.08
) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) depth (0 = none; any scale) and optional 3x3 intrinsic -> blob boxes (N, 4) xyxy, scores (N,).

    Pixels between 0.15 and 3 camera heights above the road (`depthgeom.lift`), cut wherever depth jumps by more
    than `depth_step` (relative) between neighbours, form blobs; blobs of implausible size (taller than 3 camera
    heights, wider than 12) are dropped, and each box is extended down to the road at the blob's depth. Score: how
    solid the blob is.
    """
    h, w = depth.shape
    lifted = lift(depth, intrinsic)
    if lifted is None:
        return np.zeros((0, 4)), np.zeros(0)
    z, cam_height, fy, cy = lifted.depth, lifted.cam_height, lifted.fy, lifted.cy
    mask = (z > 0) & (lifted.above > 0.15 * cam_height) & (lifted.above < 3.0 * cam_height)
    jump = np.zeros_like(mask)
    zc = np.maximum(z, 1e-6)
    jump[:, 1:] |= np.abs(np.diff(z, axis=1)) > depth_step * zc[:, 1:]
    jump[1:] |= np.abs(np.diff(z, axis=0)) > depth_step * zc[1:]
    mask = (mask & ~jump).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=4)
    if n <= 1:
        return np.zeros((0, 4)), np.zeros(0)
    x, y, bw, bh, area = (stats[1:, i].astype(np.float64) for i in range(5))
    # Mean depth per blob (labels 1..n-1) in one pass, to size blobs in camera heights.
    z_sum = np.bincount(labels.ravel(), weights=(z * (labels > 0)).ravel(), minlength=n)[1:]
    z_mean = z_sum / np.maximum(area, 1)
    size_h = bh * z_mean / fy / cam_height
    size_w = bw * z_mean / fy / cam_height
    min_pixels = max(6.0, 1e-4 * h * w)
    keep = (area >= min_pixels) & (bh >= 3) & (size_h < 3.0) & (size_w < 12.0) & (bw < 0.6 * w)
    # Blobs start 0.15 camera heights above the road; objects stand on it: extend each down to where the road
    # meets it at its depth (v = cy + fy * camera height / z).
    foot = np.minimum(cy + fy * cam_height / np.maximum(z_mean, 1e-6), h)
    bottom = np.maximum(y + bh, foot)
    boxes = np.stack((x, y, x + bw, bottom), axis=1)[keep]
    solidity = (area / np.maximum(bw * (bottom - y), 1.0))[keep]
    return boxes, solidity.clip(1e-3, 1.0)
