"""Loading a Hugging Face model folder offline, with one-line errors for folders that hold no (or another) model."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pointglip_data.detector.records import Detections
from pointglip_data.errors import ModelError, require
from pointglip_data.io.jsonio import read_json

WEIGHT_FILES = (
    "model.safetensors",
    "model.safetensors.index.json",
    "pytorch_model.bin",
    "pytorch_model.bin.index.json",
)


def load_hf_folder(weights: str | Path, model_type: str, model_class: str, device: str | None) -> tuple[Any, Any, Any]:
    """(model in eval mode on `device`, its processor, torch device) from a saved folder; never touches the network.

    The folder must hold `config.json` of `model_type`, weights, and the processor files (`save_pretrained` of the
    model and of its processor into one folder).
    """
    from pointglip_data.detector.text import hf_quiet, quiet_transformers

    torch = require("torch", "detector")
    transformers = quiet_transformers()
    folder = Path(weights)
    if not folder.is_dir():
        raise ModelError(f"{folder}: --weights must be a folder holding a saved model")
    if not (folder / "config.json").is_file() or not any((folder / f).is_file() for f in WEIGHT_FILES):
        raise ModelError(
            f"{folder}: no model in this folder (needs config.json and model.safetensors "
            "or pytorch_model.bin, as save_pretrained writes)"
        )
    config = read_json(folder / "config.json", error=ModelError, what="model config")
    found = config.get("model_type") if isinstance(config, dict) else None
    if found != model_type:
        raise ModelError(f"{folder}: holds a {found!r} model, but this backend needs {model_type!r}")
    dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    try:
        with hf_quiet():
            model = getattr(transformers, model_class).from_pretrained(str(folder), local_files_only=True)
            processor = transformers.AutoProcessor.from_pretrained(str(folder), local_files_only=True)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ModelError(
            f"{folder}: cannot load the {model_type} model or its processor offline "
            f"({type(exc).__name__}: {str(exc).splitlines()[0][:160]})"
        ) from None
    return model.to(dev).eval(), processor, dev


def query_candidates(boxes_xyxy: Any, scores: Any) -> Any:
    """(Q, 4) query boxes in image pixels and (Q, C) class scores -> `Detections` of every (query, class) pair."""
    torch = require("torch", "detector")
    q, c = scores.shape
    boxes = boxes_xyxy[:, None, :].expand(q, c, 4).reshape(-1, 4)
    labels = torch.arange(c, device=scores.device).repeat(q)
    return Detections(
        boxes.double().cpu().numpy(), scores.reshape(-1).double().cpu().numpy(), labels.cpu().numpy().astype(np.int64)
    )
