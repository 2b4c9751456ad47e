"""Geometry of one depth map: lidar row gaps closed, pixels lifted to a height above the road, surface normals.

Used by the depth-blob baseline and by the detector's optional `hha` input encoding (after Gupta et al. 2014's
HHA: disparity, height above ground, angle with gravity; see `hha_image` for what is kept).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pointglip_data.detector.records import CocoImage, read_image_rgb
from pointglip_data.errors import UsageError
from pointglip_data.io.images import read_image

ROAD_ROWS = 0.2  # the lowest fifth of the image is taken to show the road
MAX_GAP = 0.06  # row gaps up to this share of the image height are closed (lidar rings on the near road)


def read_depth(image: CocoImage) -> tuple[np.ndarray, bool]:
    """(H, W) float64 depth at the image's size (0 = no return) and whether it is metric: metres from the 16-bit
    depth file where the COCO image names one (`depth_file`, metres x 256), else the reciprocal of the 8-bit
    inverse-depth rendering's grey level (depth up to a scale, which heights relative to the camera's do not need)."""
    if image.depth_path is not None and image.depth_path.is_file():
        raw = read_image(image.depth_path, cv2.IMREAD_UNCHANGED)  # None (reported below) without OpenCV's warning
        if raw is not None and raw.ndim == 2:
            depth = raw.astype(np.float64) / 256.0
            if depth.shape != (image.height, image.width):
                depth = cv2.resize(depth, (image.width, image.height), interpolation=cv2.INTER_NEAREST)
            return depth, True
    grey = read_image_rgb(image.path).astype(np.float64).mean(axis=2)
    return np.where(grey > 0, 255.0 / np.maximum(grey, 1.0), 0.0), False


def fill_row_gaps(depth: np.ndarray, max_gap: int, max_step: float = 0.15) -> np.ndarray:
    """Close the empty rows between lidar rings, per column: a run of at most `max_gap` empty pixels whose two ends
    lie within `max_step` (relative) of each other in depth is filled by linear interpolation; others stay empty."""
    h, w = depth.shape
    rows = np.arange(h)[:, None].repeat(w, axis=1)
    valid = depth > 0
    prev_row = np.maximum.accumulate(np.where(valid, rows, -1), axis=0)
    next_row = np.flip(np.minimum.accumulate(np.flip(np.where(valid, rows, h), axis=0), axis=0), axis=0)
    inside = ~valid & (prev_row >= 0) & (next_row < h) & (next_row - prev_row - 1 <= max_gap)
    cols = np.arange(w)[None, :].repeat(h, axis=0)
    z0 = depth[prev_row.clip(0, h - 1), cols]
    z1 = depth[next_row.clip(0, h - 1), cols]
    close = np.abs(z1 - z0) <= max_step * np.minimum(z0, z1)
    t = (rows - prev_row) / np.maximum(next_row - prev_row, 1)
    out = depth.copy()
    fill = inside & close
    out[fill] = (z0 + t * (z1 - z0))[fill]
    return out


@dataclass(frozen=True)
class Lifted:
    """A depth map lifted into the camera frame: `depth` (H, W) gap-filled (0 = none), `above` (H, W) height above
    the road (same unit as depth; 0 where no depth), `cam_height` the camera's height over the road, `fy`, `cy`."""

    depth: np.ndarray
    above: np.ndarray
    cam_height: float
    fy: float
    cy: float


def lift(depth: np.ndarray, intrinsic: np.ndarray | None) -> Lifted | None:
    """Heights above the road: y_cam = (v - cy) z / fy; the camera height is the median y_cam over the road rows.

    Returns None when too few road pixels have depth to place the road. Without an intrinsic, fy = image width
    and cy = the middle row are assumed.
    """
    h, w = depth.shape
    fy, cy = (float(intrinsic[1, 1]), float(intrinsic[1, 2])) if intrinsic is not None else (float(w), h / 2.0)
    z = fill_row_gaps(depth, max_gap=max(2, round(MAX_GAP * h)))
    valid = z > 0
    y_cam = (np.arange(h)[:, None] - cy) / fy * z
    start = int(round((1 - ROAD_ROWS) * h))
    road = valid[start:] & (y_cam[start:] > 0)
    if road.sum() < 20:
        return None
    cam_height = float(np.median(y_cam[start:][road]))
    return Lifted(z, np.where(valid, cam_height - y_cam, 0.0), cam_height, fy, cy)


def check_hha_inputs(image: CocoImage) -> None:
    """Raise UsageError unless the image has what the hha encoding reads: a depth file on disk and an intrinsic."""
    if image.depth_path is None or image.intrinsic is None:
        raise UsageError(
            f"image {image.id} ({image.path.name}): the hha input needs 'depth_file' and "
            "'cam_intrinsic' in the COCO image record (convert writes both)"
        )
    if not image.depth_path.is_file():
        raise UsageError(f"image {image.id}: depth file {image.depth_path} not found (the hha input reads it)")


def hha_image(image: CocoImage) -> np.ndarray:
    """(H, W, 3) uint8: the 8-bit rendering as written, the height above the road (0 to 3 camera heights), and
    the gap-closed inverse depth (2 to 80 m, as convert's default rendering); black where there is no depth.

    A normal-angle channel (HHA's third) was tried and dropped: splatted lidar rings are a few pixels tall with
    constant depth, so local normals on the road read as vertical.
    """
    check_hha_inputs(image)
    depth, _ = read_depth(image)
    grey = read_image_rgb(image.path)[:, :, 0]
    lifted = lift(depth, np.asarray(image.intrinsic))
    if lifted is None:
        return np.stack([grey, np.zeros_like(grey), np.zeros_like(grey)], axis=2)
    z = lifted.depth
    valid = z > 0
    height = np.clip(lifted.above / (3.0 * lifted.cam_height), 0.0, 1.0)
    inv = np.clip((1.0 / np.maximum(z, 1e-6) - 1 / 80.0) / (1 / 2.0 - 1 / 80.0), 0.0, 1.0)
    out = np.stack([grey, np.round(255 * height), np.round(255 * inv)], axis=2)
    return np.where(valid[..., None], out, 0).astype(np.uint8)
