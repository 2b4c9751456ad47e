"""Candidates of a (fine-tuned) Grounding DINO for a prompt: GLIP's span rule, in the folder's input encoding.

The same computation `detect --backend hf-grounding-dino` runs: the caption built with ". ", each query's class
score the mean probability over the class's tokens, boxes from `pred_boxes` times the image size. A prompt-tuned
folder learned an offset for one caption, so its classes are always captioned in the tuned order and the scores
handed back in the order asked for; a prompt naming other classes is refused.
"""

from __future__ import annotations

from typing import Any

from pointglip_data.detector.finetune.inputs import SEPARATOR, load_input
from pointglip_data.detector.prompt import build_caption, normalize_name
from pointglip_data.errors import ModelError, require


def caption_order(names: list[str], tuned_names: tuple[str, ...] | None) -> tuple[list[str], list[int]]:
    """(names in caption order, column of each asked name in it): the asked order, or a prompt-tuned folder's."""
    if tuned_names is None:
        return list(names), list(range(len(names)))
    asked = [normalize_name(n) for n in names]
    if sorted(asked) != sorted(tuned_names):
        raise ModelError(
            f"this folder was prompt-tuned for exactly {list(tuned_names)}; the prompt names {asked} "
            "(prompt it with those classes, or fine-tune with --tune all)"
        )
    return list(tuned_names), [tuned_names.index(n) for n in asked]


def grounding_dino_candidates(
    model: Any,
    processor: Any,
    device: Any,
    images: list,
    names: list[str],
    *,
    encoding: str = "rendering",
    tuned_names: tuple[str, ...] | None = None,
) -> list:
    """`Detections` (every query x class, before NMS) of each image for the prompt `names`."""
    torch = require("torch", "detector")
    from pointglip_data.detector.backends.hf_common import query_candidates
    from pointglip_data.detector.model import scores_per_class
    from pointglip_data.detector.text import positive_map_from_offsets

    ordered, columns = caption_order(names, tuned_names)
    caption = build_caption(ordered, SEPARATOR)
    tok = processor.tokenizer(caption.text, return_offsets_mapping=True, return_tensors="pt")
    limit = int(model.config.max_text_len)
    if tok["input_ids"].shape[1] > limit:
        raise ModelError(
            f"prompt is {tok['input_ids'].shape[1]} tokens long; this Grounding DINO takes at most {limit}"
        )
    pmap = positive_map_from_offsets(tok["offset_mapping"][0], caption.spans).to(device)
    dets = []
    for image in images:
        rgb = load_input(image, encoding)
        h, w = rgb.shape[:2]
        inputs = processor(images=rgb, text=caption.text, return_tensors="pt").to(device)
        with torch.no_grad():
            out = model(**inputs)
        logits = out.logits[0, :, : pmap.shape[1]].float()  # (Q, T) over the caption's tokens
        scores = scores_per_class(logits, pmap)[:, columns]  # (Q, C) in the asked order
        cx, cy, bw, bh = out.pred_boxes[0].float().unbind(-1)
        xyxy = torch.stack(((cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h), -1)
        dets.append(query_candidates(xyxy, scores))
    return dets
