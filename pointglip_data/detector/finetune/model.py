"""The trained side of fine-tuning: freezing, GLIP-style prompt tuning, optimiser groups, and HF run folders.

A run's `best/` and `last/` are `save_pretrained` folders of the model and its processor, plus `pointglip.json`
(classes, input encoding, epoch, validation AP50) and, for prompt tuning, `prompt_offset.safetensors`; so
`pointglip detect --backend hf-grounding-dino --weights RUN/best` runs them and reads the same inputs back.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pointglip_data import __version__
from pointglip_data.detector.prompt import normalize_name
from pointglip_data.detector.text import hf_quiet
from pointglip_data.errors import ModelError, OutputError, require
from pointglip_data.io.jsonio import read_json, write_json

torch = require("torch", "detector")
nn = torch.nn

RECORD_FILE = "pointglip.json"
RECORD_FORMAT = "pointglip-hf-finetune"
OFFSET_FILE = "prompt_offset.safetensors"
BACKBONE_PREFIX = "model.backbone."
TEXT_PREFIX = "model.text_backbone."


# The transformers classes of Grounding DINO's family (same modules, labels and loss), by config model_type.
GROUNDING_DINO_CLASSES = {
    "grounding-dino": "GroundingDinoForObjectDetection",
    "mm-grounding-dino": "MMGroundingDinoForObjectDetection",  # MM-Grounding-DINO (mmdetection's, O365/GoldG/...)
}


def load_grounding_dino(folder: str | Path, device: str | None) -> tuple[Any, Any, Any]:
    """(model, processor, device) of a Grounding DINO or MM-Grounding-DINO folder, offline (`hf_common`); a folder of
    another architecture raises ModelError naming what it holds."""
    from pointglip_data.detector.backends.hf_common import load_hf_folder

    path = Path(folder) / "config.json"
    found = None
    if path.is_file():
        doc = read_json(path, error=ModelError, what="model config")
        found = doc.get("model_type") if isinstance(doc, dict) else None
    model_type = found if found in GROUNDING_DINO_CLASSES else "grounding-dino"
    return load_hf_folder(folder, model_type, GROUNDING_DINO_CLASSES[model_type], device)


class PromptOffset(nn.Module):
    """GLIP's prompt tuning: a learned (T, d_model) offset, zero at the start, added to the prompt's token features
    where they enter the fusion encoder (the output of Grounding DINO's `text_projection`), for one fixed caption."""

    def __init__(self, n_tokens: int, dim: int, names: tuple[str, ...]) -> None:
        super().__init__()
        self.offset = nn.Parameter(torch.zeros(n_tokens, dim))
        self.names = tuple(normalize_name(n) for n in names)
        self._handle = None

    def attach(self, model: Any) -> PromptOffset:
        """Add the offset to `model.model.text_projection`'s output from now on."""

        def hook(module, args, output):
            t = output.shape[1]
            if t != self.offset.shape[0]:
                raise ModelError(
                    f"prompt-tuned for a {self.offset.shape[0]}-token caption, given {t} tokens; prompt {self.names}"
                )
            return output + self.offset.to(output.dtype)

        self._handle = model.model.text_projection.register_forward_hook(hook)
        return self


def set_trainable(model: Any, freeze: tuple[str, ...], tune: str) -> None:
    """requires_grad per part: `tune="prompt"` freezes every weight; `freeze` names parts kept fixed."""
    for name, p in model.named_parameters():
        frozen = tune == "prompt"
        frozen |= "backbone" in freeze and name.startswith(BACKBONE_PREFIX)
        frozen |= "text" in freeze and name.startswith(TEXT_PREFIX)
        p.requires_grad_(not frozen)


def param_groups(model: Any, prompt: PromptOffset | None, cfg: Any) -> list[dict[str, Any]]:
    """AdamW groups: backbone (lr_backbone), text encoder (lr_text), the rest (lr), the prompt offset (lr_prompt);
    weight decay on all weights but the offset (the recipe's), each group named for the logs."""
    parts: dict[str, list] = {"backbone": [], "text": [], "rest": []}
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        key = "backbone" if name.startswith(BACKBONE_PREFIX) else "text" if name.startswith(TEXT_PREFIX) else "rest"
        parts[key].append(p)
    lrs = {"backbone": cfg.lr_backbone, "text": cfg.lr_text, "rest": cfg.lr}
    groups = [
        {"name": k, "params": v, "lr": lrs[k], "base_lr": lrs[k], "weight_decay": cfg.weight_decay}
        for k, v in parts.items()
        if v
    ]
    if prompt is not None:
        groups.append(
            {
                "name": "prompt",
                "params": [prompt.offset],
                "lr": cfg.lr_prompt,
                "base_lr": cfg.lr_prompt,
                "weight_decay": 0.0,
            }
        )
    return groups


@dataclass(frozen=True)
class FinetuneRecord:
    """What `detect` needs besides the HF files: the input encoding and, if prompt-tuned, the tuned class order."""

    input_encoding: str
    classes: tuple[str, ...]
    prompt_names: tuple[str, ...] | None


def read_record(folder: str | Path) -> FinetuneRecord | None:
    """The fine-tuning record of an HF folder, or None for a folder that was not written by `pointglip train`."""
    path = Path(folder) / RECORD_FILE
    if not path.is_file():
        return None
    doc = read_json(path, error=ModelError, what="fine-tuning record")
    if not isinstance(doc, dict) or doc.get("format") != RECORD_FORMAT or doc.get("format_version") != 1:
        raise ModelError(f"{path}: not a pointglip fine-tuning record (format {RECORD_FORMAT} version 1)")
    tuned = doc.get("prompt_tuning")
    return FinetuneRecord(
        str(doc.get("input_encoding", "rendering")),
        tuple(doc.get("classes", ())),
        tuple(tuned["names"]) if tuned else None,
    )


def load_prompt_offset(folder: str | Path, model: Any) -> PromptOffset | None:
    """Attach the saved prompt offset of a prompt-tuned folder to `model` (None where the folder has none)."""
    record = read_record(folder)
    if record is None or record.prompt_names is None:
        return None
    from safetensors.torch import load_file

    path = Path(folder) / OFFSET_FILE
    try:
        offset = load_file(str(path))["offset"]
    except (OSError, KeyError, RuntimeError) as exc:
        raise ModelError(f"{path}: cannot read the prompt offset ({type(exc).__name__})") from None
    prompt = PromptOffset(offset.shape[0], offset.shape[1], record.prompt_names)
    with torch.no_grad():
        prompt.offset.copy_(offset)
    return prompt.to(next(model.parameters()).device).attach(model)


def save_folder(
    target: Path,
    model: Any,
    processor: Any,
    record: dict[str, Any],
    prompt: PromptOffset | None,
    extra: dict[str, Any] | None = None,
) -> None:
    """Write a complete HF folder to a temporary name beside `target`, then swap it in (never half a folder)."""
    from safetensors.torch import save_file

    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{target.name}.", dir=target.parent))
    except OSError as exc:
        raise OutputError(f"{target.parent}: cannot write output here ({exc.strerror or exc})") from exc
    try:
        with hf_quiet():  # no "Writing model shards" bars on stderr
            model.save_pretrained(str(tmp), safe_serialization=True)
            processor.save_pretrained(str(tmp))
        doc = {"format": RECORD_FORMAT, "format_version": 1, "toolkit_version": __version__, **record}
        doc["prompt_tuning"] = {"names": list(prompt.names), "file": OFFSET_FILE} if prompt is not None else None
        write_json(tmp / RECORD_FILE, doc)
        if prompt is not None:
            save_file({"offset": prompt.offset.detach().cpu().contiguous()}, str(tmp / OFFSET_FILE))
        for name, payload in (extra or {}).items():
            torch.save(payload, tmp / name)
        old = target.with_name(f".old-{target.name}")
        if old.exists():
            shutil.rmtree(old)
        if target.exists():
            os.replace(target, old)
        os.replace(tmp, target)
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        with contextlib.suppress(OSError):
            shutil.rmtree(tmp)
        raise


def trainable_snapshot(model: Any) -> dict[str, Any]:
    """name -> detached copy of every parameter (for tests and checks of what training changed)."""
    return {n: p.detach().clone() for n, p in model.named_parameters()}
