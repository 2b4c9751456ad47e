"""Cross-camera merge, the per-sample cap, and attribute names: per-sample operations on a few hundred boxes."""

from __future__ import annotations

import numpy as np

MOVING_SPEED = 1.0  # m/s: above it a vehicle is "moving", a cycle "with_rider", a pedestrian "moving"
VEHICLES = frozenset({"car", "truck", "bus", "trailer", "construction_vehicle"})
CYCLES = frozenset({"bicycle", "motorcycle"})


def merge_across_cameras(
    center_xy: np.ndarray,
    length: np.ndarray,
    names: list[str],
    camera: np.ndarray,
    score: np.ndarray,
    min_distance: float,
) -> np.ndarray:
    """Keep mask (B,): greedy by score, a box is dropped when a better-scored box of the same class from another
    camera has its bird's-eye centre within max(min_distance, half the shorter of the two lengths)."""
    b = len(score)
    keep = np.ones(b, dtype=bool)
    if b < 2:
        return keep
    cls = np.unique(np.asarray(names, dtype=object), return_inverse=True)[1].reshape(-1)
    d = np.hypot(*(center_xy[:, None, :] - center_xy[None, :, :]).transpose(2, 0, 1))
    reach = np.maximum(min_distance, 0.5 * np.minimum(length[:, None], length[None, :]))
    close = (d < reach) & (cls[:, None] == cls[None, :]) & (camera[:, None] != camera[None, :])
    for i in np.argsort(-score, kind="stable"):  # one step per box, like torchvision's nms
        if keep[i]:
            sup = close[i].copy()
            sup[i] = False
            keep &= ~(sup & (score <= score[i]))
            keep[i] = True
    return keep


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
