"""ATSS label assignment (Zhang et al. 2020, used by GLIP): which head locations are positives for which box.

Per ground-truth box: on each pyramid level take the `topk` locations nearest its centre; their anchors' IoUs with
the box give an adaptive threshold (mean + std); candidates above it whose centre lies inside the box are
positives. A location claimed by several boxes goes to the one it overlaps most. A box left with no positive (tiny
boxes between locations) gets its best-overlapping candidate, so every annotated object is learned from.
"""

from __future__ import annotations

from dataclasses import dataclass

from pointglip_data.detector.boxes import box_iou
from pointglip_data.errors import require

torch = require("torch", "detector")


@dataclass(frozen=True)
class Assignment:
    """For every location a: `matched` (A,) index of its ground-truth box or -1 (background); `ignore` (A,) bool
    marks locations inside crowd regions, which take no classification loss."""

    matched: torch.Tensor
    ignore: torch.Tensor


def anchors_from_points(points_xy: torch.Tensor, strides: torch.Tensor, anchor_scale: float) -> torch.Tensor:
    """(A, 2) location centres and (A,) strides -> (A, 4) square xyxy anchors of side anchor_scale * stride."""
    half = (0.5 * anchor_scale * strides)[:, None]
    return torch.cat((points_xy - half, points_xy + half), dim=1)


def points_inside(points_xy: torch.Tensor, boxes_xyxy: torch.Tensor, margin: float = 0.01) -> torch.Tensor:
    """(A, 2) points, (G, 4) boxes -> (A, G) bool: the point lies inside the box by at least `margin` pixels."""
    x, y = points_xy[:, 0:1], points_xy[:, 1:2]
    d = torch.stack(
        (
            x - boxes_xyxy[None, :, 0],
            y - boxes_xyxy[None, :, 1],
            boxes_xyxy[None, :, 2] - x,
            boxes_xyxy[None, :, 3] - y,
        ),
        dim=-1,
    )
    return d.min(dim=-1).values > margin


def atss_assign(
    points_xy: torch.Tensor,
    strides: torch.Tensor,
    level_sizes: list[int],
    gt_xyxy: torch.Tensor,
    crowd_xyxy: torch.Tensor,
    *,
    anchor_scale: float = 4.0,
    topk: int = 9,
) -> Assignment:
    """Assign (A,) locations to (G, 4) boxes of one image; `crowd_xyxy` (K, 4) regions are ignored, not learned."""
    n_loc = points_xy.shape[0]
    device = points_xy.device
    matched = torch.full((n_loc,), -1, dtype=torch.long, device=device)
    ignore = (
        points_inside(points_xy, crowd_xyxy, 0.0).any(dim=1)
        if crowd_xyxy.numel()
        else torch.zeros(n_loc, dtype=torch.bool, device=device)
    )
    n_gt = gt_xyxy.shape[0]
    if n_gt == 0:
        return Assignment(matched, ignore)
    anchors = anchors_from_points(points_xy, strides, anchor_scale)
    ious = box_iou(anchors, gt_xyxy)  # (A, G)
    gt_centres = 0.5 * (gt_xyxy[:, :2] + gt_xyxy[:, 2:])
    dist = torch.cdist(points_xy, gt_centres)  # (A, G)
    candidates, start = [], 0
    for size in level_sizes:
        k = min(topk, size)
        candidates.append(dist[start : start + size].topk(k, dim=0, largest=False).indices + start)
        start += size
    cand = torch.cat(candidates, dim=0)  # (K, G) location indices
    cand_iou = ious.gather(0, cand)
    threshold = cand_iou.mean(0) + cand_iou.std(0)
    inside = points_inside(points_xy, gt_xyxy)  # (A, G)
    is_pos = (cand_iou >= threshold[None]) & inside.gather(0, cand)
    # Boxes with no positive keep their best candidate, so no annotated object goes unlearned.
    lonely = ~is_pos.any(0)
    if lonely.any():
        best = cand_iou.argmax(0)
        is_pos[best[lonely], lonely.nonzero()[:, 0]] = True
    gt_index = torch.arange(n_gt, device=device).expand_as(cand)
    claim = torch.full((n_loc, n_gt), -1.0, device=device)
    claim[cand[is_pos], gt_index[is_pos]] = cand_iou[is_pos]
    best_iou, best_gt = claim.max(dim=1)
    positive = best_iou >= 0
    matched[positive] = best_gt[positive]
    return Assignment(matched, ignore & ~positive)
