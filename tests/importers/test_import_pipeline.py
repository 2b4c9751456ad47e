"""The pipeline on imported real sweeps: import -> convert -> lift -> evaluate3d on the Argoverse 2 and KITTI
fixtures, convert's 2D boxes against KITTI's own label_2 boxes, and `--cameras` on nuScenes-layout data."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from pointglip_data.convert import ConvertConfig, convert_dataset
from pointglip_data.convert.tensors import load_box_tensors
from pointglip_data.evaluate3d import evaluate3d
from pointglip_data.lift import lift_dataset
from pointglip_data.nuscenes import CAMERAS, open_dataset
from pointglip_data.nuscenes.cameras import choose_cameras, rig_cameras
from pointglip_data.synth.categories import CATEGORY_BY_NAME
from tests.importers.conftest import KITTI_FIXTURE

# nuScenes' per-class mean sizes (w, l, h): the lift's priors on data without a training split of its own
PRIOR_CATEGORY = {
    "car": "vehicle.car", "truck": "vehicle.truck", "bus": "vehicle.bus.rigid", "trailer": "vehicle.trailer",
    "construction_vehicle": "vehicle.construction", "pedestrian": "human.pedestrian.adult",
    "motorcycle": "vehicle.motorcycle", "bicycle": "vehicle.bicycle", "traffic_cone": "movable_object.trafficcone",
    "barrier": "movable_object.barrier",
}  # fmt: skip


def nuscenes_priors(path: Path) -> Path:
    path.write_text(json.dumps({k: list(CATEGORY_BY_NAME[v].size_wlh) for k, v in PRIOR_CATEGORY.items()}))
    return path


def oracle(coco_path: Path, out: Path) -> Path:
    coco = json.loads(coco_path.read_text())
    dets = [
        {"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"], "score": 1.0}
        for a in coco["annotations"]
    ]
    out.write_text(json.dumps(dets))
    return out


def test_rig_cameras():
    six = list(CAMERAS)
    assert rig_cameras(["LIDAR_TOP", *reversed(six)], ["lidar"] + ["camera"] * 6) == CAMERAS
    assert rig_cameras(["LIDAR_TOP", "B", "A", "RADAR"], ["lidar", "camera", "camera", "radar"]) == ("B", "A")
    assert choose_cameras(("A", "B", "C"), ["C", "A"]) == ("C", "A")
    assert choose_cameras(("A", "B"), None) == ("A", "B")
    with pytest.raises(ValueError, match="'X' is not a camera"):
        choose_cameras(("A", "B"), ["X"])


@pytest.mark.slow
@pytest.mark.parametrize(
    "which,version,split,cameras,min_map",
    [("av2", "v1.0-av2", "av2_val", 9, 0.25), ("kitti", "v1.0-kitti", "kitti_training", 1, 0.15)],
)
def test_import_convert_lift_evaluate3d(which, version, split, cameras, min_map, request, tmp_path):
    root = request.getfixturevalue(f"{which}_root")
    reader = open_dataset(root, version)
    conv = tmp_path / "conv"
    manifest = convert_dataset(root, version, conv, ConvertConfig(scale=0.5, classes="detection"))
    assert manifest["cameras"] == list(reader.cameras) and len(reader.cameras) == cameras
    assert manifest["counts"][split]["images"] == cameras * len(reader.sample_tokens)
    tensors = load_box_tensors(conv / "boxes.parquet")
    assert tensors.cameras == reader.cameras and tensors.boxes2d.shape[1] == cameras
    dets = oracle(conv / f"coco_{split}.json", tmp_path / "dets.json")
    out = tmp_path / "boxes3d.json"
    summary = lift_dataset(root, version, conv, dets, out, size_priors=nuscenes_priors(tmp_path / "priors.json"))
    assert summary["boxes"] > 0
    boxes = json.loads(out.read_text())["results"]
    cams = {b["pointglip"]["camera"] for bs in boxes.values() for b in bs if "pointglip" in b}
    assert cams <= set(reader.cameras)
    s = evaluate3d(root, version, out, split).summary()
    # the oracle lift on real sweeps: measured 0.36 (AV2) and 0.23 (KITTI), see docs/lift.md
    assert s["mean_ap"] > min_map, s["mean_ap"]


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    x0, y0 = np.maximum(a[:, None, 0], b[None, :, 0]), np.maximum(a[:, None, 1], b[None, :, 1])
    x1, y1 = np.minimum(a[:, None, 2], b[None, :, 2]), np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area = lambda z: (z[:, 2] - z[:, 0]) * (z[:, 3] - z[:, 1])
    return inter / (area(a)[:, None] + area(b)[None] - inter)


@pytest.mark.slow
def test_kitti_2d_boxes_match_label_2(kitti_root, tmp_path):
    """Convert's 2D boxes (the projected 3D boxes, full resolution) against KITTI's annotated image_2 boxes: IoU >=
    0.9 for the rigid objects (cars, the cyclist), and the same vertical extent (1.5 px) for all. Pedestrians' KITTI
    boxes are tighter across than their 3D box's projection (arms and legs do not fill the cuboid)."""
    conv = tmp_path / "conv"
    convert_dataset(kitti_root, "v1.0-kitti", conv, ConvertConfig(scale=1.0, min_visibility=0.0))
    coco = json.loads((conv / "coco_kitti_training.json").read_text())
    lines = (KITTI_FIXTURE / "training" / "label_2" / "004139.txt").read_text().splitlines()
    labels = [ln.split() for ln in lines if ln.split() and ln.split()[0] != "DontCare"]
    ours = np.array([a["bbox"] for a in coco["annotations"]], dtype=float)
    ours[:, 2:] += ours[:, :2]
    theirs = np.array([[float(v) for v in lab[4:8]] for lab in labels])
    assert len(ours) == len(theirs) == 22
    iou = _iou(theirs, ours)
    match = iou.argmax(axis=1)
    assert sorted(match.tolist()) == list(range(22))
    best = iou.max(axis=1)
    rigid = np.array([lab[0] in ("Car", "Cyclist") and float(lab[1]) < 0.1 for lab in labels])
    assert rigid.sum() == 6 and (best[rigid] >= 0.9).all(), best[rigid]
    np.testing.assert_allclose(ours[match][:, [1, 3]], theirs[:, [1, 3]], atol=1.5)


def test_cameras_option_on_nuscenes_layout(tiny_synth, tmp_path, cli):
    conv = tmp_path / "conv"
    res = cli("convert", tiny_synth, "--out", conv, "--scale", "0.25", "--cameras", "CAM_BACK,CAM_FRONT", "--quiet")
    assert res.code == 0, res.err
    manifest = json.loads((conv / "manifest.json").read_text())
    assert manifest["cameras"] == ["CAM_BACK", "CAM_FRONT"] and manifest["settings"]["cameras"] == "CAM_BACK,CAM_FRONT"
    coco = json.loads((conv / "coco_train.json").read_text())
    assert {im["camera"] for im in coco["images"]} == {"CAM_BACK", "CAM_FRONT"}
    assert sorted(p.name for p in (conv / "depth").iterdir()) == ["CAM_BACK", "CAM_FRONT"]
    assert load_box_tensors(conv / "boxes.parquet").cameras == ("CAM_BACK", "CAM_FRONT")
    # lift follows the folder's cameras (their indices are into the manifest's list, not nuScenes' six)
    dets = oracle(conv / "coco_train.json", tmp_path / "dets.json")
    out = tmp_path / "boxes3d.json"
    lift_dataset(
        tiny_synth, "v1.0-synth", conv, dets, out, split="train", size_priors=nuscenes_priors(tmp_path / "p.json")
    )
    lifted = [b for bs in json.loads(out.read_text())["results"].values() for b in bs]
    assert lifted and {b["pointglip"]["camera"] for b in lifted} == {"CAM_BACK", "CAM_FRONT"}
    res = cli("convert", tiny_synth, "--out", tmp_path / "c2", "--cameras", "CAM_FRONT,CAM_TOP")
    assert res.code == 2 and "'CAM_TOP' is not a camera" in res.err
    # without --cameras the manifest is as it always was: no cameras key, no cameras setting
    res = cli("convert", tiny_synth, "--out", tmp_path / "c3", "--scale", "0.25", "--quiet")
    manifest = json.loads((tmp_path / "c3" / "manifest.json").read_text())
    assert "cameras" not in manifest and "cameras" not in manifest["settings"]


def test_preview_of_another_rig(av2_root, tmp_path, cli):
    """preview lays the 9 AV2 cameras out 3 to a row, the portrait front camera padded to its row's height."""
    conv = tmp_path / "conv"
    convert_dataset(av2_root, "v1.0-av2", conv, ConvertConfig(scale=0.25, interp_points=0))
    token = next(iter(json.loads((conv / "manifest.json").read_text())["keyframes"]))
    res = cli("preview", conv, "--sample", token, "--out", tmp_path / "p.png", "--no-camera", "--json")
    assert res.code == 0, res.err
    info = json.loads(res.out)
    assert info["cameras"] == list(open_dataset(av2_root, "v1.0-av2").cameras)
    img = cv2.imread(str(tmp_path / "p.png"))
    assert img is not None and img.shape[1] >= 3 * 387  # three 0.25-scale tiles side by side
