"""Inference: any backend's candidates -> thresholds, per-class NMS, top-k -> standard COCO results.

`detect(backend, coco, names, ...)` is the one path every backend goes through, so `--score-threshold`, `--nms-iou` and
`--max-dets` mean the same thing for the built-in model, the Hugging Face adapters and the baselines.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pointglip_data.detector.data import CocoImage, ImageBoxes, ImageCache, canvas_size, make_sample
from pointglip_data.detector.prompt import build_caption, normalize_name
from pointglip_data.detector.records import Detections, DetectorBackend  # re-exported: the leaf module holds them
from pointglip_data.errors import ModelError, PointglipWarning, UsageError, require

PRE_NMS_TOPK = 1000


@dataclass(frozen=True)
class DetectSettings:
    """Post-processing shared by all backends."""

    score_thr: float = 0.05
    nms_iou: float = 0.6
    max_dets: int = 100
    batch_size: int = 4

    def validate(self) -> DetectSettings:
        if not 0.0 <= self.score_thr < 1.0:
            raise UsageError(f"--score-threshold {self.score_thr} is outside [0, 1)")
        if not 0.0 < self.nms_iou <= 1.0:
            raise UsageError(f"--nms-iou {self.nms_iou} is outside (0, 1]")
        if self.max_dets < 1 or self.batch_size < 1:
            raise UsageError("--max-dets and --batch must be at least 1")
        return self


def resolve_categories(names: Sequence[str], categories: dict[int, str]) -> list[int]:
    """Category id for each prompt name: the COCO file's id where a category has that name, else new ids after the
    largest (a prompt may name classes the file does not have; a warning says which)."""
    by_name = {normalize_name(n): cid for cid, n in categories.items()}
    next_id = max(categories, default=0) + 1
    ids, absent = [], []
    for n in names:
        cid = by_name.get(normalize_name(n))
        if cid is None:
            cid, next_id = next_id, next_id + 1
            absent.append(f"{n} -> {cid}")
        ids.append(cid)
    if absent:
        warnings.warn(
            f"prompt names classes absent from the COCO file; new category ids: {', '.join(absent)}",
            PointglipWarning,
            stacklevel=2,
        )
    return ids


def finalize(det: Detections, width: int, height: int, settings: DetectSettings) -> Detections:
    """Clip to the image, drop empty boxes and low scores, per-class NMS, keep the `max_dets` best."""
    torch = require("torch", "detector")
    from pointglip_data.detector.boxes import batched_nms

    boxes = det.boxes_xyxy.astype(np.float64).copy()
    boxes[:, 0::2] = boxes[:, 0::2].clip(0, width)
    boxes[:, 1::2] = boxes[:, 1::2].clip(0, height)
    ok = (det.scores >= settings.score_thr) & (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
    ok &= np.isfinite(det.scores) & np.isfinite(boxes).all(axis=1)
    boxes, scores, labels = boxes[ok], det.scores[ok], det.labels[ok]
    if len(scores) > PRE_NMS_TOPK:
        top = np.argsort(-scores, kind="stable")[:PRE_NMS_TOPK]
        boxes, scores, labels = boxes[top], scores[top], labels[top]
    keep = batched_nms(
        torch.from_numpy(boxes), torch.from_numpy(scores), torch.from_numpy(labels), settings.nms_iou, settings.max_dets
    ).numpy()
    return Detections(boxes[keep], scores[keep], labels[keep])


def to_coco_results(
    image_id: int, det: Detections, category_ids: Sequence[int], names: Sequence[str] | None = None
) -> list[dict[str, Any]]:
    """COCO results entries (image_id, category_id, bbox [x, y, w, h], score) rounded to 1e-3 px and 1e-5."""
    out = []
    for box, score, label in zip(det.boxes_xyxy, det.scores, det.labels):
        x0, y0, x1, y1 = (float(v) for v in box)
        rec = {
            "image_id": int(image_id),
            "category_id": int(category_ids[int(label)]),
            "bbox": [round(x0, 3), round(y0, 3), round(x1 - x0, 3), round(y1 - y0, 3)],
            "score": round(float(score), 5),
        }
        if names is not None:
            rec["category_name"] = names[int(label)]
        out.append(rec)
    return out


def detect(
    backend: DetectorBackend,
    images: Sequence[CocoImage],
    names: Sequence[str],
    category_ids: Sequence[int],
    settings: DetectSettings = DetectSettings(),
    *,
    on_batch: Callable[[int], None] | None = None,
    with_names: bool = False,
) -> list[dict[str, Any]]:
    """Run `backend` on `images` for the prompt `names`; COCO results with `category_ids[i]` for `names[i]`."""
    settings.validate()
    results: list[dict[str, Any]] = []
    for start in range(0, len(images), settings.batch_size):
        chunk = list(images[start : start + settings.batch_size])
        for image, det in zip(chunk, backend.predict(chunk, list(names))):
            final = finalize(det, image.width, image.height, settings)
            results.extend(to_coco_results(image.id, final, category_ids, list(names) if with_names else None))
        if on_batch is not None:
            on_batch(len(chunk))
    return results


def checked_names(backend: DetectorBackend, names: Sequence[str]) -> list[str]:
    """The prompt names the backend can score; unknown ones are dropped with a warning; none known is an error."""
    known = backend.known_names(list(names))
    if not known:
        raise ModelError(
            f"prompt names no class this {backend.name} checkpoint knows: {list(names)}; "
            f"it was trained on {backend.class_names}"
        )
    dropped = [n for n in names if n not in known]
    if dropped:
        warnings.warn(
            f"closed-set {backend.name} checkpoint ignores names it was not trained on: {dropped}",
            PointglipWarning,
            stacklevel=2,
        )
    return known


class BuiltinBackend:
    """The built-in grounding detector: a model (in eval mode) and the settings it was trained with."""

    name = "builtin"

    def __init__(
        self, model: Any, train_config: Any, *, cache: ImageCache | None = None, epoch: int | None = None
    ) -> None:
        self.model, self.train_config, self.config = model, train_config, model.cfg
        self.class_names = list(model.cfg.class_names)
        self.device = next(model.parameters()).device
        self.cache = cache or ImageCache(model.cfg.image_max_side, keep=False, encoding=model.cfg.input_encoding)
        self.epoch = epoch

    @classmethod
    def from_checkpoint(cls, checkpoint: str | Path, device: str | None = None) -> BuiltinBackend:
        """Restore the model of a checkpoint file (or of a run folder's best.pt) onto `device` (default: cuda if
        present)."""
        torch = require("torch", "detector")
        from pointglip_data.detector.checkpoint import load_checkpoint
        from pointglip_data.detector.config import train_config_from_dict
        from pointglip_data.detector.model import GroundingDetector

        data = load_checkpoint(checkpoint)
        try:
            train_config = train_config_from_dict(data["config"])
        except (KeyError, TypeError) as exc:
            raise ModelError(f"{checkpoint}: checkpoint config is unreadable ({exc})") from None
        model = GroundingDetector(train_config.model)
        model.load_trainable_state(data["model_state"])
        model.to(torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))).eval()
        return cls(model, train_config, epoch=data.get("epoch"))

    def known_names(self, names: list[str]) -> list[str]:
        return self.model.text_encoder.known_names(names)

    def predict(self, images: list[CocoImage], names: list[str]) -> list[Detections]:
        torch = require("torch", "detector")
        from pointglip_data.detector.model import scores_per_class

        max_side = self.config.image_max_side
        canvases = [canvas_size(im.width, im.height, max_side)[1:] for im in images]
        canvas = (max(c[0] for c in canvases), max(c[1] for c in canvases))
        no_boxes = ImageBoxes(np.zeros((0, 4)), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool))
        samples = [make_sample(im, self.cache, no_boxes, {}, canvas) for im in images]
        batch = torch.from_numpy(np.stack([s.image for s in samples])).permute(0, 3, 1, 2).to(self.device)
        caption = build_caption(names, self.config.prompt_separator)
        with torch.no_grad():
            encoded = self.model.text_encoder.encode(caption)
            out = self.model(batch, encoded)
            probs = scores_per_class(out.logits, encoded.positive_map)  # (B, A, C)
            scores = (probs * out.centerness.sigmoid()[..., None]).sqrt()
            boxes = out.boxes_xyxy()
        dets = []
        for b, sample in enumerate(samples):
            flat = scores[b].flatten()
            top_scores, top = flat.topk(min(PRE_NMS_TOPK, flat.numel()))
            loc, label = top // scores.shape[2], top % scores.shape[2]
            ox, oy = sample.offset_xy
            xyxy = (boxes[b, loc].double().cpu().numpy() - np.array([ox, oy, ox, oy])) / sample.scale
            dets.append(Detections(xyxy, top_scores.double().cpu().numpy(), label.cpu().numpy().astype(np.int64)))
        return dets


def open_backend(
    name: str,
    *,
    checkpoint: str | None = None,
    weights: str | None = None,
    device: str | None = None,
    seed: int = 0,
    train_json: str | None = None,
) -> DetectorBackend:
    """Build the backend `name` from a checkpoint (builtin), a weights folder (hf-*), or nothing (baselines)."""
    if name == "builtin":
        if weights is not None:
            raise UsageError("--weights is for the hf-* backends; the builtin backend takes --checkpoint")
        if checkpoint is None:
            raise UsageError("the builtin backend needs --checkpoint (a best.pt / last.pt or a run folder)")
        return BuiltinBackend.from_checkpoint(checkpoint, device)
    if name in ("hf-grounding-dino", "hf-owlv2"):
        if checkpoint is not None:
            raise ModelError(f"--checkpoint {checkpoint} is a builtin checkpoint; backend {name} takes --weights DIR")
        if weights is None:
            raise UsageError(f"backend {name} needs --weights DIR (a saved Hugging Face model folder)")
        if name == "hf-grounding-dino":
            from pointglip_data.detector.backends.hf_grounding_dino import GroundingDinoBackend

            return GroundingDinoBackend(weights, device)
        from pointglip_data.detector.backends.hf_owlv2 import Owlv2Backend

        return Owlv2Backend(weights, device)
    if name in ("random-boxes", "depth-blob"):
        from pointglip_data.detector.baselines import DepthBlobBaseline, RandomBoxesBaseline

        if name == "random-boxes":
            return RandomBoxesBaseline(seed=seed, train_json=train_json)
        return DepthBlobBaseline()
    from pointglip_data.detector.backends import BACKENDS

    raise UsageError(f"--backend {name!r} is not one of {list(BACKENDS)}")
