"""boxes.parquet (integer class ids, camera order and class names in the metadata) and boxes2d.parquet, the flat
one-box-per-row table, read with pyarrow, DuckDB and the docs' query."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from pointglip_data.convert import load_box_tensors
from pointglip_data.convert.tensors import describe_schema
from pointglip_data.io.schema import validate
from pointglip_data.nuscenes import CAMERAS


def test_box_tensors_store_integer_class_ids_and_name_cameras_and_classes(converted):
    out, manifest = converted
    schema = pq.read_schema(out / "boxes.parquet")
    assert str(schema.field("class_ids3d").type.value_type) == "int32"
    assert str(schema.field("class_ids2d").type.value_type.value_type) == "int32"
    meta = describe_schema(out / "boxes.parquet")["metadata"]
    assert meta["cameras"].split(",") == list(CAMERAS)
    assert json.loads(meta["class_names"]) == [c["name"] for c in manifest["categories"]]
    t = load_box_tensors(out / "boxes.parquet")
    assert t.cameras == tuple(CAMERAS) and t.class_names[19] == "traffic cone"
    assert t.class_ids2d.dtype == np.int32 and (t.class_ids2d[t.mask2d] >= 1).all()
    assert (t.class_ids2d[~t.mask2d] == 0).all()


def test_boxes2d_table_is_the_coco_annotations_one_per_row(converted):
    out, manifest = converted
    validate(describe_schema(out / "boxes2d.parquet"), "boxes2d_table")
    rows = pq.read_table(out / "boxes2d.parquet").to_pylist()
    coco = json.loads((out / "coco_all.json").read_text())
    images = {im["id"]: im for im in coco["images"]}
    assert len(rows) == len(coco["annotations"]) == manifest["counts"]["all"]["annotations"]
    names = {c["id"]: c["name"] for c in coco["categories"]}
    for row, a in zip(rows, coco["annotations"]):
        im = images[a["image_id"]]
        assert (row["sample_token"], row["camera"]) == (im["sample_token"], im["camera"])
        assert row["class_id"] == a["category_id"] and row["class_name"] == names[a["category_id"]]
        x, y, w, h = a["bbox"]
        assert [row["x_min"], row["y_min"], row["x_max"], row["y_max"]] == pytest.approx([x, y, x + w, y + h])
        assert row["visibility"] == a["visibility"] and row["depth"] == a["depth"]
        assert row["sample_annotation_token"] == a["sample_annotation_token"] and row["split"] == "all"
    assert manifest["files"]["boxes2d_table"] == "boxes2d.parquet"


def test_boxes2d_table_answers_a_duckdb_query(converted):
    duckdb = pytest.importorskip("duckdb", reason="duckdb is in the test extra")
    out, manifest = converted
    path = str(out / "boxes2d.parquet")
    # the query docs/convert.md shows
    got = duckdb.sql(
        f"SELECT class_name, camera, count(*) AS boxes, round(avg(depth), 1) AS mean_depth_m "
        f"FROM '{path}' WHERE visibility >= 0.5 GROUP BY ALL ORDER BY boxes DESC, class_name, camera"
    ).fetchall()
    rows = [r for r in pq.read_table(path).to_pylist() if r["visibility"] >= 0.5]
    expected: dict[tuple[str, str], list[float]] = {}
    for r in rows:
        expected.setdefault((r["class_name"], r["camera"]), []).append(r["depth"])
    assert {(c, cam): n for c, cam, n, _ in got} == {k: len(v) for k, v in expected.items()}
    assert sum(n for _, _, n, _ in got) == len(rows) > 0
