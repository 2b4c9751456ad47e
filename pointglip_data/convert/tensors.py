"""Fixed-size box tensors with ghost-box padding, stored in Parquet: `write_box_tensors` / `load_box_tensors`.

boxes.parquet has one row per keyframe: `sample_token`, `num_boxes3d` (int32), `boxes3d` (M x 11 float64),
`num_boxes2d` (6 int32, camera order of nuScenes CAMERAS), `boxes2d` (6 x M x 5 float64). Rows past a count are
ghost boxes: all zeros (class id 0 never names a class). M is the same for every keyframe and both tensors.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pointglip_data.errors import OutputError
from pointglip_data.io.atomic import atomic_write_bytes

BOX3D_FIELDS = ("x", "y", "z", "w", "l", "h", "qw", "qx", "qy", "qz", "class_id")
BOX2D_FIELDS = ("x_min", "y_min", "x_max", "y_max", "class_id")


@dataclass(frozen=True, eq=False)
class BoxTensors:
    """Padded box tensors of K keyframes; ghost rows are zero and masked out."""

    sample_tokens: list[str]
    boxes3d: np.ndarray  # (K, M, 11) float64, lidar frame of each keyframe
    num_boxes3d: np.ndarray  # (K,) int32
    boxes2d: np.ndarray  # (K, 6, M, 5) float64, pixels at the output resolution
    num_boxes2d: np.ndarray  # (K, 6) int32

    @property
    def mask3d(self) -> np.ndarray:
        """(K, M) True for real boxes, False for ghosts."""
        return np.arange(self.boxes3d.shape[1])[None, :] < self.num_boxes3d[:, None]

    @property
    def mask2d(self) -> np.ndarray:
        """(K, 6, M) True for real boxes."""
        return np.arange(self.boxes2d.shape[2])[None, None, :] < self.num_boxes2d[:, :, None]


def pad_boxes(rows: list[np.ndarray], width: int, max_boxes: int) -> tuple[np.ndarray, np.ndarray]:
    """Stack variable-length (n_i, width) arrays into (len(rows), max_boxes, width) with zero ghost rows.

    Sets longer than max_boxes keep their first max_boxes rows (callers order rows nearest first); counts (n,)
    give the real rows kept.
    """
    out = np.zeros((len(rows), max_boxes, width), dtype=np.float64)
    counts = np.zeros(len(rows), dtype=np.int32)
    for i, r in enumerate(rows):
        n = min(len(r), max_boxes)
        out[i, :n] = np.asarray(r, dtype=np.float64).reshape(-1, width)[:n]
        counts[i] = n
    return out, counts


def write_box_tensors(path: str | os.PathLike[str], tensors: BoxTensors) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    K, M = tensors.boxes3d.shape[:2]
    f64 = pa.float64()
    b3 = pa.FixedSizeListArray.from_arrays(
        pa.FixedSizeListArray.from_arrays(pa.array(tensors.boxes3d.reshape(-1), f64), 11), M
    )
    b2 = pa.FixedSizeListArray.from_arrays(
        pa.FixedSizeListArray.from_arrays(
            pa.FixedSizeListArray.from_arrays(pa.array(tensors.boxes2d.reshape(-1), f64), 5), M
        ),
        6,
    )
    n2 = pa.FixedSizeListArray.from_arrays(pa.array(tensors.num_boxes2d.reshape(-1), pa.int32()), 6)
    table = pa.table(
        {
            "sample_token": pa.array(tensors.sample_tokens, pa.string()),
            "num_boxes3d": pa.array(tensors.num_boxes3d, pa.int32()),
            "boxes3d": b3,
            "num_boxes2d": n2,
            "boxes2d": b2,
        }
    )
    table = table.replace_schema_metadata(
        {"max_boxes": str(M), "boxes3d_fields": ",".join(BOX3D_FIELDS), "boxes2d_fields": ",".join(BOX2D_FIELDS)}
    )
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd")
    atomic_write_bytes(path, sink.getvalue().to_pybytes())


def load_box_tensors(path: str | os.PathLike[str]) -> BoxTensors:
    """Read boxes.parquet back into numpy arrays (the inverse of write_box_tensors)."""
    import pyarrow.parquet as pq

    p = Path(path)
    try:
        table = pq.read_table(p)
    except (OSError, ValueError) as exc:
        raise OutputError(f"{p}: not a readable box tensor file ({exc})") from None
    K = table.num_rows
    M = int((table.schema.metadata or {}).get(b"max_boxes", b"0"))

    def flat(col: str) -> np.ndarray:
        arr = table.column(col).combine_chunks()
        while hasattr(arr, "flatten"):
            arr = arr.flatten()
        return arr.to_numpy(zero_copy_only=False)

    return BoxTensors(
        sample_tokens=table.column("sample_token").to_pylist(),
        boxes3d=flat("boxes3d").reshape(K, M, 11).astype(np.float64),
        num_boxes3d=table.column("num_boxes3d").to_numpy().astype(np.int32),
        boxes2d=flat("boxes2d").reshape(K, 6, M, 5).astype(np.float64),
        num_boxes2d=flat("num_boxes2d").reshape(K, 6).astype(np.int32),
    )


def describe_schema(path: str | os.PathLike[str]) -> dict:
    """The Arrow schema of a box tensor file as JSON (field -> type string, metadata), for schemas/box_tensors."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    def name(t: pa.DataType) -> str:
        if pa.types.is_fixed_size_list(t):
            return f"fixed_size_list<{name(t.value_type)}>[{t.list_size}]"
        return str(t)

    schema = pq.read_schema(Path(path))
    meta = {k.decode(): v.decode() for k, v in (schema.metadata or {}).items() if not k.startswith(b"ARROW")}
    return {"fields": {f.name: name(f.type) for f in schema}, "metadata": meta}
