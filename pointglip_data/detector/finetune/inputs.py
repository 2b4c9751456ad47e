"""Model inputs for Grounding DINO fine-tuning: images in the run's encoding, augmentation, the caption, labels.

Labels are what transformers' `GroundingDinoForObjectDetection` loss reads: per image `class_labels` (index of the
box's class in the caption, i.e. of its phrase between full stops) and `boxes` (G, 4) normalised (cx, cy, w, h)
relative to the image (not the padded batch), as DINO's own data pipeline and `detect`'s box read-back use them.
The caption is the class names joined by GLIP's ". " (`prompt.build_caption`), the same text `detect --backend
hf-grounding-dino` builds, and `check_caption` proves transformers' phrase groups equal our name spans.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pointglip_data.detector.data import CocoImage, ImageBoxes, read_image_rgb
from pointglip_data.detector.prompt import Caption, build_caption, normalize_name
from pointglip_data.errors import ModelError, require

SEPARATOR = ". "  # GLIP's; Grounding DINO splits phrases at full stops


def load_input(image: CocoImage, encoding: str) -> np.ndarray:
    """(H, W, 3) uint8 at the image's own size: the rendering as written, or its `hha` encoding (depthgeom)."""
    if encoding == "hha":
        from pointglip_data.detector.depthgeom import hha_image

        return hha_image(image)
    return read_image_rgb(image.path)


class InputCache:
    """Decoded full-size inputs kept in memory (few-shot splits and validation subsets are small)."""

    def __init__(self, encoding: str) -> None:
        self.encoding = encoding
        self._store: dict[Any, np.ndarray] = {}

    def get(self, image: CocoImage) -> np.ndarray:
        hit = self._store.get(image.path)
        if hit is None:
            hit = self._store[image.path] = load_input(image, self.encoding)
        return hit


@dataclass(frozen=True)
class EncodedCaption:
    """A caption tokenised once: `input_ids`, `attention_mask`, `token_type_ids` (1, T) int64 and the (C, T) map."""

    caption: Caption
    input_ids: Any
    attention_mask: Any
    token_type_ids: Any
    positive_map: Any


def encode_caption(tokenizer: Any, names: list[str] | tuple[str, ...], max_text_len: int) -> EncodedCaption:
    """Tokenise the caption of `names`; a caption longer than the model's text length raises ModelError."""
    from pointglip_data.detector.text import positive_map_from_offsets

    caption = build_caption([normalize_name(n) for n in names], SEPARATOR)
    tok = tokenizer(caption.text, return_offsets_mapping=True, return_tensors="pt")
    n_tokens = int(tok["input_ids"].shape[1])
    if n_tokens > max_text_len:
        raise ModelError(
            f"prompt of {len(names)} classes is {n_tokens} tokens long; this Grounding DINO takes at most "
            f"{max_text_len} (config max_text_len): train on fewer classes"
        )
    pmap = positive_map_from_offsets(tok["offset_mapping"][0], caption.spans)
    types = tok.get("token_type_ids")
    if types is None:
        types = tok["input_ids"].new_zeros(tok["input_ids"].shape)
    return EncodedCaption(caption, tok["input_ids"], tok["attention_mask"], types, pmap)


def check_caption(encoded: EncodedCaption, max_text_len: int) -> None:
    """Raise ModelError unless transformers' phrase groups (tokens between its delimiter ids) are our name spans,
    so a label index means the same class to the loss and to `detect`'s span scores."""
    torch = require("torch", "detector")
    from transformers.models.grounding_dino.modeling_grounding_dino import build_label_maps

    groups = build_label_maps(torch.zeros(1, 1, max_text_len), encoded.input_ids)[0]
    ours = encoded.positive_map.to(groups.dtype)
    ours = torch.nn.functional.pad(ours, (0, max_text_len - ours.shape[1]))
    if groups.shape != ours.shape or not torch.equal(groups, ours):
        raise ModelError(
            f"caption {encoded.caption.text!r}: Grounding DINO splits it into {groups.shape[0]} phrases, not the "
            f"{ours.shape[0]} class names (a name holding '.' or '?', or a tokenizer without BERT's ids)"
        )


@dataclass(frozen=True)
class Augment:
    """One forward pass's random draws: a flip per image, one scale factor, and the caption's class order."""

    flips: np.ndarray  # (B,) bool
    scale: float
    class_order: np.ndarray  # (C,) class index at each caption position


def draw_augment(rng: np.random.Generator, n_images: int, n_classes: int, cfg: Any) -> Augment:
    """Draw in a fixed order (flips, scale, class order), so every process of a DDP run draws the same."""
    flips = rng.random(n_images) < 0.5
    if not cfg.hflip:
        flips[:] = False
    lo, hi = cfg.scale_jitter
    scale = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    order = rng.permutation(n_classes) if cfg.shuffles_prompt else np.arange(n_classes)
    return Augment(flips, scale, order)


def image_labels(
    boxes: ImageBoxes, label_of_category: dict[int, int], rank: np.ndarray, width: int, height: int, flip: bool
) -> tuple[np.ndarray, np.ndarray]:
    """(G,) caption positions and (G, 4) normalised (cx, cy, w, h) of an image's non-crowd boxes of trained classes."""
    known = np.array([c in label_of_category for c in boxes.category_ids.tolist()], dtype=bool)
    xywh = boxes.boxes_xywh
    keep = known & ~boxes.crowd & (xywh[:, 2] > 0) & (xywh[:, 3] > 0)
    x, y, w, h = xywh[keep].T
    if flip:
        x = width - x - w
    cxcywh = np.stack(((x + w / 2) / width, (y + h / 2) / height, w / width, h / height), axis=1)
    classes = np.array([label_of_category[c] for c in boxes.category_ids[keep].tolist()], dtype=np.int64)
    return rank[classes].astype(np.int64), np.clip(cxcywh, 0.0, 1.0).astype(np.float32)


def processor_size(image_processor: Any, scale: float) -> dict[str, int]:
    """The image processor's resize target (shortest/longest edge) times `scale`."""
    size = image_processor.size
    short = getattr(size, "shortest_edge", None) or size["shortest_edge"]
    long = getattr(size, "longest_edge", None) or size["longest_edge"]
    return {"shortest_edge": max(16, round(short * scale)), "longest_edge": max(16, round(long * scale))}


def make_batch(
    processor: Any,
    encoded: EncodedCaption,
    images: list[CocoImage],
    boxes: list[ImageBoxes],
    cache: InputCache,
    label_of_category: dict[int, int],
    augment: Augment,
    flips: np.ndarray,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Model keyword inputs (pixel_values, pixel_mask, input_ids, attention_mask, token_type_ids) and labels of
    `images` (this process's share of a forward pass), flipped where `flips` says, resized at `augment.scale`;
    `encoded` must be the caption in `augment.class_order`."""
    torch = require("torch", "detector")
    rank = np.argsort(augment.class_order)  # class index -> its position in the caption
    pixels, labels = [], []
    for image, bx, flip in zip(images, boxes, flips):
        rgb = cache.get(image)
        h, w = rgb.shape[:2]
        pixels.append(np.ascontiguousarray(rgb[:, ::-1]) if flip else rgb)
        cls, cxcywh = image_labels(bx, label_of_category, rank, w, h, bool(flip))
        labels.append({"class_labels": torch.from_numpy(cls), "boxes": torch.from_numpy(cxcywh)})
    ip = processor.image_processor
    px = ip(images=pixels, size=processor_size(ip, augment.scale), return_tensors="pt")
    n = len(images)
    inputs = {
        "pixel_values": px["pixel_values"],
        "pixel_mask": px["pixel_mask"],
        "input_ids": encoded.input_ids.expand(n, -1),
        "attention_mask": encoded.attention_mask.expand(n, -1),
        "token_type_ids": encoded.token_type_ids.expand(n, -1),
    }
    return inputs, labels
