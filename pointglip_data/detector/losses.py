"""Training losses: token-level sigmoid focal loss, GIoU loss weighted by centerness, centerness BCE (GLIP / ATSS).

`detection_loss` assigns locations to boxes with ATSS per image and averages each loss over the batch's positives.
"""

from __future__ import annotations

from dataclasses import dataclass

from pointglip_data.detector.assign import atss_assign
from pointglip_data.detector.boxes import generalized_iou_aligned
from pointglip_data.detector.model import DenseOutput
from pointglip_data.errors import require

torch = require("torch", "detector")
F = torch.nn.functional

GIOU_WEIGHT = 2.0  # ATSS / GLIP weight the box loss twice


@dataclass(frozen=True)
class Targets:
    """One image's boxes in input pixels: `boxes_xyxy` (G, 4), `labels` (G,) class index into the caption's names,
    `crowd_xyxy` (K, 4) ignore regions."""

    boxes_xyxy: torch.Tensor
    labels: torch.Tensor
    crowd_xyxy: torch.Tensor


def sigmoid_focal_loss(logits: torch.Tensor, targets: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0):
    """Element-wise focal loss (Lin et al. 2017) on logits and 0/1 targets of the same shape."""
    p = logits.sigmoid()
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    p_t = p * targets + (1 - p) * (1 - targets)
    alpha_t = alpha * targets + (1 - alpha) * (1 - targets)
    return alpha_t * ce * (1 - p_t) ** gamma


def centerness_target(points_xy: torch.Tensor, boxes_xyxy: torch.Tensor) -> torch.Tensor:
    """(P, 2) points and their (P, 4) boxes -> (P,) FCOS centerness sqrt(min(l,r)/max(l,r) * min(t,b)/max(t,b))."""
    l = points_xy[:, 0] - boxes_xyxy[:, 0]
    t = points_xy[:, 1] - boxes_xyxy[:, 1]
    r = boxes_xyxy[:, 2] - points_xy[:, 0]
    b = boxes_xyxy[:, 3] - points_xy[:, 1]
    lr = torch.stack((l, r), 1).clamp(min=0)
    tb = torch.stack((t, b), 1).clamp(min=0)
    ratio = (lr.min(1).values / lr.max(1).values.clamp(min=1e-6)) * (
        tb.min(1).values / tb.max(1).values.clamp(min=1e-6)
    )
    return ratio.clamp(min=1e-4).sqrt()  # points outside the box (lonely fallbacks) still get a small target


def detection_loss(
    out: DenseOutput,
    targets: list[Targets],
    positive_map: torch.Tensor,
    text_mask: torch.Tensor,
    *,
    anchor_scale: float,
    topk: int,
) -> dict[str, torch.Tensor]:
    """Losses for a batch: {"cls", "box", "ctr", "total"}; `positive_map` (C, T) maps class index to tokens."""
    cls_targets = torch.zeros_like(out.logits)
    cls_weight = torch.ones(out.logits.shape[:2], device=out.logits.device)
    pos_img, pos_loc, pos_boxes = [], [], []
    for b, tgt in enumerate(targets):
        a = atss_assign(
            out.points,
            out.strides,
            list(out.level_sizes),
            tgt.boxes_xyxy,
            tgt.crowd_xyxy,
            anchor_scale=anchor_scale,
            topk=topk,
        )
        cls_weight[b, a.ignore] = 0.0
        loc = (a.matched >= 0).nonzero()[:, 0]
        if loc.numel():
            gt = a.matched[loc]
            cls_targets[b, loc] = positive_map[tgt.labels[gt]]
            pos_img.append(torch.full_like(loc, b))
            pos_loc.append(loc)
            pos_boxes.append(tgt.boxes_xyxy[gt])
    token_weight = cls_weight[..., None] * text_mask[None, None, :].float()
    focal = (sigmoid_focal_loss(out.logits, cls_targets) * token_weight).sum()
    if not pos_loc:
        zero = out.ltrb.sum() * 0.0 + out.centerness.sum() * 0.0
        return {"cls": focal, "box": zero, "ctr": zero, "total": focal + zero}
    bi, li, gt_boxes = torch.cat(pos_img), torch.cat(pos_loc), torch.cat(pos_boxes)
    n_pos = float(li.numel())
    points = out.points[li]
    ltrb = out.ltrb[bi, li]
    pred = torch.cat((points - ltrb[:, :2], points + ltrb[:, 2:]), dim=1)
    ctr_t = centerness_target(points, gt_boxes)
    giou = generalized_iou_aligned(pred, gt_boxes)
    box = ((1.0 - giou) * ctr_t).sum() / ctr_t.sum().clamp(min=1e-6)
    ctr = F.binary_cross_entropy_with_logits(out.centerness[bi, li], ctr_t, reduction="sum") / n_pos
    cls = focal / n_pos
    return {"cls": cls, "box": box, "ctr": ctr, "total": cls + GIOU_WEIGHT * box + ctr}
