"""The COCO layer's two read paths agree: a file decoded straight into typed columns (msgspec) gives the same arrays
as the same content parsed into Python objects and scanned, and files the fast path cannot take still load."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pointglip_data.coco import CocoDataset, load_dataset, load_results
from pointglip_data.errors import CocoFormatError


def _coco(seed: int = 0, images: int = 40) -> dict:
    rng = np.random.default_rng(seed)
    ids = rng.permutation(np.arange(1, 10 * images))[:images].tolist()  # unordered, non-contiguous
    cats = [{"id": 7, "name": "truck", "extra": [1, 2]}, {"id": 2, "name": "car"}, {"id": 5, "name": "cone"}]
    anns = []
    for k, image_id in enumerate(ids):
        for _ in range(int(rng.integers(0, 4))):
            w, h = (float(v) for v in rng.uniform(0, 50, 2).round(2))
            anns.append(
                {
                    "id": int(1000 - len(anns)),
                    "image_id": image_id,
                    "category_id": int(rng.choice([7, 2, 5])),
                    "bbox": [float(rng.uniform(0, 500)), int(rng.integers(0, 300)), w, h],
                    "area": w * h,
                    "iscrowd": int(rng.random() < 0.1),
                    "note": {"k": k},
                }
            )
    return {
        "info": {"description": "test"},
        "images": [{"id": i, "file_name": f"{i}.png", "width": 640, "height": 480, "tag": "x"} for i in ids],
        "annotations": anns,
        "categories": cats,
    }


def _same(a: CocoDataset, b: CocoDataset) -> None:
    for field in (
        "image_ids",
        "image_file_index",
        "category_ids",
        "category_file_index",
        "ann_ids",
        "ann_image_index",
        "ann_category_index",
        "boxes_xywh",
        "areas",
        "iscrowd",
    ):
        x, y = getattr(a, field), getattr(b, field)
        assert x.dtype == y.dtype and np.array_equal(x, y), field
    assert a.category_names == b.category_names


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_typed_and_scanned_paths_give_the_same_dataset(tmp_path, monkeypatch, seed):
    from pointglip_data.coco import dataset as module

    data = _coco(seed)
    path = tmp_path / "gt.json"
    path.write_text(json.dumps(data))
    slow = load_dataset(data)
    with monkeypatch.context() as m:
        m.setattr(module, "_validate", lambda _: pytest.fail("a valid file took the scanning path"))
        fast = load_dataset(path)
    _same(fast, slow)
    assert fast.category_ids.tolist() == [2, 5, 7] and fast.category_names == ("car", "cone", "truck")
    assert np.all(np.diff(fast.image_ids) > 0)
    kept = load_dataset(path, keep_records=True)
    assert kept.raw == data and kept.sha256 is not None
    lazy = load_dataset(path, keep_records="lazy")
    assert lazy.raw is None and lazy.data == path.read_bytes() and lazy.sha256 == kept.sha256


def test_a_valid_file_the_typed_decoder_refuses_still_loads(tmp_path):
    data = _coco(3)
    data["annotations"][0]["depth"] = math.nan  # an extra field with a token only Python's json writes
    path = tmp_path / "gt.json"
    path.write_text(json.dumps(data))
    _same(load_dataset(path), load_dataset(data))


def test_fewshot_records_read_lazily_equal_the_parsed_ones(tmp_path):
    from pointglip_data.fewshot import load_coco

    data = _coco(4)
    path = tmp_path / "gt.json"
    path.write_text(json.dumps(data))
    lazy, parsed = load_coco(path), load_coco(data, name="gt.json")
    assert list(lazy.image_records) == list(parsed.image_records)
    assert list(lazy.ann_records) == list(parsed.ann_records)
    assert lazy.cat_records == parsed.cat_records and lazy.dataset["info"] == data["info"]
    assert lazy.image_records[3] is lazy.image_records[3]  # parsed once, then kept
    assert [r["id"] for r in lazy.image_records] == sorted(im["id"] for im in data["images"])


def test_results_typed_and_scanned_paths_agree(tmp_path):
    data = _coco(5)
    gt = load_dataset(data)
    rng = np.random.default_rng(0)
    results = [
        {
            "image_id": a["image_id"],
            "category_id": a["category_id"],
            "bbox": a["bbox"],
            "score": float(rng.random()),
        }
        for a in data["annotations"]
    ]
    path = tmp_path / "dets.json"
    path.write_text(json.dumps(results))
    from pointglip_data.coco import results as module

    slow = load_results(results, gt)
    with pytest.MonkeyPatch.context() as m:
        m.setattr(module, "_from_columns", lambda *a, **k: pytest.fail("valid results took the scanning path"))
        fast = load_results(path, gt)
    for field in ("image_index", "category_index", "boxes_xywh", "scores"):
        assert np.array_equal(getattr(fast, field), getattr(slow, field)), field
    floats = [{**r, "image_id": float(r["image_id"])} for r in results]  # as numpy-minded tools write ids
    path.write_text(json.dumps(floats))
    assert np.array_equal(load_results(path, gt).image_index, slow.image_index)


def test_booleans_are_never_ids_in_memory_either():
    data = _coco(6)
    data["images"][2]["id"] = True
    with pytest.raises(CocoFormatError, match=r"^ground truth: images\[2\]\.id: True is a boolean, not a number$"):
        load_dataset(data)
    gt = load_dataset(_coco(6))
    columns = {
        "image_id": np.array([gt.image_ids[0]]),
        "category_id": np.array([True]),
        "bbox": np.array([[0.0, 0, 1, 1]]),
        "score": np.array([0.5]),
    }
    with pytest.raises(CocoFormatError, match=r"results\[0\]\.category_id: a column of booleans, not numbers"):
        load_results(columns, gt)
