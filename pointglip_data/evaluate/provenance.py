"""What produced a results file: the sidecar `<results>.meta.json` that `detect` writes beside a COCO results list.

The results file stays a plain pycocotools results list; everything else (backend, checkpoint or weights, prompt,
the prompted classes, detection settings) goes in the sidecar, schema `detections_meta`. The sidecar holds the
results file's SHA-256, so a results file replaced by other means is never described by a stale sidecar.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pointglip_data import __version__
from pointglip_data.errors import CocoFormatError
from pointglip_data.io.jsonio import read_json, write_json

META_FORMAT = "pointglip-detections-meta"
META_VERSION = 1
META_SUFFIX = ".meta.json"
SCHEMA = "detections_meta"


def sidecar_path(results: str | os.PathLike[str]) -> Path:
    """`dets.json` -> `dets.json.meta.json` (the suffix is appended, so any results name maps to one sidecar)."""
    p = Path(results)
    return p.with_name(p.name + META_SUFFIX)


def file_sha256(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def make_provenance(
    results: str | os.PathLike[str],
    *,
    backend: str,
    classes: Sequence[tuple[str, int]],
    num_detections: int,
    images: str | os.PathLike[str] | None = None,
    num_images: int | None = None,
    checkpoint: str | os.PathLike[str] | None = None,
    weights: str | os.PathLike[str] | None = None,
    prompt: str | None = None,
    settings: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The sidecar's content for an already written results file (its SHA-256 is taken from the file).

    classes: the prompted (name, category_id) pairs, in prompt order; prompt: the text given to --prompt (None when
    the classes came from the checkpoint or the COCO file).
    """
    return {
        "format": META_FORMAT,
        "version": META_VERSION,
        "toolkit_version": __version__,
        "results": Path(results).name,
        "results_sha256": file_sha256(results),
        "num_detections": int(num_detections),
        "backend": backend,
        "checkpoint": None if checkpoint is None else str(checkpoint),
        "weights": None if weights is None else str(weights),
        "prompt": prompt,
        "classes": [{"name": str(n), "category_id": int(c)} for n, c in classes],
        "images": None if images is None else str(images),
        "num_images": None if num_images is None else int(num_images),
        "settings": dict(settings or {}),
    }


def write_provenance(results: str | os.PathLike[str], **fields: Any) -> Path:
    """Write `<results>.meta.json` (atomically, schema-checked) for an already written results file; returns it.

    Keyword arguments are those of `make_provenance`.
    """
    from pointglip_data.io.schema import validate

    data = make_provenance(results, **fields)
    validate(data, SCHEMA)
    path = sidecar_path(results)
    write_json(path, data)
    return path


def read_provenance(results: str | os.PathLike[str]) -> tuple[dict[str, Any] | None, str | None]:
    """(sidecar content, None) for a results file with a matching sidecar; (None, why) otherwise.

    `why` is None when there is simply no sidecar, and a one-line reason when one exists but is unusable (malformed,
    or written for other bytes than the results file now holds).
    """
    from pointglip_data.io.schema import validate

    path = sidecar_path(results)
    if not path.is_file():
        return None, None
    try:
        data = read_json(path, error=CocoFormatError, what="results sidecar")
        validate(data, SCHEMA)
    except Exception as exc:  # noqa: BLE001 - any unreadable sidecar is ignored with its reason
        return None, f"{path}: ignored, not a readable detect record ({_first_line(exc)})"
    if data["results_sha256"] != file_sha256(results):
        return None, f"{path}: ignored, it describes other results than {results} now holds"
    return data, None


def describe(meta: dict[str, Any]) -> str:
    """One line: 'builtin detector, checkpoint run/best.pt, prompt "car. truck"' (for tables and report.md)."""
    parts = [f"{meta['backend']} backend"]
    if meta.get("checkpoint"):
        parts.append(f"checkpoint {meta['checkpoint']}")
    if meta.get("weights"):
        parts.append(f"weights {meta['weights']}")
    parts.append(f'prompt "{meta["prompt"]}"' if meta.get("prompt") else "classes " + ", ".join(prompted_names(meta)))
    return ", ".join(parts)


def prompted_names(meta: dict[str, Any]) -> list[str]:
    """The prompted class names, in prompt order."""
    return [c["name"] for c in meta["classes"]]


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def inputs_provenance(
    ground_truth: str | os.PathLike[str] | None, results: str | os.PathLike[str] | None
) -> tuple[dict[str, Any], list[str]]:
    """(the report's `provenance` block, notes): the SHA-256 of each input file and detect's record of the results.

    Pass None for an input that is not a file (a dict, a list, arrays). notes: one line per sidecar that exists but
    was ignored (see `read_provenance`).
    """
    notes: list[str] = []
    detect = None
    if results is not None and Path(results).is_file():
        detect, why = read_provenance(results)
        if why:
            notes.append(why)

    def sha(path: str | os.PathLike[str] | None) -> str | None:
        return file_sha256(path) if path is not None and Path(path).is_file() else None

    block = {
        "ground_truth_sha256": sha(ground_truth),
        "results_sha256": detect["results_sha256"] if detect else sha(results),
        "detect": detect,
    }
    return block, notes
