"""Writing a SplitsResult: one COCO file per split, val.json for a sampled hold-out, then splits_manifest.json.

Everything is serialised before the first byte is written, existing outputs are refused without `overwrite`, and
each file goes through an atomic rename; the manifest is written last, so a folder with a manifest is complete.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from pathlib import Path

from pointglip_data.errors import OutputError
from pointglip_data.fewshot.splits import MANIFEST_FORMAT, SplitsResult
from pointglip_data.io.atomic import atomic_write_bytes
from pointglip_data.io.jsonio import dumps_json

MANIFEST_NAME = "splits_manifest.json"
VALIDATION_NAME = "val.json"


def write_splits(result: SplitsResult, out_dir: str | os.PathLike[str], *, overwrite: bool = False) -> dict:
    """Write every file of `result` into `out_dir`; returns the manifest as written.

    Raises OutputError (nothing written) when an output file exists and `overwrite` is false. With `overwrite`,
    split files listed by an earlier manifest in `out_dir` that this run does not make are removed, so the folder
    always matches its manifest.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: --out must be a folder, found a file")
    payloads: dict[str, bytes] = {s.file_name: dumps_json(s.coco) for s in result.splits}
    if result.validation is not None:
        payloads[VALIDATION_NAME] = dumps_json(result.validation)
    hashes = {name: hashlib.sha256(data).hexdigest() for name, data in payloads.items()}
    manifest = result.manifest(hashes)
    manifest_bytes = dumps_json(manifest)

    targets = [*payloads, MANIFEST_NAME]
    existing = [name for name in targets if (out / name).exists()]
    if existing and not overwrite:
        raise OutputError(
            f"{out}: {len(existing)} output file(s) already exist (first: {existing[0]}); pass --overwrite to replace them"
        )
    stale = _stale_files(out, set(targets)) if overwrite else []
    for name, data in payloads.items():
        atomic_write_bytes(out / name, data)
    for path in stale:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
    atomic_write_bytes(out / MANIFEST_NAME, manifest_bytes)
    return manifest


def _stale_files(out: Path, keep: set[str]) -> list[Path]:
    """Files an earlier manifest in `out` lists that this run will not rewrite (only plain names inside `out`)."""
    path = out / MANIFEST_NAME
    if not path.is_file():
        return []
    import orjson

    try:
        old = orjson.loads(path.read_bytes())
    except (OSError, orjson.JSONDecodeError):
        return []
    if not isinstance(old, dict) or old.get("format") != MANIFEST_FORMAT:
        return []
    names = [s.get("file") for s in old.get("splits", []) if isinstance(s, dict)]
    validation = old.get("validation")
    if isinstance(validation, dict) and validation.get("mode") == "sampled":
        names.append(VALIDATION_NAME)
    return [
        out / n
        for n in names
        if isinstance(n, str) and n not in keep and Path(n).name == n and n.endswith(".json") and (out / n).is_file()
    ]
