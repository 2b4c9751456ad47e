"""convert's outputs: COCO files pycocotools loads, schemas, tensors, sparse = PNG, manifest counts."""

from __future__ import annotations

import json

import numpy as np
from pycocotools.coco import COCO

from pointglip_data.convert import decode_depth_png, load_box_tensors, load_sparse
from pointglip_data.convert.encode import quantise_depth
from pointglip_data.convert.tensors import describe_schema
from pointglip_data.io.schema import validate
from pointglip_data.nuscenes import CAMERAS


def test_coco_loads_and_validates(converted):
    out, manifest = converted
    coco = COCO(str(out / "coco_all.json"))
    data = json.loads((out / "coco_all.json").read_text())
    validate(data, "convert_coco")
    validate(manifest, "convert_manifest")
    validate(describe_schema(out / "boxes.parquet"), "box_tensors")
    assert len(coco.getImgIds()) == 6 * manifest["counts"]["all"]["keyframes"] == 12
    assert len(coco.getAnnIds()) == manifest["counts"]["all"]["annotations"] > 0
    assert [c["id"] for c in data["categories"]] == list(range(1, 24))
    assert data["categories"][19]["name"] == "traffic cone"
    for img in data["images"]:
        assert (out / img["file_name"]).is_file() and (out / img["depth_file"]).is_file()
        assert (img["width"], img["height"]) == (400, 225)
        assert abs(img["cam_intrinsic"][0][0] - 0.25 * 1266.417203046554) < 1e-6 or img["camera"] != "CAM_FRONT"
    for a in data["annotations"]:
        x, y, w, h = a["bbox"]
        assert w > 0 and h > 0 and x >= 0 and y >= 0 and x + w <= 400 + 1e-9 and y + h <= 225 + 1e-9
        assert a["visibility"] >= 0.2 and a["num_points"] >= 1


def test_depth_png_is_kitti_encoded_and_sparse_renders_it_exactly(converted):
    out, _ = converted
    data = json.loads((out / "coco_all.json").read_text())
    img = data["images"][0]
    depth = decode_depth_png((out / img["depth_file"]).read_bytes())
    assert depth.dtype == np.float32 and depth.shape == (225, 400)
    valid = depth > 0
    assert 0.01 < valid.mean() < 0.9 and depth[valid].min() >= 1.0 and depth.max() < 101
    views = load_sparse(out / "sparse" / f"{img['sample_token']}.npz")
    assert set(views) == set(CAMERAS)
    rendered = views[img["camera"]].render()
    np.testing.assert_array_equal(quantise_depth(rendered), quantise_depth(depth))
    render8 = (out / img["file_name"]).read_bytes()
    import cv2

    rgb = cv2.imdecode(np.frombuffer(render8, np.uint8), cv2.IMREAD_COLOR)
    assert rgb.shape == (225, 400, 3) and ((rgb[..., 0] > 0) == valid).all()


def test_box_tensors_round_trip_and_ghosts_never_reach_coco(converted):
    out, manifest = converted
    t = load_box_tensors(out / "boxes.parquet")
    data = json.loads((out / "coco_all.json").read_text())
    K, M = t.boxes3d.shape[:2]
    assert K == 2 and M == manifest["box_tensors"]["max_boxes"] == manifest["box_tensors"]["largest_count"]
    assert t.boxes2d.shape == (K, 6, M, 5)
    ghosts3 = t.boxes3d[~t.mask3d]
    ghosts2 = t.boxes2d[~t.mask2d]
    assert (ghosts3 == 0).all() and (ghosts2 == 0).all()
    assert (t.boxes3d[t.mask3d][:, 10] >= 1).all() and (t.boxes2d[t.mask2d][:, 4] >= 1).all()
    # every real 2D box is a COCO annotation and vice versa; no ghost row became one
    assert t.num_boxes2d.sum() == len(data["annotations"])
    coco_boxes = sorted(
        tuple(
            round(v, 6)
            for v in (
                a["bbox"][0],
                a["bbox"][1],
                a["bbox"][0] + a["bbox"][2],
                a["bbox"][1] + a["bbox"][3],
                a["category_id"],
            )
        )
        for a in data["annotations"]
    )
    tensor_boxes = sorted(tuple(round(float(v), 6) for v in row) for row in t.boxes2d[t.mask2d])
    assert coco_boxes == tensor_boxes
    assert not any(a["category_id"] == 0 or a["area"] <= 0 for a in data["annotations"])


def test_manifest_counts_match_files(converted):
    out, manifest = converted
    data = json.loads((out / "coco_all.json").read_text())
    per_class = manifest["counts"]["all"]["per_class"]
    names = {c["id"]: c["name"] for c in data["categories"]}
    direct = {}
    for a in data["annotations"]:
        direct[names[a["category_id"]]] = direct.get(names[a["category_id"]], 0) + 1
    assert {k: v for k, v in per_class.items() if v} == direct
    assert all(k["status"] == "done" for k in manifest["keyframes"].values())
    assert manifest["culling"]["kept"] == len(data["annotations"])
