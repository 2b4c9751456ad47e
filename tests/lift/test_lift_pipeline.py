"""lift end to end on a synthetic dataset: oracle 2D boxes give 3D boxes near the ground truth; the file is valid."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pointglip_data.evaluate3d import load_results
from pointglip_data.lift import LiftConfig, lift_dataset
from pointglip_data.lift.priors import detection_name
from pointglip_data.nuscenes import open_dataset
from pointglip_data.nuscenes.detection import CATEGORY_TO_DETECTION as DETECTION_MAPPING


def val_tokens(data) -> list[str]:
    return list(dict.fromkeys(im["sample_token"] for im in data.coco_val["images"]))


def match_rate(data, results, max_dist: float = 2.0) -> tuple[float, float]:
    """Fraction of the converted (seen) ground-truth boxes with a same-class prediction within max_dist (BEV), and
    the median centre distance of those matches."""
    reader = open_dataset(data.root, data.version)
    seen = {a["sample_annotation_token"] for a in data.coco_val["annotations"]}
    found, dists = [], []
    for token in val_tokens(data):
        ann = reader.annotations(token)
        preds = results["results"][token]
        for i, tok in enumerate(ann.tokens):
            if tok not in seen:
                continue
            cls = DETECTION_MAPPING[ann.category_names[i]]
            p = np.array([b["translation"][:2] for b in preds if b["detection_name"] == cls]).reshape(-1, 2)
            d = np.hypot(*(p - ann.translation[i, :2]).T) if len(p) else np.array([np.inf])
            found.append(d.min() <= max_dist)
            if d.min() <= max_dist:
                dists.append(d.min())
    return float(np.mean(found)), float(np.median(dists))


@pytest.fixture(scope="module")
def oracle_result(lift_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("oracle") / "boxes3d.json"
    summary = lift_dataset(lift_data.root, lift_data.version, lift_data.convert, lift_data.oracle, out)
    return summary, json.loads(out.read_text()), out


def test_oracle_lift_finds_the_ground_truth(lift_data, oracle_result):
    summary, results, out = oracle_result
    tokens = val_tokens(lift_data)
    checked = load_results(out, sample_tokens=tokens)  # evaluate3d's validator: every val sample, nothing else
    assert len(checked) == summary["boxes"] > 0
    assert summary["detections"] == len(lift_data.coco_val["annotations"])
    assert summary["splits"] == ["val"]
    assert "train" in summary["size_priors"]["source"]  # priors from the training COCO, never from val
    rate, median = match_rate(lift_data, results)
    assert rate >= 0.75, rate
    assert median < 0.6, median


def test_scores_and_extension_fields(oracle_result):
    _, results, _ = oracle_result
    boxes = [b for v in results["results"].values() for b in v]
    for b in boxes:
        ext = b["pointglip"]
        assert b["detection_score"] == pytest.approx(ext["score_2d"] * ext["quality"])
        assert 0 <= ext["quality"] <= 1
        assert b["velocity"] == [0.0, 0.0] or np.hypot(*b["velocity"]) <= LiftConfig().max_speed
        assert abs(np.linalg.norm(b["rotation"]) - 1) < 1e-9
    assert any(not b["pointglip"]["from_prior"] and b["pointglip"]["num_points"] > 0 for b in boxes)
    assert results["meta"]["use_lidar"] is True and results["meta"]["use_camera"] is False


@pytest.mark.parametrize(
    "config",
    [
        LiftConfig(ground_removal=False),
        LiftConfig(clustering=False),
        LiftConfig(size_priors=False),
        LiftConfig(merge=False),
        LiftConfig(method="baseline"),
        LiftConfig(fit_criterion="area", velocity=False),
    ],
    ids=["no-ground", "no-cluster", "no-priors", "no-merge", "baseline", "area-fit"],
)
def test_ablations_write_valid_files(lift_data, tmp_path, config):
    out = tmp_path / "b.json"
    summary = lift_dataset(lift_data.root, lift_data.version, lift_data.convert, lift_data.oracle, out, config)
    load_results(out, sample_tokens=val_tokens(lift_data))
    if not config.merge:
        assert summary["merged"] == 0
    rate, _ = match_rate(lift_data, json.loads(out.read_text()), max_dist=4.0)
    assert rate > 0.3, rate


def test_merge_removes_cross_camera_duplicates(lift_data, oracle_result, tmp_path):
    summary, _, _ = oracle_result
    out = tmp_path / "nomerge.json"
    plain = lift_dataset(
        lift_data.root, lift_data.version, lift_data.convert, lift_data.oracle, out, LiftConfig(merge=False)
    )
    assert plain["boxes"] == summary["boxes"] + summary["merged"]
    # objects cut by two cameras appear twice in the COCO (one box per camera): the merge keeps one of each
    ann = lift_data.coco_val["annotations"]
    twice = len(ann) - len({a["sample_annotation_token"] for a in ann})
    assert summary["merged"] >= 0.5 * twice


def test_cap_workers_and_determinism(lift_data, oracle_result, tmp_path):
    _, _, out1 = oracle_result
    out2 = tmp_path / "w2.json"
    lift_dataset(lift_data.root, lift_data.version, lift_data.convert, lift_data.oracle, out2, workers=2)
    assert out2.read_bytes() == out1.read_bytes()
    out3 = tmp_path / "cap.json"
    s = lift_dataset(
        lift_data.root, lift_data.version, lift_data.convert, lift_data.oracle, out3, LiftConfig(max_boxes=3)
    )
    counts = [len(v) for v in json.loads(out3.read_text())["results"].values()]
    assert max(counts) <= 3 and s["capped"] > 0
    assert s["boxes"] + s["capped"] + s["merged"] + s["no_box"] == s["detections"]


def test_open_vocabulary_names_and_priors_file(lift_data, tmp_path):
    dets = json.loads(lift_data.oracle.read_text())[:20]
    for d in dets[:5]:
        d["category_id"] = 99
        d["category_name"] = "stroller"
    (tmp_path / "d.json").write_text(json.dumps(dets))
    priors = {"stroller": [0.6, 1.0, 1.1], "car": [1.9, 4.5, 1.6], "pedestrian": [0.7, 0.7, 1.8]}
    (tmp_path / "p.json").write_text(json.dumps(priors))
    out = tmp_path / "ov.json"
    s = lift_dataset(
        lift_data.root, lift_data.version, lift_data.convert, tmp_path / "d.json", out, size_priors=tmp_path / "p.json"
    )
    obj = json.loads(out.read_text())
    ext = [b for v in obj.get("open_vocabulary_results", {}).values() for b in v]
    assert s["open_vocabulary_boxes"] == len(ext) > 0
    assert {b["detection_name"] for b in ext} == {"stroller"}
    assert all(b["attribute_name"] == "" for b in ext)
    assert s["size_priors"]["source"].endswith("p.json")
    load_results(out, sample_tokens=val_tokens(lift_data))


def test_class_names():
    assert detection_name("car", "vehicle.car") == "car"
    assert detection_name("traffic cone", "traffic_cone") == "traffic_cone"
    assert detection_name("child", "human.pedestrian.child") == "pedestrian"
    assert detection_name("stroller", "human.pedestrian.stroller") == "stroller"
    assert detection_name("lorry") == "lorry"


def test_velocity_follows_moving_objects(lift_data, oracle_result):
    """Against the devkit-rule ground-truth velocity, on keyframes with an earlier sweep (a scene's first has none:
    [0, 0] there, by the documented rule): moving objects get a velocity of the right direction and roughly the
    right speed more often than not; most parked ones stay below 1 m/s (measured: 5 of 7 moving right, 10 of 17
    parked slow; the centroid of a parked object moves with the faces each sweep sees, see docs/lift.md)."""
    from pointglip_data.evaluate3d import load_ground_truth, resolve_split

    _, results, _ = oracle_result
    reader = open_dataset(lift_data.root, lift_data.version)
    gt = load_ground_truth(reader, resolve_split(reader, "synth_val"))
    good = moving = still = slow = 0
    for s, token in enumerate(gt.sample_tokens):
        preds = [b for b in results["results"].get(token, []) if not b["pointglip"]["from_prior"]]
        if not preds or not reader.keyframe(token).lidar.prev:
            if preds:  # no earlier sweep: every velocity is [0, 0]
                assert all(b["velocity"] == [0.0, 0.0] for b in preds)
            continue
        p = np.array([b["translation"][:2] for b in preds])
        v = np.array([b["velocity"] for b in preds])
        for i in np.flatnonzero(gt.box_sample == s):
            if not np.isfinite(gt.velocity[i]).all():
                continue
            d = np.hypot(*(p - gt.translation[i, :2]).T)
            j = int(d.argmin())
            if d[j] > 1.0:
                continue
            speed = np.hypot(*gt.velocity[i])
            if speed > 3.0:
                moving += 1
                cos = v[j] @ gt.velocity[i] / (np.hypot(*v[j]) * speed + 1e-9)
                good += bool(cos > 0.8 and 0.5 * speed < np.hypot(*v[j]) < 1.5 * speed)
            elif speed < 0.1:
                still += 1
                slow += bool(np.hypot(*v[j]) < 1.0)
    assert moving >= 5 and still >= 5, (moving, still)
    assert good / moving > 0.5, (good, moving)
    assert slow / still > 0.5, (slow, still)
