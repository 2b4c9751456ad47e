"""The 8-bit image a detector reads, made on the fly where a conversion wrote none (--renderings none, --format sparse).

A COCO image of `convert` without `file_name` names its 16-bit depth PNG (`depth_file`) or its keyframe's sparse
file (`sparse_file`, this image's points under its `camera`). `image_source` turns such a record into a path a
reader can open: the depth PNG, or OUT/sparse/<token>.npz/<CAMERA> (a member of the .npz). `read_rendering(path)`
gives the same pixels the converter writes as the rendering: `render_depth` of the map the 16-bit PNG holds, with
the rendering settings the file records.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from pointglip_data.convert.encode import (
    DEPTH_SCALE,
    RENDER_KEY,
    quantise_depth,
    render_depth,
    rendering_from_depth_png,
)
from pointglip_data.convert.png import SIGNATURE, read_text
from pointglip_data.convert.sparse import read_meta, sparse_view
from pointglip_data.errors import UsageError


def image_source(record: dict[str, Any]) -> str | None:
    """A file name to read a convert COCO image from when it has no `file_name`: its depth PNG, else its sparse
    file's member for its camera; None for other records."""
    if not isinstance(record, dict):
        return None
    if isinstance(record.get("depth_file"), str):
        return record["depth_file"]
    if isinstance(record.get("sparse_file"), str) and isinstance(record.get("camera"), str):
        return f"{record['sparse_file']}/{record['camera']}"
    return None


def with_image_sources(records: list, field: str) -> list:
    """`records` with `field` ("file_name" only) filled in from `image_source` where it is missing."""
    if field != "file_name":
        return records
    return [
        {**r, field: image_source(r)} if isinstance(r, dict) and field not in r and image_source(r) else r
        for r in records
    ]


def _sparse_member(path: Path) -> tuple[Path, str] | None:
    parent = Path(path).parent
    return (parent, Path(path).name) if parent.suffix == ".npz" and parent.is_file() else None


def source_exists(path: Path) -> bool:
    """Whether `path` names a file, or a camera of an existing sparse file."""
    return Path(path).is_file() or _sparse_member(path) is not None


def check_sparse_sources(paths: list[Path]) -> None:
    """Open each sparse file named by a member path among `paths` once (its zip directory and meta) and check it
    holds the cameras asked of it: UsageError naming the file for a truncated, foreign or camera-less one, before a
    long run reaches it. Other paths are left alone."""
    wanted: dict[Path, list[str]] = {}
    for path in paths:
        member = _sparse_member(path)
        if member is not None:
            wanted.setdefault(member[0], []).append(member[1])
    for npz, cameras in wanted.items():
        held = read_meta(npz)["cameras"]
        missing = [c for c in cameras if c not in held]
        if missing:
            raise UsageError(
                f"{npz}: no camera {missing[0]} in this sparse depth file (it holds {', '.join(held) or 'none'})"
            )


def read_rendering(path: Path) -> np.ndarray | None:
    """(H, W, 3) uint8 BGR rendering of a convert depth PNG or sparse member at `path`; None for any other file
    (read it as an image)."""
    member = _sparse_member(path)
    if member is not None:
        npz, camera = member
        view = sparse_view(npz, camera)  # UsageError naming the file for a broken one, or one without `camera`
        settings = read_meta(npz).get("rendering") or {}
        depth = quantise_depth(view.render()).astype(np.float32) / DEPTH_SCALE
        return render_depth(
            depth,
            settings.get("image_mode", "inverse"),
            settings.get("render_min_depth", 2.0),
            settings.get("render_max_depth", 80.0),
        )
    p = Path(path)
    if p.suffix.lower() != ".png":
        return None
    try:
        with p.open("rb") as f:
            head = f.read(512)
    except OSError:
        return None
    # 16-bit greyscale with our tEXt entry (IHDR: bit depth at byte 24, colour type at 25)
    if not head.startswith(SIGNATURE) or head[24:26] != b"\x10\x00" or RENDER_KEY not in read_text(head):
        return None
    try:
        return rendering_from_depth_png(p.read_bytes())
    except (OSError, ValueError, KeyError, TypeError) as exc:  # truncated, or its recorded settings are not ours
        raise UsageError(f"{p}: not a readable 16-bit depth PNG ({type(exc).__name__}: {exc})") from None


def rendering_settings(data: bytes) -> dict[str, Any] | None:
    """The rendering settings a depth PNG records, or None."""
    text = read_text(data)
    return json.loads(text[RENDER_KEY]) if RENDER_KEY in text else None
