"""OWLv2 weights on disk (transformers' `Owlv2ForObjectDetection`): one text query per class name.

OWLv2 pads every image to a square at its bottom and right before resizing, so its normalised boxes are relative
to the padded side max(height, width); they are scaled back by that side.
"""

from __future__ import annotations

from pathlib import Path

from pointglip_data.detector.backends.hf_common import query_candidates
from pointglip_data.detector.records import CocoImage, Detections, read_image_rgb
from pointglip_data.errors import require


class Owlv2Backend:
    """`predict(images, names)` with an OWLv2 model folder (inference only; GPU when present)."""

    name = "hf-owlv2"
    class_names = None  # open vocabulary

    def __init__(self, weights: str | Path, device: str | None = None) -> None:
        from pointglip_data.detector.backends.hf_common import load_hf_folder

        self.model, self.processor, self.device = load_hf_folder(weights, "owlv2", "Owlv2ForObjectDetection", device)

    def known_names(self, names: list[str]) -> list[str]:
        return list(names)

    def predict(self, images: list[CocoImage], names: list[str]) -> list[Detections]:
        torch = require("torch", "detector")
        # Queries are padded to the text model's fixed length (OWL-ViT's 16 tokens), as the model was trained.
        max_len = self.model.config.text_config.max_position_embeddings
        text = self.processor.tokenizer(
            list(names), padding="max_length", truncation=True, max_length=max_len, return_tensors="pt"
        )
        dets = []
        for image in images:
            rgb = read_image_rgb(image.path)
            side = float(max(rgb.shape[:2]))
            pixels = self.processor.image_processor(images=rgb, return_tensors="pt")
            inputs = {k: v.to(self.device) for k, v in {**text, **pixels}.items()}
            with torch.no_grad():
                out = self.model(**inputs)
            scores = out.logits[0].float().sigmoid()  # (Q, C)
            cx, cy, bw, bh = (out.pred_boxes[0].float() * side).unbind(-1)
            xyxy = torch.stack((cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2), -1)
            dets.append(query_candidates(xyxy, scores))
        return dets
