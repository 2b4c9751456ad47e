"""Two baselines that show what the detector's numbers mean; both run through `pointglip detect --backend ...`.

- `random-boxes`: boxes placed at random, sized like the training boxes when a training COCO file is given
  (`--size-prior`), with random scores; its AP is the floor any detector must clear.
- `depth-blob`: a non-learned detector of objects in the depth map. Returns rise against the ground plane (whose
  inverse depth grows steadily down the image) as vertical surfaces (inverse depth nearly constant down a column);
  connected vertical-surface pixels that share a depth form a blob, boxed and scored by how solid it is. It knows
  no classes, so every blob is reported once for each prompted class: it measures how far geometry alone goes.
"""

from __future__ import annotations

import cv2
import numpy as np

from pointglip_data.detector.data import CocoImage, read_image_rgb
from pointglip_data.detector.infer import Detections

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
            sizes = [b.boxes_xywh[:, 2:] / np.array([im.width, im.height])
                     for im in coco.images for b in [coco.boxes[im.id]] if len(b.boxes_xywh)]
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
            out.append(Detections(boxes, rng.uniform(0, 1, n), np.repeat(np.arange(len(names)), RANDOM_BOXES_PER_CLASS)))
        return out


class DepthBlobBaseline:
    """Blobs of vertical surface in the depth map (see the module docstring); no learning, no classes."""

    name = "depth-blob"
    class_names = None
    min_pixels = 12
    depth_step = 0.08  # relative inverse-depth change that separates two surfaces

    def known_names(self, names: list[str]) -> list[str]:
        return list(names)

    def predict(self, images: list[CocoImage], names: list[str]) -> list[Detections]:
        out = []
        for image in images:
            inv = inverse_depth(image)
            boxes, scores = depth_blobs(inv, self.min_pixels, self.depth_step)
            c = len(names)
            out.append(Detections(np.repeat(boxes, c, axis=0), np.repeat(scores, c),
                                  np.tile(np.arange(c), len(scores))))
        return out


def inverse_depth(image: CocoImage) -> np.ndarray:
    """(H, W) float64 inverse depth (any scale; 0 = no return) at the image's size, from its 16-bit depth file
    when the COCO image has one (`depth_file`, metres x 256), else from the 8-bit rendering's grey level."""
    if image.depth_path is not None and image.depth_path.is_file():
        raw = cv2.imread(str(image.depth_path), cv2.IMREAD_UNCHANGED)
        if raw is not None and raw.ndim == 2:
            depth = raw.astype(np.float64) / 256.0
            if depth.shape != (image.height, image.width):
                depth = cv2.resize(depth, (image.width, image.height), interpolation=cv2.INTER_NEAREST)
            return np.where(depth > 0, 1.0 / np.maximum(depth, 1e-3), 0.0)
    grey = read_image_rgb(image.path).astype(np.float64).mean(axis=2)
    return grey / 255.0


def depth_blobs(inv: np.ndarray, min_pixels: int = 12, depth_step: float = 0.08) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) inverse depth -> blob boxes (N, 4) xyxy pixels and scores (N,) in (0, 1]."""
    h, w = inv.shape
    # Lidar rows leave gaps: close them with the nearest surface (max of inverse depth) over a few rows.
    filled = cv2.dilate(inv.astype(np.float32), np.ones((5, 1), np.uint8))
    valid = filled > 0
    dv = np.zeros_like(filled)
    dv[1:-1] = (filled[2:] - filled[:-2]) / 2.0
    both = valid & np.roll(valid, 1, 0) & np.roll(valid, -1, 0)
    # The ground's inverse-depth slope down the image, measured on the lower third where the ground dominates.
    lower = both[2 * h // 3 :] & (dv[2 * h // 3 :] > 0)
    ground_slope = float(np.median(dv[2 * h // 3 :][lower])) if lower.any() else 0.0
    if ground_slope <= 0:
        return np.zeros((0, 4)), np.zeros(0)
    vertical = both & (np.abs(dv) < 0.35 * ground_slope)
    # Cut between surfaces at different depths (relative jump of inverse depth, left-right or up-down).
    jump = np.zeros_like(vertical)
    rel_x = np.abs(np.diff(filled, axis=1)) / np.maximum(filled[:, 1:], 1e-6)
    rel_y = np.abs(np.diff(filled, axis=0)) / np.maximum(filled[1:], 1e-6)
    jump[:, 1:] |= rel_x > depth_step
    jump[1:] |= rel_y > depth_step
    mask = (vertical & ~jump).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((2, 2), np.uint8))
    n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=4)
    x, y, bw, bh, area = (stats[1:, i].astype(np.float64) for i in range(5))
    keep = (area >= min_pixels) & (bh >= 4) & (bw >= 2) & (bw < 0.6 * w) & (bh < 0.8 * h)
    boxes = np.stack((x, y, x + bw, y + bh), axis=1)[keep]
    solidity = (area / np.maximum(bw * bh, 1.0))[keep]
    return boxes, solidity.clip(1e-3, 1.0)

