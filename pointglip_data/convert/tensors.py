"""Box tables in Parquet: padded tensors (`write_box_tensors` / `load_box_tensors`) and a flat one-box-per-row table.

boxes.parquet has one row per keyframe: `sample_token`, `num_boxes3d` (int32), `boxes3d` (M x 10 float64),
`class_ids3d` (M int32), `num_boxes2d` (C int32, the dataroot's camera order: nuScenes CAMERAS on nuScenes data),
`boxes2d` (C x M x 4 float64), `class_ids2d` (C x M int32). Rows past a count are ghost boxes: all zeros (class id 0 never names a class). M is the
same for every keyframe and both tensors. The schema metadata names the fields, the camera order and the classes.

boxes2d.parquet has one row per kept 2D box (the COCO annotations of every split, in their order) with plain
columns, for DuckDB, pandas or polars: `SELECT class_name, count(*) FROM 'boxes2d.parquet' GROUP BY 1`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pointglip_data.errors import OutputError
from pointglip_data.io.atomic import atomic_write_bytes
from pointglip_data.nuscenes.records import CAMERAS

TENSORS_FORMAT = "pointglip-box-tensors/2"

BOX3D_FIELDS = ("x", "y", "z", "w", "l", "h", "qw", "qx", "qy", "qz", "class_id")
BOX2D_FIELDS = ("x_min", "y_min", "x_max", "y_max", "class_id")


@dataclass(frozen=True, eq=False)
class BoxTensors:
    """Padded box tensors of K keyframes; ghost rows are zero and masked out.

    class_names: the class of each id (id i names class_names[i - 1]); empty when unknown.
    """

    sample_tokens: list[str]
    boxes3d: np.ndarray  # (K, M, 11) float64, lidar frame of each keyframe; column 10 the class id
    num_boxes3d: np.ndarray  # (K,) int32
    boxes2d: np.ndarray  # (K, 6, M, 5) float64, pixels at the output resolution; column 4 the class id
    num_boxes2d: np.ndarray  # (K, 6) int32
    class_names: tuple[str, ...] = ()
    cameras: tuple[str, ...] = tuple(CAMERAS)

    @property
    def mask3d(self) -> np.ndarray:
        """(K, M) True for real boxes, False for ghosts."""
        return np.arange(self.boxes3d.shape[1])[None, :] < self.num_boxes3d[:, None]

    @property
    def mask2d(self) -> np.ndarray:
        """(K, 6, M) True for real boxes."""
        return np.arange(self.boxes2d.shape[2])[None, None, :] < self.num_boxes2d[:, :, None]

    @property
    def class_ids3d(self) -> np.ndarray:
        """(K, M) int32 class ids of the 3D boxes (0 for ghosts)."""
        return self.boxes3d[..., 10].astype(np.int32)

    @property
    def class_ids2d(self) -> np.ndarray:
        """(K, 6, M) int32 class ids of the 2D boxes (0 for ghosts)."""
        return self.boxes2d[..., 4].astype(np.int32)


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
    """Write boxes.parquet (zstd): geometry as float64 lists, class ids as int32 lists, names in the metadata."""
    import pyarrow as pa

    K, M = tensors.boxes3d.shape[:2]
    C = len(tensors.cameras)

    def nested(values: np.ndarray, dtype: pa.DataType, *sizes: int) -> pa.Array:
        arr = pa.array(np.ascontiguousarray(values).reshape(-1), dtype)
        for size in reversed(sizes):
            arr = pa.FixedSizeListArray.from_arrays(arr, size)
        return arr

    table = pa.table(
        {
            "sample_token": pa.array(tensors.sample_tokens, pa.string()),
            "num_boxes3d": pa.array(tensors.num_boxes3d, pa.int32()),
            "boxes3d": nested(tensors.boxes3d[..., :10], pa.float64(), M, 10),
            "class_ids3d": nested(tensors.class_ids3d, pa.int32(), M),
            "num_boxes2d": nested(tensors.num_boxes2d, pa.int32(), C),
            "boxes2d": nested(tensors.boxes2d[..., :4], pa.float64(), C, M, 4),
            "class_ids2d": nested(tensors.class_ids2d, pa.int32(), C, M),
        }
    )
    table = table.replace_schema_metadata(
        {
            "format": TENSORS_FORMAT,
            "max_boxes": str(M),
            "boxes3d_fields": ",".join(BOX3D_FIELDS[:10]),
            "boxes2d_fields": ",".join(BOX2D_FIELDS[:4]),
            "cameras": ",".join(tensors.cameras),
            "class_names": json.dumps(list(tensors.class_names)),
        }
    )
    _write_parquet(path, table)


def load_box_tensors(path: str | os.PathLike[str]) -> BoxTensors:
    """Read boxes.parquet back into numpy arrays (the inverse of write_box_tensors; reads the first layout too,
    whose lists held the class id as an 11th / 5th float)."""
    import pyarrow.parquet as pq

    p = Path(path)
    try:
        table = pq.read_table(p)
    except (OSError, ValueError) as exc:
        raise OutputError(f"{p}: not a readable box tensor file ({exc})") from None
    meta = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items()}
    K = table.num_rows
    M = int(meta.get("max_boxes", "0"))
    cameras = tuple(meta["cameras"].split(",")) if "cameras" in meta else tuple(CAMERAS)
    C = len(cameras)

    def flat(col: str) -> np.ndarray:
        arr = table.column(col).combine_chunks()
        while hasattr(arr, "flatten"):
            arr = arr.flatten()
        return arr.to_numpy(zero_copy_only=False)

    if "class_ids3d" in table.column_names:
        boxes3d = np.concatenate(
            [flat("boxes3d").reshape(K, M, 10), flat("class_ids3d").reshape(K, M, 1)], axis=-1, dtype=np.float64
        )
        boxes2d = np.concatenate(
            [flat("boxes2d").reshape(K, C, M, 4), flat("class_ids2d").reshape(K, C, M, 1)], axis=-1, dtype=np.float64
        )
    else:
        boxes3d = flat("boxes3d").reshape(K, M, 11).astype(np.float64)
        boxes2d = flat("boxes2d").reshape(K, C, M, 5).astype(np.float64)
    return BoxTensors(
        sample_tokens=table.column("sample_token").to_pylist(),
        boxes3d=boxes3d,
        num_boxes3d=table.column("num_boxes3d").to_numpy().astype(np.int32),
        boxes2d=boxes2d,
        num_boxes2d=flat("num_boxes2d").reshape(K, C).astype(np.int32),
        class_names=tuple(json.loads(meta.get("class_names", "[]"))),
        cameras=cameras,
    )


BOXES2D_TABLE_FORMAT = "pointglip-boxes2d/1"
_BOX3D_CAM = ("cam_x", "cam_y", "cam_z", "w", "l", "h", "qw", "qx", "qy", "qz")


def write_boxes2d_table(
    path: str | os.PathLike[str],
    records: Iterable[dict[str, Any]],
    class_names: Sequence[str],
    cameras: Sequence[str] = CAMERAS,
) -> int:
    """Write boxes2d.parquet: one row per kept 2D box of the keyframe records, in record and annotation order (the
    order of the COCO annotations); returns the row count.

    Columns: sample_token, scene_name, split, camera, class_id (int32), class_name, nuscenes_category, x_min, y_min,
    x_max, y_max, area (pixels at the output resolution), visibility (estimated visible fraction), num_points
    (int32), depth (m), center_u, center_v (projected 3D centre, pixels), cam_x .. qz (the 3D box in the camera
    frame: centre, w l h, quaternion), sample_annotation_token, instance_token.
    """
    import pyarrow as pa

    rows = [(r, a) for r in records for a in r["annotations"]]
    anns = [a for _, a in rows]
    bbox = np.array([a["bbox"] for a in anns], np.float64).reshape(-1, 4)
    center = np.array([a["center_2d"] for a in anns], np.float64).reshape(-1, 2)
    box3d = np.array([a["box3d"] for a in anns], np.float64).reshape(-1, 10)
    class_id = np.array([a["category_id"] for a in anns], np.int32)
    names = np.array(list(class_names) or [""], dtype=object)

    def text(values: list[str]) -> pa.Array:
        return pa.array(values, pa.string()).dictionary_encode()  # few distinct values: small file, fast GROUP BY

    columns: dict[str, pa.Array] = {
        "sample_token": pa.array([r["sample_token"] for r, _ in rows], pa.string()),
        "scene_name": text([r["scene_name"] for r, _ in rows]),
        "split": text([r["split"] for r, _ in rows]),
        "camera": text([a["camera"] for a in anns]),
        "class_id": pa.array(class_id, pa.int32()),
        "class_name": text(names[np.clip(class_id - 1, 0, len(names) - 1)].tolist() if len(anns) else []),
        "nuscenes_category": text([a["nuscenes_category"] for a in anns]),
        "x_min": pa.array(bbox[:, 0]),
        "y_min": pa.array(bbox[:, 1]),
        "x_max": pa.array(bbox[:, 0] + bbox[:, 2]),
        "y_max": pa.array(bbox[:, 1] + bbox[:, 3]),
        "area": pa.array(bbox[:, 2] * bbox[:, 3]),
        "visibility": pa.array([float(a["visibility"]) for a in anns], pa.float64()),
        "num_points": pa.array([a["num_points"] for a in anns], pa.int32()),
        "depth": pa.array([float(a["depth"]) for a in anns], pa.float64()),
        "center_u": pa.array(center[:, 0]),
        "center_v": pa.array(center[:, 1]),
        **{name: pa.array(box3d[:, i]) for i, name in enumerate(_BOX3D_CAM)},
        "sample_annotation_token": pa.array([a["sample_annotation_token"] for a in anns], pa.string()),
        "instance_token": pa.array([a["instance_token"] for a in anns], pa.string()),
    }
    table = pa.table(columns).replace_schema_metadata(
        {"format": BOXES2D_TABLE_FORMAT, "cameras": ",".join(cameras), "class_names": json.dumps(list(class_names))}
    )
    _write_parquet(path, table)
    return table.num_rows


def _write_parquet(path: str | os.PathLike[str], table: Any) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd")
    atomic_write_bytes(path, sink.getvalue().to_pybytes())


def describe_schema(path: str | os.PathLike[str]) -> dict:
    """The Arrow schema of a box tensor file as JSON (field -> type string, metadata), for schemas/box_tensors."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    def name(t: pa.DataType) -> str:
        if pa.types.is_fixed_size_list(t):
            return f"fixed_size_list<{name(t.value_type)}>[{t.list_size}]"
        if pa.types.is_dictionary(t):
            return name(t.value_type)  # dictionary encoding is storage, not type
        return str(t)

    schema = pq.read_schema(Path(path))
    meta = {k.decode(): v.decode() for k, v in (schema.metadata or {}).items() if not k.startswith(b"ARROW")}
    return {"fields": {f.name: name(f.type) for f in schema}, "metadata": meta}
