"""Cross-camera merge, the per-sample cap, and attribute names: per-sample operations on a few hundred boxes."""

from __future__ import annotations

import numpy as np

MOVING_SPEED = 1.0  # m/s: above it a vehicle is "moving", a cycle "with_rider", a pedestrian "moving"
VEHICLES = frozenset({"car", "truck", "bus", "trailer", "construction_vehicle"})
CYCLES = frozenset({"bicycle", "motorcycle"})


def merge_across_cameras(
    center_xy: np.ndarray,
    size_wlh: np.ndarray,
    yaw: np.ndarray,
    names: list[str],
    camera: np.ndarray,
    score: np.ndarray,
    min_distance: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Keep mask (B,) and owner (B,) (the box that absorbed each dropped box; itself for a kept one): greedy by score, a box is dropped when a better-scored box of the same class from another
    camera is the same object: their bird's-eye footprints overlap or their centres are within `min_distance`
    (two cameras that each see part of an object lift it to overlapping boxes)."""
    b = len(score)
    keep = np.ones(b, dtype=bool)
    owner = np.arange(b)
    if b < 2:
        return keep, owner
    cls = np.unique(np.asarray(names, dtype=object), return_inverse=True)[1].reshape(-1)
    near = np.hypot(*(center_xy[None, :, :] - center_xy[:, None, :]).transpose(2, 0, 1)) < min_distance
    overlap = footprints_overlap(center_xy, size_wlh[:, 1], size_wlh[:, 0], yaw)
    same = (near | overlap) & (cls[:, None] == cls[None, :]) & (camera[:, None] != camera[None, :])
    for i in np.argsort(-score, kind="stable"):  # one step per box, like torchvision's nms
        if keep[i]:
            sup = same[i] & keep & (score <= score[i])
            sup[i] = False
            owner[sup] = i
            keep &= ~sup
    return keep, owner


def cap_per_sample(score: np.ndarray, max_boxes: int) -> np.ndarray:
    """Keep mask (B,) of the max_boxes best-scored boxes (ties: the earlier box)."""
    keep = np.zeros(len(score), dtype=bool)
    keep[np.argsort(-score, kind="stable")[:max_boxes]] = True
    return keep


def attribute_names(names: list[str], velocity_xy: np.ndarray) -> list[str]:
    """The nuScenes attribute of each box from its class and speed; "" for cones, barriers and other classes."""
    moving = np.hypot(velocity_xy[:, 0], velocity_xy[:, 1]) > MOVING_SPEED
    out = []
    for name, m in zip(names, moving):
        if name in VEHICLES:
            out.append("vehicle.moving" if m else "vehicle.parked")
        elif name == "pedestrian":
            out.append("pedestrian.moving" if m else "pedestrian.standing")
        elif name in CYCLES:
            out.append("cycle.with_rider" if m else "cycle.without_rider")
        else:
            out.append("")
    return out


def footprints_overlap(center_xy: np.ndarray, length: np.ndarray, width: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(B, B) bool: do the oriented bird's-eye rectangles intersect (separating-axis test on their 4 edge axes).

    Only pairs whose bounding circles meet are tested."""
    b = len(yaw)
    out = np.eye(b, dtype=bool)
    radius = 0.5 * np.hypot(length, width)
    gap = np.hypot(*(center_xy[:, None, :] - center_xy[None, :, :]).transpose(2, 0, 1))
    i, j = np.nonzero(np.triu(gap <= radius[:, None] + radius[None, :], 1))
    if len(i) == 0:
        return out
    c, s = np.cos(yaw), np.sin(yaw)
    axes = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], axis=1)  # (B, 2 axes, 2)
    half = 0.5 * np.stack([length, width], -1)
    signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64)
    corners = center_xy[:, None, :] + np.einsum("kc,bc,bcd->bkd", signs, half, axes)  # (B, 4, 2)
    sep = np.zeros(len(i), dtype=bool)
    for ax in (axes[i], axes[j]):  # (n, 2, 2): the axes of one box of each pair
        pi = np.einsum("nkd,nad->nak", corners[i], ax)  # (n, 2, 4)
        pj = np.einsum("nkd,nad->nak", corners[j], ax)
        sep |= ((pi.max(-1) < pj.min(-1)) | (pj.max(-1) < pi.min(-1))).any(-1)
    out[i[~sep], j[~sep]] = True
    out[j[~sep], i[~sep]] = True
    return out
