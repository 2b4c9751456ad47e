"""COCO detection data for the detector: loading and checking a COCO file, images at reduced resolution, augmentation.

Images are decoded once, resized so their long side is `image_max_side` and kept in memory as uint8 (few-shot
splits and validation subsets are small). Training samples get a horizontal flip and a scale jitter with a random
crop or placement on a fixed canvas; all randomness comes from the numpy Generator passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from pointglip_data.coco import CocoDataset, load_dataset
from pointglip_data.coco.fields import FieldProblem, pluck, string_column
from pointglip_data.convert.render import check_sparse_sources, source_exists, with_image_sources
from pointglip_data.detector.depthgeom import hha_image
from pointglip_data.detector.prompt import normalize_name
from pointglip_data.detector.records import CocoImage, read_image_rgb  # re-exported: the leaf module holds them
from pointglip_data.errors import CocoFormatError, UsageError

MIN_BOX_SIDE = 2.0  # input pixels; smaller remnants of cropped boxes are dropped
MIN_KEPT_FRACTION = 0.3  # a box cut by a crop is kept while at least this share of it stays inside


@dataclass(frozen=True)
class ImageBoxes:
    """The annotations of one image: `boxes_xywh` (G, 4) float64 COCO pixels, `category_ids` (G,) int64,
    `crowd` (G,) bool."""

    boxes_xywh: np.ndarray
    category_ids: np.ndarray
    crowd: np.ndarray


@dataclass(frozen=True)
class CocoSet:
    """A COCO file read and checked by the shared COCO layer: images (in file order), categories {id: name} (file
    order), boxes per image id (file order)."""

    source: Path
    images: tuple[CocoImage, ...]
    categories: dict[int, str]
    boxes: dict[int, ImageBoxes]
    raw: dict

    def category_id_by_name(self) -> dict[str, int]:
        return {normalize_name(n): cid for cid, n in self.categories.items()}


def load_coco(
    path: str | Path, images_root: str | Path | None = None, *, image_field: str = "file_name", check_files: bool = True
) -> CocoSet:
    """Read a COCO file through the shared COCO layer; image paths resolve against `images_root` (default: the
    file's folder). Every image also needs `image_field` (a file name), `width` and `height`.

    Raises CocoFormatError naming the entry and field of a malformed file, and UsageError when images are missing.
    """
    path = Path(path)
    data = load_dataset(path, keep_records=True)
    raw = data.raw
    root = Path(images_root) if images_root is not None else path.parent
    records = with_image_sources(raw["images"], image_field)  # convert's --renderings none / --format sparse
    try:
        names = string_column(pluck(records, image_field), image_field)
        for f in ("width", "height"):
            pluck(records, f)  # present (their values were checked by load_dataset)
    except FieldProblem as problem:
        raise CocoFormatError(f"{path}: images{problem}") from None
    images = tuple(
        CocoImage(
            int(img["id"]),
            root / name,
            int(img["width"]),
            int(img["height"]),
            root / img["depth_file"] if isinstance(img.get("depth_file"), str) else None,
            _intrinsic(img.get("cam_intrinsic")),
        )
        for img, name in zip(records, names)
    )
    cats = raw["categories"]
    categories = {int(c["id"]): c["name"] for c in cats}
    boxes = _boxes_by_image(data)
    if check_files:
        missing = [im for im in images if not source_exists(im.path)]
        if missing:
            raise UsageError(
                f"{path}: {len(missing)} of {len(images)} images are missing on disk, first: image {missing[0].id} "
                f"at {missing[0].path} (check --images, the folder '{image_field}' is relative to)"
            )
        check_sparse_sources([im.path for im in images])  # a broken sparse file is named before the run starts
    return CocoSet(path, images, categories, boxes, raw)


def _boxes_by_image(data: CocoDataset) -> dict[int, ImageBoxes]:
    """{image id: its annotations in file order}, grouped with one stable sort."""
    order = np.argsort(data.ann_image_index, kind="stable")
    starts = np.searchsorted(data.ann_image_index[order], np.arange(data.num_images + 1))
    cat_ids = data.category_ids[data.ann_category_index]
    out = {}
    for k, image_id in enumerate(data.image_ids.tolist()):
        rows = order[starts[k] : starts[k + 1]]
        out[image_id] = ImageBoxes(data.boxes_xywh[rows], cat_ids[rows], data.iscrowd[rows])
    return out


def _intrinsic(value) -> tuple[tuple[float, ...], ...] | None:
    try:
        k = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if k.shape != (3, 3) or not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
        return None
    return tuple(tuple(row) for row in k.tolist())


def canvas_size(width: int, height: int, max_side: int) -> tuple[float, int, int]:
    """Scale that brings the long side to `max_side`, and the canvas (W, H) rounded up to multiples of 32."""
    scale = max_side / max(width, height)
    return scale, _ceil32(width * scale), _ceil32(height * scale)


def _ceil32(x: float) -> int:
    return int(math.ceil(round(x) / 32.0) * 32)


class ImageCache:
    """Decoded images resized to the model's scale: `get(image) -> ((h, w, 3) uint8, scale)`; kept in memory unless
    `keep` is False (one pass over a large set). `encoding`: "rendering" (the 8-bit image file) or "hha" (see
    `depthgeom.hha_image`)."""

    def __init__(self, max_side: int, *, keep: bool = True, encoding: str = "rendering") -> None:
        self.max_side = max_side
        self.keep = keep
        self.encoding = encoding
        self._store: dict[Path, tuple[np.ndarray, float]] = {}

    def get(self, image: CocoImage) -> tuple[np.ndarray, float]:
        hit = self._store.get(image.path)
        if hit is None:
            if self.encoding == "hha":
                rgb = hha_image(image)
            else:
                rgb = read_image_rgb(image.path)
            h, w = rgb.shape[:2]
            scale = self.max_side / max(w, h)
            size = (max(1, round(w * scale)), max(1, round(h * scale)))
            hit = (cv2.resize(rgb, size, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR), scale)
            if self.keep:
                self._store[image.path] = hit
        return hit


@dataclass(frozen=True)
class Sample:
    """A model input: `image` (H, W, 3) uint8 on the canvas, `boxes_xyxy` (G, 4) float32 input pixels, `labels` (G,)
    class indices, `crowd_xyxy` (K, 4), and the transform back to the original image: x_orig = (x - offset) / scale."""

    image: np.ndarray
    boxes_xyxy: np.ndarray
    labels: np.ndarray
    crowd_xyxy: np.ndarray
    scale: float
    offset_xy: tuple[float, float]
    image_id: int


def make_sample(
    image: CocoImage,
    cache: ImageCache,
    boxes: ImageBoxes,
    label_of_category: dict[int, int],
    canvas_wh: tuple[int, int],
    rng: np.random.Generator | None = None,
    *,
    hflip: bool = True,
    scale_jitter: tuple[float, float] = (1.0, 1.0),
) -> Sample:
    """Place one image on a `canvas_wh` canvas; with `rng`, flip and jitter its scale (crop or random placement)."""
    base, scale = cache.get(image)
    cats = np.fromiter(label_of_category, dtype=np.int64, count=len(label_of_category))
    keep = np.isin(boxes.category_ids, cats)
    xyxy = boxes.boxes_xywh.copy()
    xyxy[:, 2:] += xyxy[:, :2]
    xyxy *= scale
    pixels = base
    cw, ch = canvas_wh
    offset = np.zeros(2)
    jitter = 1.0
    if rng is not None:
        lo, hi = scale_jitter
        jitter = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
        if hflip and rng.random() < 0.5:
            pixels = pixels[:, ::-1]
            xyxy = np.stack((base.shape[1] - xyxy[:, 2], xyxy[:, 1], base.shape[1] - xyxy[:, 0], xyxy[:, 3]), axis=1)
        if jitter != 1.0:
            size = (max(1, round(pixels.shape[1] * jitter)), max(1, round(pixels.shape[0] * jitter)))
            pixels = cv2.resize(np.ascontiguousarray(pixels), size, interpolation=cv2.INTER_LINEAR)
            xyxy = xyxy * jitter
        slack = np.array([cw - pixels.shape[1], ch - pixels.shape[0]], dtype=np.float64)
        offset = np.round(rng.uniform(np.minimum(slack, 0), np.maximum(slack, 0)))
    canvas = np.zeros((ch, cw, 3), dtype=np.uint8)
    ox, oy = int(offset[0]), int(offset[1])
    # Paste the overlap of the (shifted) image and the canvas.
    sx0, sy0 = max(0, -ox), max(0, -oy)
    dx0, dy0 = max(0, ox), max(0, oy)
    w = min(pixels.shape[1] - sx0, cw - dx0)
    h = min(pixels.shape[0] - sy0, ch - dy0)
    if w > 0 and h > 0:
        canvas[dy0 : dy0 + h, dx0 : dx0 + w] = pixels[sy0 : sy0 + h, sx0 : sx0 + w]
    xyxy = xyxy + np.array([ox, oy, ox, oy], dtype=np.float64)
    clipped = np.clip(xyxy, 0, [cw, ch, cw, ch])
    area = np.prod(np.clip(xyxy[:, 2:] - xyxy[:, :2], 0, None), axis=1)
    kept_area = np.prod(np.clip(clipped[:, 2:] - clipped[:, :2], 0, None), axis=1)
    sides = clipped[:, 2:] - clipped[:, :2]
    visible = (sides.min(axis=1) >= MIN_BOX_SIDE) & (kept_area >= MIN_KEPT_FRACTION * np.maximum(area, 1e-9))
    crowd = boxes.crowd
    real = keep & ~crowd & visible
    order = np.argsort(cats)
    class_of = np.fromiter(label_of_category.values(), dtype=np.int64, count=len(cats))[order]
    labels = class_of[np.searchsorted(cats[order], boxes.category_ids[real])]
    return Sample(
        canvas,
        clipped[real].astype(np.float32),
        labels,
        clipped[keep & crowd].astype(np.float32),
        scale * jitter,
        (float(ox), float(oy)),
        image.id,
    )
