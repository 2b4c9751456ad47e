"""Settings of a fine-tuning run of a Hugging Face detector: one frozen dataclass, written into the run folder.

Defaults follow MM-Grounding-DINO's fine-tuning recipe (mmdetection `configs/mm_grounding_dino`): AdamW at 1e-4
with weight decay 1e-4, backbone and language model at 0.1x (1e-5), gradient norm clipped at 0.1, auxiliary
decoder losses on.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from pointglip_data.detector.config import IMAGE_FIELDS, INPUT_ENCODINGS
from pointglip_data.errors import UsageError

HF_MODELS = ("hf-grounding-dino",)
FREEZABLE = ("backbone", "text")
TUNE_MODES = ("all", "prompt")
AMP_MODES = ("auto", "off", "bf16", "fp16")
DEVICES = ("auto", "cpu", "cuda")


@dataclass(frozen=True)
class FinetuneConfig:
    """One fine-tuning run: the weights folder, schedule, optimiser groups, augmentation, devices and seed."""

    model: str = "hf-grounding-dino"
    weights: str = ""  # a save_pretrained folder of the model and its processor
    epochs: int = 60
    patience: int = 8  # the PointGLIP paper's early stopping on validation AP50
    min_epochs: int = 0
    batch_size: int = 4  # images per forward pass, summed over all processes
    accumulate: int = 1  # forward passes per optimiser step
    min_steps_per_epoch: int = 25  # small splits are repeated within an epoch up to this many optimiser steps
    lr: float = 1e-4  # everything but the backbone and the text encoder
    lr_backbone: float = 1e-5
    lr_text: float = 1e-5
    lr_prompt: float = 1e-2  # the prompt offset of --tune prompt (the only trained tensor there)
    weight_decay: float = 1e-4
    warmup_iters: int = 50
    grad_clip: float = 0.1
    aux_loss: bool = True  # transformers' loss over every decoder layer, as Grounding DINO was trained
    freeze: tuple[str, ...] = ()  # any of "backbone", "text"
    tune: str = "all"  # or "prompt": everything frozen but a learned offset on the prompt's text features
    seed: int = 0
    image_field: str = "file_name"
    input_encoding: str = "auto"
    hflip: bool = True
    scale_jitter: tuple[float, float] = (0.6, 1.0)  # DINO's multi-scale training: shortest edge 480-800 of 800
    shuffle_prompt: bool = (
        True  # a new class order per forward pass (off under prompt tuning: the offset is positional)
    )
    val_max_images: int = 150
    val_score_thr: float = 0.05
    device: str = "auto"
    amp: str = "auto"  # auto: bf16 on a CUDA device that supports it, else off
    tf32: bool = True
    threads: int = 0

    def validate(self) -> FinetuneConfig:
        if self.model not in HF_MODELS:
            raise UsageError(f"--model {self.model!r} cannot be fine-tuned; one of {['builtin', *HF_MODELS]}")
        if not self.weights:
            raise UsageError(f"--model {self.model} needs --weights DIR (a saved Hugging Face model folder)")
        for name in ("epochs", "batch_size", "accumulate", "patience"):
            if getattr(self, name) < 1:
                raise UsageError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(self, name)}")
        for name in ("lr", "lr_backbone", "lr_text", "lr_prompt", "grad_clip"):
            if not getattr(self, name) > 0:
                raise UsageError(f"--{name.replace('_', '-')} must be positive, got {getattr(self, name)}")
        bad = [f for f in self.freeze if f not in FREEZABLE]
        if bad:
            raise UsageError(f"--freeze {','.join(bad)}: only {list(FREEZABLE)} can be frozen")
        if self.tune not in TUNE_MODES:
            raise UsageError(f"--tune {self.tune!r} is not one of {list(TUNE_MODES)}")
        if self.tune == "prompt" and self.freeze:
            raise UsageError("--tune prompt freezes everything already; drop --freeze")
        if self.amp not in AMP_MODES:
            raise UsageError(f"--amp {self.amp!r} is not one of {list(AMP_MODES)}")
        if self.device not in DEVICES:
            raise UsageError(f"--device {self.device!r} is not one of {list(DEVICES)}")
        if self.image_field not in IMAGE_FIELDS:
            raise UsageError(f"--image-field {self.image_field!r} is not one of {list(IMAGE_FIELDS)}")
        if self.input_encoding not in INPUT_ENCODINGS:
            raise UsageError(f"--input {self.input_encoding!r} is not one of {list(INPUT_ENCODINGS)}")
        if self.image_field == "camera_file_name" and self.input_encoding == "hha":
            raise UsageError("--input hha is computed from depth maps; it cannot train on camera images")
        lo, hi = self.scale_jitter
        if not 0 < lo <= hi:
            raise UsageError(f"scale jitter {self.scale_jitter} needs 0 < low <= high")
        if self.threads < 0:
            raise UsageError(f"--threads must be 0 (automatic) or more, got {self.threads}")
        return self

    @property
    def shuffles_prompt(self) -> bool:
        return self.shuffle_prompt and self.tune != "prompt"


# Settings that may change when a run is resumed: a longer schedule, another patience, the machine it runs on.
RESUMABLE = {"epochs", "patience", "min_epochs", "threads", "device"}


def to_dict(cfg: FinetuneConfig) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def finetune_config_from_dict(data: dict[str, Any]) -> FinetuneConfig:
    names = {f.name for f in dataclasses.fields(FinetuneConfig)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise UsageError(f"FinetuneConfig: unknown settings {unknown}")
    return FinetuneConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})
