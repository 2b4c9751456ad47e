"""Checkpoints of the built-in detector: one torch file holding weights, optimiser state and the full config.

Read with `weights_only=True` (no pickled code runs). A file that is not a pointglip checkpoint, one written by
another format version, or one of another backend raises ModelError with one line.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any

from pointglip_data import __version__
from pointglip_data.detector.config import BUILTIN_BACKEND, CHECKPOINT_FORMAT, CHECKPOINT_VERSION
from pointglip_data.errors import ModelError, require
from pointglip_data.io.atomic import atomic_path

torch = require("torch", "detector")


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write `payload` (tensors, numbers, strings, lists, dicts) with the format header, atomically."""
    full = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "backend": BUILTIN_BACKEND,
        "toolkit_version": __version__,
        **payload,
    }
    with atomic_path(path) as tmp:
        torch.save(full, tmp)


def load_checkpoint(path: str | Path, *, backend: str = BUILTIN_BACKEND) -> dict[str, Any]:
    """Read and check a checkpoint; returns its payload dict."""
    p = Path(path)
    if p.is_dir():
        for name in ("best.pt", "last.pt"):
            if (p / name).is_file():
                p = p / name
                break
        else:
            raise ModelError(f"{path}: folder holds no checkpoint (best.pt or last.pt)")
    if not p.is_file():
        raise ModelError(f"{p}: checkpoint not found")
    if not zipfile.is_zipfile(p):
        raise ModelError(f"{p}: not a pointglip detector checkpoint (not a torch file)")
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises several types for corrupt or foreign files
        raise ModelError(
            f"{p}: cannot read checkpoint ({type(exc).__name__}: {str(exc).splitlines()[0][:120]})"
        ) from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise ModelError(f"{p}: not a pointglip detector checkpoint (no '{CHECKPOINT_FORMAT}' header)")
    version = data.get("format_version")
    if version != CHECKPOINT_VERSION:
        raise ModelError(
            f"{p}: checkpoint format version {version} (toolkit {data.get('toolkit_version')}); "
            f"this toolkit ({__version__}) reads version {CHECKPOINT_VERSION}: retrain or use a matching toolkit"
        )
    if data.get("backend") != backend:
        raise ModelError(f"{p}: checkpoint of backend {data.get('backend')!r}, but backend {backend!r} was asked for")
    return data
