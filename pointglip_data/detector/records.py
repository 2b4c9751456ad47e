"""Leaf records shared by the detector's modules (data, depthgeom, infer, baselines, backends).

This module imports nothing from the rest of the detector, so every other module can import it at top level
without a cycle: `CocoImage` (one image of a COCO file), `Detections` (one image's candidate boxes) and
`read_image_rgb` (the one image decoder), and `DetectorBackend`, the protocol every backend (built-in model,
Hugging Face adapters, baselines) implements so that `infer.detect` runs them all the same way.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from pointglip_data.errors import UsageError
from pointglip_data.io.images import read_image


@dataclass(frozen=True)
class CocoImage:
    """One image of a COCO file: its id, path on disk (resolved), size in pixels, and where the record has them
    (convert writes both) its 16-bit depth map (`depth_file`) and camera intrinsic (`cam_intrinsic`, 3x3)."""

    id: int
    path: Path
    width: int
    height: int
    depth_path: Path | None = None
    intrinsic: tuple[tuple[float, ...], ...] | None = None


@dataclass(frozen=True)
class Detections:
    """Candidate boxes of one image: `boxes_xyxy` (N, 4) float64 original-image pixels, `scores` (N,) in [0, 1],
    `labels` (N,) int64 index into the prompt's names."""

    boxes_xyxy: np.ndarray
    scores: np.ndarray
    labels: np.ndarray


def read_image_rgb(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB; a grey or 16-bit file is converted; an unreadable one raises UsageError. A conversion's
    16-bit depth PNG or sparse file member is rendered as convert renders it (`convert.render.read_rendering`)."""
    from pointglip_data.convert.render import read_rendering

    img = read_rendering(path)
    if img is None:
        img = read_image(path)  # without OpenCV's own warning line: the error below names the file
    if img is None:
        raise UsageError(f"{path}: cannot read image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


@runtime_checkable
class DetectorBackend(Protocol):
    """What `infer.detect` needs of a backend: a name, the prompt names it can score, and candidates per image."""

    name: str  # the --backend value, e.g. "builtin", "hf-grounding-dino", "depth-blob"
    class_names: list[str] | None  # the closed set a checkpoint was trained on; None for open vocabulary

    def known_names(self, names: list[str]) -> list[str]:
        """The subset of `names` this backend can score (all of them for open-vocabulary backends)."""
        ...

    def predict(self, images: list[CocoImage], names: list[str]) -> list[Detections]:
        """Candidate boxes per image (image pixels, labels index `names`), before thresholds and NMS."""
        ...
