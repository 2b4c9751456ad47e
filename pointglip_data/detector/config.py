"""Settings of the built-in detector: `ModelConfig` (what the network is) inside `TrainConfig` (how it was trained).

Both are frozen dataclasses, written into every checkpoint and run folder, so each output says how it was made.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from pointglip_data.cores import machine_cores
from pointglip_data.errors import UsageError

CHECKPOINT_FORMAT = "pointglip-detector-checkpoint"
CHECKPOINT_VERSION = 1
BUILTIN_BACKEND = "builtin"
TEXT_ENCODERS = ("minilm", "class-embedding")
IMAGE_FIELDS = ("file_name", "camera_file_name")
INPUT_ENCODINGS = ("auto", "rendering", "hha")


@dataclass(frozen=True)
class ModelConfig:
    """The network: input size, widths, fusion depth, head and text side (GLIP's design at CPU scale)."""

    image_max_side: int = 320  # images are resized so their long side is this many pixels (aspect kept)
    # "rendering": the 8-bit depth image as written (the paper); "hha": rendering, height above the road and
    # gap-closed inverse depth (depthgeom); "auto": hha where every image has convert's depth_file and intrinsic.
    input_encoding: str = "auto"
    backbone: str = "small"  # or "resnet18" (torchvision layout; can start from a torchvision checkpoint)
    backbone_widths: tuple[int, ...] = (16, 32, 48, 96, 128)  # stem (stride 2, 4), then stages at strides 8, 16, 32
    blocks_per_stage: int = 1
    embed_dim: int = 64  # FPN, fusion and head width
    fusion_layers: int = 1
    fusion_heads: int = 4
    head_convs: int = 2
    align_dim: int = 64  # region-word alignment space
    anchor_scale: float = 4.0  # ATSS anchor side = anchor_scale * stride
    atss_topk: int = 9
    prior_prob: float = 0.01  # the alignment bias starts at this probability (GLIP, RetinaNet)
    text_encoder: str = "minilm"
    train_text: bool = False
    prompt_separator: str = ". "
    class_names: tuple[str, ...] = ()  # the training classes, in category-id order

    def validate(self) -> ModelConfig:
        if self.text_encoder not in TEXT_ENCODERS:
            raise UsageError(f"text encoder {self.text_encoder!r} is not one of {list(TEXT_ENCODERS)}")
        if self.image_max_side < 64:
            raise UsageError(f"--image-size {self.image_max_side} is too small (at least 64)")
        if self.input_encoding not in INPUT_ENCODINGS:
            raise UsageError(f"input encoding {self.input_encoding!r} is not one of {list(INPUT_ENCODINGS)}")
        if self.backbone not in ("small", "resnet18"):
            raise UsageError(f"backbone {self.backbone!r} is not one of ['small', 'resnet18']")
        if len(self.backbone_widths) != 5:
            raise UsageError("backbone widths need 5 entries (stem 2x, stem 4x, strides 8, 16, 32)")
        if self.embed_dim % self.fusion_heads:
            raise UsageError(f"embed dim {self.embed_dim} is not divisible by {self.fusion_heads} fusion heads")
        if not 0.0 < self.prior_prob < 1.0:
            raise UsageError(f"prior probability {self.prior_prob} is outside (0, 1)")
        return self


@dataclass(frozen=True)
class TrainConfig:
    """One training run: data, schedule, augmentation and seed. `model` is rebuilt from the checkpoint at detect."""

    model: ModelConfig = field(default_factory=ModelConfig)
    epochs: int = 60
    patience: int = 8  # the PointGLIP paper's early stopping on validation AP50
    min_epochs: int = 0  # never stop before this many epochs
    batch_size: int = 8
    min_steps_per_epoch: int = 25  # small splits are repeated within an epoch up to this many steps
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup_iters: int = 50
    grad_clip: float = 10.0
    seed: int = 0
    image_field: str = "file_name"  # or "camera_file_name": train on camera images (the paper's transfer setting)
    hflip: bool = True
    scale_jitter: tuple[float, float] = (0.8, 1.25)
    shuffle_prompt: bool = True  # a new class order in the caption per batch, so detection does not rely on order
    val_max_images: int = 150  # validation subset (seeded) scored after every epoch
    val_score_thr: float = 0.05
    threads: int = 0  # 0: all cores

    def validate(self) -> TrainConfig:
        self.model.validate()
        for name in ("epochs", "batch_size"):
            if getattr(self, name) < 1:
                raise UsageError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(self, name)}")
        if self.threads < 0:
            raise UsageError(f"--threads must be 0 (all cores) or more, got {self.threads}")
        if self.patience < 1:
            raise UsageError(f"--patience must be at least 1, got {self.patience}")
        if not self.lr > 0:
            raise UsageError(f"--lr must be positive, got {self.lr}")
        if self.image_field not in IMAGE_FIELDS:
            raise UsageError(f"--image-field {self.image_field!r} is not one of {list(IMAGE_FIELDS)}")
        if self.image_field == "camera_file_name" and self.model.input_encoding == "hha":
            raise UsageError("--input hha is computed from depth maps; it cannot train on camera images")
        lo, hi = self.scale_jitter
        if not 0 < lo <= hi:
            raise UsageError(f"scale jitter {self.scale_jitter} needs 0 < low <= high")
        return self


def default_train_threads(processes: int = 1) -> int:
    """Torch threads per training process when `--threads 0`: the cores this process may use, shared among the
    run's processes, and 1 on machines with at most 2 cores (measured in docs/detector.md: there one thread per
    process beats two, which wait on each other whenever another program takes a core)."""
    cores = machine_cores()
    if cores <= 2:
        return 1
    return max(1, cores // max(1, processes))


def to_dict(cfg: Any) -> dict[str, Any]:
    """A config as plain JSON-ready values (tuples become lists)."""
    return dataclasses.asdict(cfg)


def model_config_from_dict(data: dict[str, Any]) -> ModelConfig:
    return _build(ModelConfig, data)


def train_config_from_dict(data: dict[str, Any]) -> TrainConfig:
    data = dict(data)
    model = model_config_from_dict(data.pop("model", {}))
    return _build(TrainConfig, {**data, "model": model})


def _build(cls: type, data: dict[str, Any]) -> Any:
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise UsageError(f"{cls.__name__}: unknown settings {unknown}")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    return cls(**values)
