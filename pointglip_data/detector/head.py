"""Dense head: per location, region-word alignment logits against every prompt token, box distances, centerness.

Alignment (GLIP): logit[n, t] = <norm(W_r r_n), norm(W_t w_t)> * exp(s) + (w_t . b) + b0, where b0 starts at the
logit of `prior_prob` (0.01), so every token starts at probability ~0.01 and the focal loss is not swamped by
easy negatives. Boxes are FCOS/ATSS distances (left, top, right, bottom) from the location, in pixels.
"""

from __future__ import annotations

import math

from pointglip_data.errors import require

torch = require("torch", "detector")
nn = torch.nn
F = torch.nn.functional


def _tower(dim: int, convs: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for _ in range(convs):
        layers += [nn.Conv2d(dim, dim, 3, padding=1), nn.GroupNorm(min(16, dim // 4), dim), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class GroundingHead(nn.Module):
    """Shared across pyramid levels: `forward(levels, text)` -> logits (B, A, T), ltrb (B, A, 4), centerness (B, A)."""

    def __init__(self, dim: int, align_dim: int, convs: int, strides: tuple[int, ...], prior_prob: float) -> None:
        super().__init__()
        self.strides = strides
        self.cls_tower = _tower(dim, convs)
        self.box_tower = _tower(dim, convs)
        self.region_proj = nn.Linear(dim, align_dim)
        self.token_proj = nn.Linear(dim, align_dim)
        self.token_bias = nn.Linear(dim, 1, bias=False)
        nn.init.zeros_(self.token_bias.weight)
        self.bias0 = nn.Parameter(torch.tensor(-math.log((1 - prior_prob) / prior_prob)))
        self.log_scale = nn.Parameter(torch.tensor(math.log(10.0)))
        self.bbox_pred = nn.Conv2d(dim, 4, 3, padding=1)
        self.centerness = nn.Conv2d(dim, 1, 3, padding=1)
        self.level_scales = nn.Parameter(torch.ones(len(strides)))
        for m in (self.bbox_pred, self.centerness):
            nn.init.normal_(m.weight, std=0.01)
            nn.init.zeros_(m.bias)

    def forward(self, levels: list[torch.Tensor], text: torch.Tensor):
        tokens = F.normalize(self.token_proj(text), dim=-1)  # (B, T, E)
        token_bias = self.token_bias(text).squeeze(-1) + self.bias0  # (B, T)
        scale = self.log_scale.exp().clamp(max=100.0)
        logits, ltrb, ctr = [], [], []
        for i, (feat, stride) in enumerate(zip(levels, self.strides)):
            cls_feat = self.cls_tower(feat).flatten(2).transpose(1, 2)  # (B, HW, D)
            regions = F.normalize(self.region_proj(cls_feat), dim=-1)
            logits.append(regions @ tokens.transpose(1, 2) * scale + token_bias[:, None, :])
            box_feat = self.box_tower(feat)
            reg = self.bbox_pred(box_feat) * self.level_scales[i]
            ltrb.append(reg.clamp(max=8.0).exp().flatten(2).transpose(1, 2) * stride)
            ctr.append(self.centerness(box_feat).flatten(1))
        return torch.cat(logits, 1), torch.cat(ltrb, 1), torch.cat(ctr, 1)


def location_grid(shapes: list[tuple[int, int]], strides: tuple[int, ...], device=None):
    """Centres of every head location: (A, 2) pixel (x, y) and (A,) stride, levels concatenated in order."""
    points, level_strides = [], []
    for (h, w), s in zip(shapes, strides):
        ys = (torch.arange(h, device=device, dtype=torch.float32) + 0.5) * s
        xs = (torch.arange(w, device=device, dtype=torch.float32) + 0.5) * s
        yy, xx = torch.meshgrid(ys, xs, indexing="ij")
        points.append(torch.stack((xx.reshape(-1), yy.reshape(-1)), dim=1))
        level_strides.append(torch.full((h * w,), float(s), device=device))
    return torch.cat(points), torch.cat(level_strides)
