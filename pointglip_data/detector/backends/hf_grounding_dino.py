"""Grounding DINO weights on disk (transformers' `GroundingDinoForObjectDetection`), scored by GLIP's span rule.

The caption is built like the built-in model's ("car. traffic cone."); each of the model's queries gets, per class,
the mean probability over the class's tokens (located through the tokenizer's character offsets), so phrase
scores mean the same across backends.
"""

from __future__ import annotations

from pathlib import Path

from pointglip_data.detector.backends.hf_common import query_candidates
from pointglip_data.detector.prompt import build_caption
from pointglip_data.detector.records import CocoImage, Detections, read_image_rgb
from pointglip_data.errors import require


class GroundingDinoBackend:
    """`predict(images, names)` with a Grounding DINO model folder (inference only; GPU when present)."""

    name = "hf-grounding-dino"
    class_names = None  # open vocabulary

    def __init__(self, weights: str | Path, device: str | None = None) -> None:
        from pointglip_data.detector.backends.hf_common import load_hf_folder

        self.model, self.processor, self.device = load_hf_folder(
            weights, "grounding-dino", "GroundingDinoForObjectDetection", device
        )

    def known_names(self, names: list[str]) -> list[str]:
        return list(names)

    def predict(self, images: list[CocoImage], names: list[str]) -> list[Detections]:
        torch = require("torch", "detector")
        from pointglip_data.detector.model import scores_per_class
        from pointglip_data.detector.text import positive_map_from_offsets

        caption = build_caption(names, ". ")
        tok = self.processor.tokenizer(caption.text, return_offsets_mapping=True, return_tensors="pt")
        pmap = positive_map_from_offsets(tok["offset_mapping"][0], caption.spans).to(self.device)
        dets = []
        for image in images:
            rgb = read_image_rgb(image.path)
            h, w = rgb.shape[:2]
            inputs = self.processor(images=rgb, text=caption.text, return_tensors="pt").to(self.device)
            with torch.no_grad():
                out = self.model(**inputs)
            logits = out.logits[0, :, : pmap.shape[1]].float()  # (Q, T) over the caption's tokens
            scores = scores_per_class(logits, pmap)  # (Q, C)
            cx, cy, bw, bh = out.pred_boxes[0].float().unbind(-1)
            xyxy = torch.stack(((cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h), -1)
            dets.append(query_candidates(xyxy, scores))
        return dets
