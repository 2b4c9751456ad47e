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
TOKENIZER_FILES = ("tokenizer.json", "vocab.txt", "vocab.json", "tokenizer.model")  # fast, BERT, CLIP, sentencepiece
IMAGE_PROCESSOR_FILES = ("preprocessor_config.json", "processor_config.json")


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
    if not any((folder / f).is_file() for f in TOKENIZER_FILES):
        raise ModelError(
            f"{folder}: no tokenizer files in this folder (needs one of {', '.join(TOKENIZER_FILES)}, as the "
            "processor's save_pretrained writes beside the model)"
        )
    if not any((folder / f).is_file() for f in IMAGE_PROCESSOR_FILES):
        raise ModelError(
            f"{folder}: no image processor settings in this folder (needs {' or '.join(IMAGE_PROCESSOR_FILES)}, "
            "as the processor's save_pretrained writes)"
        )
    dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    try:
        with hf_quiet():
            processor = transformers.AutoProcessor.from_pretrained(str(folder), local_files_only=True)
    except Exception as exc:  # noqa: BLE001 - whatever transformers raises for a broken processor folder
        raise ModelError(f"{folder}: cannot load the processor (tokenizer files) offline ({_why(exc)})") from None
    try:
        with hf_quiet():
            model = getattr(transformers, model_class).from_pretrained(str(folder), local_files_only=True)
    except Exception as exc:  # noqa: BLE001 - safetensors, torch and transformers raise many kinds for bad weights
        raise ModelError(f"{folder}: {_weights_problem(exc)}") from None
    return model.to(dev).eval(), processor, dev


def _why(exc: BaseException) -> str:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return f"{type(exc).__name__}: {lines[0][:160]}" if lines else type(exc).__name__


def _weights_problem(exc: BaseException) -> str:
    text = f"{type(exc).__name__} {exc}"
    if "ignore_mismatched_sizes" in text or "size mismatch" in text:
        return "the weights do not fit config.json (tensors of other shapes: a config.json of another model size?)"
    if "Safetensor" in text or "deserializ" in text or "header" in text:
        return f"the weights file is not readable (truncated or another kind of file? {_why(exc)})"
    return f"cannot load the model's weights offline ({_why(exc)})"


def query_candidates(boxes_xyxy: Any, scores: Any) -> Any:
    """(Q, 4) query boxes in image pixels and (Q, C) class scores -> `Detections` of every (query, class) pair."""
    torch = require("torch", "detector")
    q, c = scores.shape
    boxes = boxes_xyxy[:, None, :].expand(q, c, 4).reshape(-1, 4)
    labels = torch.arange(c, device=scores.device).repeat(q)
    return Detections(
        boxes.double().cpu().numpy(), scores.reshape(-1).double().cpu().numpy(), labels.cpu().numpy().astype(np.int64)
    )
