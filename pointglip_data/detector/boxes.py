"""Box operations in torch over whole tensors (no torchvision): conversions, IoU, GIoU, NMS.

Boxes are `(N, 4)` float tensors in pixels of the image they refer to; `xyxy` is (x_min, y_min, x_max, y_max),
`xywh` is COCO's (x_min, y_min, width, height), `cxcywh` is (centre x, centre y, width, height).
"""

from __future__ import annotations

from pointglip_data.errors import require

torch = require("torch", "detector")


def xywh_to_xyxy(boxes_xywh: torch.Tensor) -> torch.Tensor:
    """(N, 4) COCO boxes -> (N, 4) corner boxes."""
    x, y, w, h = boxes_xywh.unbind(-1)
    return torch.stack((x, y, x + w, y + h), dim=-1)


def xyxy_to_xywh(boxes_xyxy: torch.Tensor) -> torch.Tensor:
    """(N, 4) corner boxes -> (N, 4) COCO boxes."""
    x0, y0, x1, y1 = boxes_xyxy.unbind(-1)
    return torch.stack((x0, y0, x1 - x0, y1 - y0), dim=-1)


def cxcywh_to_xyxy(boxes_cxcywh: torch.Tensor) -> torch.Tensor:
    """(N, 4) centre-size boxes -> (N, 4) corner boxes."""
    cx, cy, w, h = boxes_cxcywh.unbind(-1)
    return torch.stack((cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h), dim=-1)


def box_area(boxes_xyxy: torch.Tensor) -> torch.Tensor:
    """(N, 4) -> (N,) areas; inverted boxes count as zero."""
    return (boxes_xyxy[..., 2] - boxes_xyxy[..., 0]).clamp(min=0) * (boxes_xyxy[..., 3] - boxes_xyxy[..., 1]).clamp(
        min=0
    )


def clip_boxes(boxes_xyxy: torch.Tensor, width: float, height: float) -> torch.Tensor:
    """Clip (N, 4) corner boxes to the image [0, width] x [0, height]."""
    x0, y0, x1, y1 = boxes_xyxy.unbind(-1)
    return torch.stack((x0.clamp(0, width), y0.clamp(0, height), x1.clamp(0, width), y1.clamp(0, height)), dim=-1)


def box_iou(boxes_a_xyxy: torch.Tensor, boxes_b_xyxy: torch.Tensor, eps: float = 1e-9) -> torch.Tensor:
    """Pairwise IoU: (N, 4) x (M, 4) -> (N, M)."""
    lt = torch.maximum(boxes_a_xyxy[:, None, :2], boxes_b_xyxy[None, :, :2])
    rb = torch.minimum(boxes_a_xyxy[:, None, 2:], boxes_b_xyxy[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    union = box_area(boxes_a_xyxy)[:, None] + box_area(boxes_b_xyxy)[None, :] - inter
    return inter / union.clamp(min=eps)


def generalized_iou_aligned(pred_xyxy: torch.Tensor, target_xyxy: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Element-wise generalised IoU of matched rows: (N, 4), (N, 4) -> (N,) in [-1, 1]."""
    lt = torch.maximum(pred_xyxy[:, :2], target_xyxy[:, :2])
    rb = torch.minimum(pred_xyxy[:, 2:], target_xyxy[:, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    union = box_area(pred_xyxy) + box_area(target_xyxy) - inter
    iou = inter / union.clamp(min=eps)
    hull = torch.maximum(pred_xyxy[:, 2:], target_xyxy[:, 2:]) - torch.minimum(pred_xyxy[:, :2], target_xyxy[:, :2])
    hull_area = hull.clamp(min=0).prod(-1)
    return iou - (hull_area - union) / hull_area.clamp(min=eps)


def nms(
    boxes_xyxy: torch.Tensor, scores: torch.Tensor, iou_threshold: float, max_keep: int | None = None
) -> torch.Tensor:
    """Greedy non-maximum suppression; indices of kept boxes, highest score first (ties keep input order).

    Each kept box suppresses, in one vector operation, the later boxes it overlaps by more than `iou_threshold`; the
    Python loop runs once per kept box and stops after `max_keep` of them (the greedy result's first `max_keep`).
    """
    n = boxes_xyxy.shape[0]
    if n == 0:
        return torch.empty(0, dtype=torch.long, device=boxes_xyxy.device)
    order = torch.sort(scores, descending=True, stable=True).indices
    b = boxes_xyxy[order]
    areas = box_area(b)
    alive = torch.ones(n, dtype=torch.bool, device=b.device)
    keep: list[int] = []
    limit = n if max_keep is None else max_keep
    i = 0
    while len(keep) < limit:
        keep.append(i)
        rest = b[i + 1 :]
        lt = torch.maximum(rest[:, :2], b[i, :2])
        rb = torch.minimum(rest[:, 2:], b[i, 2:])
        inter = (rb - lt).clamp(min=0).prod(-1)
        iou = inter / (areas[i] + areas[i + 1 :] - inter).clamp(min=1e-9)
        alive[i + 1 :] &= iou <= iou_threshold
        nxt = alive[i + 1 :].nonzero()
        if nxt.numel() == 0:
            break
        i = i + 1 + int(nxt[0, 0])
    return order[torch.tensor(keep, dtype=torch.long, device=order.device)]


def batched_nms(
    boxes_xyxy: torch.Tensor,
    scores: torch.Tensor,
    labels: torch.Tensor,
    iou_threshold: float,
    max_keep: int | None = None,
) -> torch.Tensor:
    """Per-class NMS: boxes of different `labels` never suppress each other; returns kept indices by score.

    Uses the coordinate-offset trick (each class shifted to its own disjoint region), as torchvision does.
    """
    if boxes_xyxy.numel() == 0:
        return torch.empty(0, dtype=torch.long, device=boxes_xyxy.device)
    span = boxes_xyxy.max() - boxes_xyxy.min() + 1
    shifted = boxes_xyxy - boxes_xyxy.min() + (labels.to(boxes_xyxy.dtype) * span)[:, None]
    return nms(shifted, scores, iou_threshold, max_keep)
