"""The built-in grounding detector: backbone + FPN, prompt encoder, bidirectional fusion, region-word head.

`GroundingDetector(cfg)(images, encoded)` returns `DenseOutput`; `scores_per_class` turns token probabilities into
class scores by GLIP's rule (a class's score is the mean probability over its span's tokens).
"""

from __future__ import annotations

from dataclasses import dataclass

from pointglip_data.detector.backbone import FPN, STRIDES, Backbone
from pointglip_data.detector.config import ModelConfig
from pointglip_data.detector.fusion import Fusion
from pointglip_data.detector.head import GroundingHead, location_grid
from pointglip_data.detector.text import TEXT_DIM, ClassEmbeddingText, EncodedText, MiniLMText
from pointglip_data.errors import require

torch = require("torch", "detector")
nn = torch.nn

# Images enter as 8-bit renderings; this maps [0, 255] to roughly zero mean, unit spread.
PIXEL_MEAN = 127.5
PIXEL_STD = 64.0


@dataclass(frozen=True)
class DenseOutput:
    """Per image b and location a: token logits (B, A, T), box distances ltrb (B, A, 4) in input pixels, centerness
    logits (B, A); plus the locations (A, 2) pixel centres, (A,) strides and the location count of each level."""

    logits: torch.Tensor
    ltrb: torch.Tensor
    centerness: torch.Tensor
    points: torch.Tensor
    strides: torch.Tensor
    level_sizes: tuple[int, ...]

    def boxes_xyxy(self) -> torch.Tensor:
        """(B, A, 4) decoded boxes in input pixels."""
        p = self.points[None]
        return torch.cat((p - self.ltrb[..., :2], p + self.ltrb[..., 2:]), dim=-1)


def build_text_encoder(cfg: ModelConfig) -> nn.Module:
    if cfg.text_encoder == "minilm":
        return MiniLMText(trainable=cfg.train_text)
    return ClassEmbeddingText(list(cfg.class_names))


class GroundingDetector(nn.Module):
    """GLIP's design at CPU scale (see the module docstring of each part)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.text_encoder = build_text_encoder(cfg)
        self.backbone = Backbone(cfg.backbone, cfg.backbone_widths, cfg.blocks_per_stage)
        self.fpn = FPN(self.backbone.out_channels, cfg.embed_dim)
        self.text_proj = nn.Sequential(nn.Linear(TEXT_DIM, cfg.embed_dim), nn.LayerNorm(cfg.embed_dim))
        self.fusion = Fusion(cfg.embed_dim, cfg.fusion_heads, cfg.fusion_layers)
        self.head = GroundingHead(cfg.embed_dim, cfg.align_dim, cfg.head_convs, STRIDES, cfg.prior_prob)

    def forward(self, images_uint8: torch.Tensor, encoded: EncodedText) -> DenseOutput:
        """images_uint8: (B, 3, H, W) uint8 or float in [0, 255], H and W multiples of 32; one caption for the batch."""
        x = (images_uint8.float() - PIXEL_MEAN) / PIXEL_STD
        levels = self.fpn(self.backbone(x))
        b = x.shape[0]
        text = self.text_proj(encoded.features)[None].expand(b, -1, -1)
        mask = encoded.mask[None].expand(b, -1)
        levels, text = self.fusion(levels, text, mask)
        logits, ltrb, ctr = self.head(levels, text)
        shapes = [tuple(lvl.shape[-2:]) for lvl in levels]
        points, strides = location_grid(shapes, STRIDES, device=x.device)
        return DenseOutput(logits, ltrb, ctr, points, strides, tuple(h * w for h, w in shapes))

    def trainable_state(self) -> dict[str, torch.Tensor]:
        """The state dict without a frozen pretrained text encoder (it is reloaded from its package instead)."""
        state = self.state_dict()
        if isinstance(self.text_encoder, MiniLMText) and not self.cfg.train_text:
            state = {k: v for k, v in state.items() if not k.startswith("text_encoder.")}
        return state

    def load_trainable_state(self, state: dict[str, torch.Tensor]) -> None:
        missing, unexpected = self.load_state_dict(state, strict=False)
        frozen_text = isinstance(self.text_encoder, MiniLMText) and not self.cfg.train_text
        missing = [k for k in missing if not (frozen_text and k.startswith("text_encoder."))]
        if missing or unexpected:
            from pointglip_data.errors import ModelError

            raise ModelError(f"checkpoint does not fit the model (missing {missing[:3]}, unexpected {unexpected[:3]})")


def scores_per_class(token_logits: torch.Tensor, positive_map: torch.Tensor) -> torch.Tensor:
    """GLIP's rule: (..., T) token logits and (C, T) positive map -> (..., C) mean token probability over each span."""
    weights = positive_map / positive_map.sum(-1, keepdim=True).clamp(min=1.0)
    return token_logits.sigmoid() @ weights.T
