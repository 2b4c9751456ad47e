"""Depth geometry (gap closing, height above the road, HHA input) and the two baselines."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("torch")

from pointglip_data.detector.baselines import DepthBlobBaseline, RandomBoxesBaseline, depth_blobs
from pointglip_data.detector.data import CocoImage, load_coco
from pointglip_data.detector.depthgeom import fill_row_gaps, hha_image, lift
from pointglip_data.errors import UsageError
from pointglip_data.io.schema import validate

K = np.array([[200.0, 0, 160], [0, 200.0, 90], [0, 0, 1]])
CAM_HEIGHT = 1.6


def road_scene(boxes_m):
    """(180, 320) depth of a flat road seen from 1.6 m, with upright boxes (x_left, x_right, z, height) in metres,
    and the boxes' pixel extents (xyxy)."""
    h, w = 180, 320
    v = np.arange(h)[:, None].repeat(w, 1).astype(float)
    u = np.arange(w)[None, :].repeat(h, 0).astype(float)
    with np.errstate(divide="ignore"):
        depth = np.where(v > K[1, 2] + 2, K[1, 1] * CAM_HEIGHT / (v - K[1, 2]), 0.0)
    depth[depth > 60] = 0
    truth = []
    for x0, x1, z, hgt in boxes_m:
        u0, u1 = K[0, 2] + K[0, 0] * x0 / z, K[0, 2] + K[0, 0] * x1 / z
        v1 = K[1, 2] + K[1, 1] * CAM_HEIGHT / z
        v0 = K[1, 2] + K[1, 1] * (CAM_HEIGHT - hgt) / z
        m = (u >= u0) & (u < u1) & (v >= v0) & (v < v1)
        depth[m] = z
        truth.append([u0, v0, u1, v1])
    return depth, np.array(truth)


def iou(a, b):
    lt, rb = np.maximum(a[:2], b[:2]), np.minimum(a[2:], b[2:])
    inter = np.prod(np.clip(rb - lt, 0, None))
    return inter / (np.prod(a[2:] - a[:2]) + np.prod(b[2:] - b[:2]) - inter)


def test_fill_row_gaps_closes_small_gaps_on_one_surface_only():
    col = np.array([10.0, 0, 0, 11.0, 0, 30.0, 0, 0, 0, 0, 0, 0, 31.0])[:, None]
    out = fill_row_gaps(col, max_gap=3)[:, 0]
    np.testing.assert_allclose(out[:4], [10, 10 + 1 / 3, 10 + 2 / 3, 11])
    assert out[4] == 0  # 11 m -> 30 m is a jump between surfaces
    assert (out[6:12] == 0).all()  # six rows are more than max_gap


def test_lift_finds_the_camera_height_and_objects_above_the_road():
    depth, truth = road_scene([(-1.0, 1.0, 10.0, 1.5)])
    lifted = lift(depth, K)
    assert lifted.cam_height == pytest.approx(CAM_HEIGHT, rel=1e-6)
    x0, y0, x1, y1 = truth[0].round().astype(int)
    obj = lifted.above[y0 + 1 : y1 - 1, x0 + 1 : x1 - 1]
    assert obj.min() > -1e-6 and obj.max() <= 1.5 + 1e-6
    road = lifted.above[150:, :][depth[150:, :] > 0]
    assert np.abs(road).max() < 1e-6
    assert lift(np.zeros((180, 320)), K) is None


def test_depth_blobs_box_each_object_and_skip_the_road():
    depth, truth = road_scene([(-3.0, -1.0, 12.0, 1.6), (1.5, 2.2, 8.0, 1.8), (-0.2, 0.2, 20.0, 0.8)])
    # Lidar-like row gaps: one row in three has no return.
    depth[::3] = 0
    boxes, scores = depth_blobs(depth, K)
    assert len(boxes) == 3 and (scores > 0.5).all()
    # Pixel rounding costs the 4 x 8 px one some IoU.
    for t, floor in zip(truth, (0.8, 0.8, 0.6)):
        assert max(iou(t, b) for b in boxes) > floor


def test_random_boxes_are_seeded_per_image_and_follow_the_size_prior(toy_data):
    coco = load_coco(toy_data.val, toy_data.root)
    base = RandomBoxesBaseline(seed=3, train_json=str(toy_data.train))
    a = base.predict(list(coco.images[:2]), ["car", "truck"])
    b = base.predict([coco.images[1]], ["car", "truck"])
    np.testing.assert_array_equal(a[1].boxes_xyxy, b[0].boxes_xyxy)
    im = coco.images[0]
    d = a[0]
    assert len(d.scores) == 40 and set(d.labels.tolist()) == {0, 1}
    assert (d.boxes_xyxy[:, :2] >= 0).all() and (d.boxes_xyxy[:, 2] <= im.width).all()
    widths = d.boxes_xyxy[:, 2] - d.boxes_xyxy[:, 0]
    train = json.loads(toy_data.train.read_text())
    prior = {round(a["bbox"][2], 6) for a in train["annotations"]}
    assert all(round(w, 6) in prior for w in widths)  # sizes drawn from the training boxes (same image size)
    other = RandomBoxesBaseline(seed=4, train_json=str(toy_data.train)).predict([im], ["car"])[0]
    assert not np.array_equal(other.boxes_xyxy, d.boxes_xyxy[:20])


def test_baselines_through_detect(cli, toy_data, tmp_path):
    for backend in ("depth-blob", "random-boxes"):
        out = tmp_path / f"{backend}.json"
        res = cli(
            "detect",
            "--backend",
            backend,
            "--images",
            toy_data.val,
            "--out",
            out,
            "--size-prior",
            toy_data.train,
            "--quiet",
        )
        assert res.code == 0, res.err
        results = json.loads(out.read_text())
        validate(results, "detections")
        assert results
    blobs = json.loads((tmp_path / "depth-blob.json").read_text())
    per_class = {}
    for r in blobs:
        per_class.setdefault(r["category_id"], []).append((r["image_id"], tuple(r["bbox"])))
    firsts = sorted(per_class.values(), key=len)
    assert len(set(map(len, firsts))) == 1  # class-agnostic: each blob once per class


def test_hha_input_channels(toy_data):
    coco = load_coco(toy_data.val, toy_data.root)
    im = coco.images[0]
    hha = hha_image(im)
    assert hha.shape == (im.height, im.width, 3) and hha.dtype == np.uint8
    assert hha[:, :, 1].max() > 100  # something stands above the road
    bare = CocoImage(im.id, im.path, im.width, im.height)
    with pytest.raises(UsageError, match="needs 'depth_file' and 'cam_intrinsic'"):
        hha_image(bare)
    blobs = DepthBlobBaseline().predict([im], ["car"])[0]
    assert len(blobs.scores) >= 1
