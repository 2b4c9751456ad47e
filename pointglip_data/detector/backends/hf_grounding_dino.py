"""Grounding DINO weights on disk (transformers' `GroundingDinoForObjectDetection`), scored by GLIP's span rule.

The caption is built like the built-in model's ("car. traffic cone."); each of the model's queries gets, per class,
the mean probability over the class's tokens (located through the tokenizer's character offsets), so phrase
scores mean the same across backends. A folder written by `pointglip train --model hf-grounding-dino` also holds
`pointglip.json`: the input encoding it was trained on (read the same way here) and, when prompt-tuned, its
prompt offset and class order (`detector.finetune.predict`).
"""

from __future__ import annotations

from pathlib import Path

from pointglip_data.detector.records import CocoImage, Detections


class GroundingDinoBackend:
    """`predict(images, names)` with a Grounding DINO model folder (inference only; GPU when present)."""

    name = "hf-grounding-dino"
    class_names = None  # open vocabulary

    def __init__(self, weights: str | Path, device: str | None = None) -> None:
        from pointglip_data.detector.finetune.model import (
            FinetuneRecord,
            load_grounding_dino,
            load_prompt_offset,
            read_record,
        )

        self.model, self.processor, self.device = load_grounding_dino(weights, device)  # MM-Grounding-DINO too
        self.record = read_record(weights) or FinetuneRecord("rendering", (), None)
        load_prompt_offset(weights, self.model)

    @classmethod
    def from_model(cls, model, processor, device, record) -> GroundingDinoBackend:
        """A backend over a model already in memory (validation while fine-tuning), with `record`'s settings."""
        backend = cls.__new__(cls)
        backend.model, backend.processor, backend.device, backend.record = model, processor, device, record
        return backend

    def known_names(self, names: list[str]) -> list[str]:
        return list(names)

    def predict(self, images: list[CocoImage], names: list[str]) -> list[Detections]:
        from pointglip_data.detector.finetune.predict import grounding_dino_candidates

        return grounding_dino_candidates(
            self.model,
            self.processor,
            self.device,
            images,
            names,
            encoding=self.record.input_encoding,
            tuned_names=self.record.prompt_names,
        )
