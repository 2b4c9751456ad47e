"""`pointglip evaluate` end to end: a convert-style COCO file and a plain COCO file from elsewhere, the report folder
(schema-valid report.json, report.md, PNG plots), --json, determinism, and the Python entry points."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from evaluate_reference import assert_identical, pycocotools_eval
from pycocotools.coco import COCO

from pointglip_data.evaluate import (
    CocoDetections,
    EvalReport,
    evaluate,
    load_detections,
    load_ground_truth,
    write_report,
)
from pointglip_data.evaluate.synthetic import SyntheticSpec, make_case
from pointglip_data.io.schema import validate

CAMERAS = ("CAM_FRONT", "CAM_FRONT_LEFT", "CAM_FRONT_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")
CLASSES = (
    ("car", "vehicle.car"),
    ("pedestrian", "human.pedestrian.adult"),
    ("traffic cone", "movable_object.trafficcone"),
)


def convert_style_coco(rng: np.random.Generator, num_keyframes: int = 4) -> tuple[dict, list[dict]]:
    """A COCO file shaped like convert's coco_val.json (extra image and annotation fields) and detections on it."""
    gt, results = make_case(
        SyntheticSpec(
            num_images=num_keyframes * len(CAMERAS),
            num_categories=len(CLASSES),
            gt_per_image=6,
            dets_per_image=25,
            crowd=0.0,
        ),
        rng,
    )
    for img in gt["images"]:
        k, cam = divmod(img["id"] - 1, len(CAMERAS))
        img.update(
            file_name=f"images/{CAMERAS[cam]}/{k:04d}.jpg",
            sample_token=f"sample{k:04d}",
            sample_data_token=f"sd{img['id']:05d}",
            camera=CAMERAS[cam],
            timestamp=1532402927647951 + k,
            cam_intrinsic=[[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]],
        )
    for ann in gt["annotations"]:
        ann["area"] = ann["bbox"][2] * ann["bbox"][3]
        ann.update(
            sample_annotation_token=f"ann{ann['id']:05d}",
            instance_token=f"inst{ann['id'] % 7}",
            visibility=int(rng.integers(1, 5)),
            num_points=int(rng.integers(0, 300)),
            depth=float(rng.uniform(2, 60)),
            box3d={"center": [1.0, 2.0, 20.0], "size_wlh": [1.9, 4.6, 1.7], "rotation": [1, 0, 0, 0]},
        )
    gt["categories"] = [
        {"id": i + 1, "name": name, "raw_name": raw, "supercategory": raw.split(".")[0]}
        for i, (name, raw) in enumerate(CLASSES)
    ]
    return gt, results


def plain_coco_file() -> tuple[dict, list[dict]]:
    """A plain COCO file as other tools write it: info, licenses, polygon and RLE segmentations, a crowd region."""
    gt = {
        "info": {"description": "hand-made", "version": "1.0", "year": 2024},
        "licenses": [{"id": 1, "name": "CC BY 4.0", "url": "https://creativecommons.org/licenses/by/4.0/"}],
        "images": [
            {"id": 397133, "width": 640, "height": 427, "file_name": "000000397133.jpg", "license": 1},
            {"id": 37777, "width": 352, "height": 230, "file_name": "000000037777.jpg", "license": 1},
            {"id": 252219, "width": 640, "height": 428, "file_name": "000000252219.jpg", "license": 1},
        ],
        "categories": [
            {"supercategory": "person", "id": 1, "name": "person"},
            {"supercategory": "vehicle", "id": 3, "name": "car"},
            {"supercategory": "kitchen", "id": 44, "name": "bottle"},
        ],
        "annotations": [
            {
                "id": 1768,
                "image_id": 397133,
                "category_id": 1,
                "bbox": [388.66, 69.92, 109.41, 277.62],
                "area": 17376.91885,
                "iscrowd": 0,
                "segmentation": [[390.0, 70.0, 498.0, 70.0, 498.0, 347.0, 390.0, 347.0]],
            },
            {
                "id": 1769,
                "image_id": 397133,
                "category_id": 44,
                "bbox": [217.62, 240.54, 38.99, 57.75],
                "area": 1481.3806,
                "iscrowd": 0,
                "segmentation": [[218.0, 241.0, 256.0, 241.0, 256.0, 298.0]],
            },
            {
                "id": 900100397133,
                "image_id": 397133,
                "category_id": 1,
                "bbox": [0.0, 262.0, 62.0, 137.0],
                "area": 5000.0,
                "iscrowd": 1,
                "segmentation": {"counts": [262, 137, 290], "size": [427, 640]},
            },
            {
                "id": 2001,
                "image_id": 37777,
                "category_id": 3,
                "bbox": [102.49, 118.47, 7.9, 17.31],
                "area": 120.0,
                "iscrowd": 0,
                "segmentation": [[102.0, 118.0, 110.0, 118.0, 110.0, 136.0]],
            },
            {
                "id": 2002,
                "image_id": 37777,
                "category_id": 3,
                "bbox": [180.0, 101.0, 60.0, 40.0],
                "area": 2300.5,
                "iscrowd": 0,
                "segmentation": [[180.0, 101.0, 240.0, 101.0, 240.0, 141.0]],
            },
        ],
    }
    results = [
        {"image_id": 397133, "category_id": 1, "bbox": [390.1, 71.0, 108.0, 275.5], "score": 0.981},
        {"image_id": 397133, "category_id": 1, "bbox": [5.0, 270.0, 40.0, 100.0], "score": 0.77},
        {"image_id": 397133, "category_id": 1, "bbox": [300.0, 60.0, 90.0, 250.0], "score": 0.52},
        {"image_id": 397133, "category_id": 44, "bbox": [219.0, 238.0, 37.0, 60.0], "score": 0.645},
        {"image_id": 37777, "category_id": 3, "bbox": [101.0, 117.0, 9.0, 18.0], "score": 0.88},
        {"image_id": 37777, "category_id": 3, "bbox": [175.0, 100.0, 70.0, 45.0], "score": 0.35},
        {"image_id": 252219, "category_id": 3, "bbox": [10.0, 10.0, 50.0, 50.0], "score": 0.6},
        {"image_id": 252219, "category_id": 1, "bbox": [100.0, 200.0, 30.0, 90.0], "score": 0.41},
    ]
    return gt, results


def _write(path: Path, obj) -> Path:
    path.write_text(json.dumps(obj))
    return path


def _check_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None and image.shape[0] > 100 and image.shape[1] > 100
    assert image.std() > 5  # something is drawn


def test_evaluate_cli_on_a_convert_style_coco_file(cli, tmp_path) -> None:
    gt, results = convert_style_coco(np.random.default_rng(0))
    gt_path, res_path = _write(tmp_path / "coco_val.json", gt), _write(tmp_path / "dets.json", results)
    out = tmp_path / "report"
    r = cli("evaluate", "--gt", gt_path, "--results", res_path, "--out", out)
    assert r.code == 0, r.err
    for needle in ("AP @[IoU=0.50:0.95 | area=all | maxDets=100]", "per class", "traffic cone", "pedestrian"):
        assert needle in r.out
    report = json.loads((out / "report.json").read_text())
    validate(report, "report")
    ref = pycocotools_on_files(gt_path, res_path)
    np.testing.assert_allclose(list(report["summary"].values()), ref.stats, rtol=0, atol=1e-12)
    names = [c["name"] for c in report["categories"]]
    assert names == ["car", "pedestrian", "traffic cone"]
    md = (out / "report.md").read_text()
    assert "| traffic cone | 3 |" in md and "![AP per category](plots/ap_per_class.png)" in md
    _check_png(out / "plots" / "pr_curves.png")
    _check_png(out / "plots" / "ap_per_class.png")
    assert not list(out.rglob(".tmp-*"))

    r = cli("evaluate", "--gt", gt_path, "--results", res_path, "--categories", "traffic cone,1", "--json")
    assert r.code == 0
    subset = json.loads(r.out)
    validate(subset, "report")
    assert [c["name"] for c in subset["categories"]] == ["car", "traffic cone"]
    assert subset["settings"]["category_ids"] == [1, 3]


def pycocotools_on_files(gt_path: Path, res_path: Path):
    """pycocotools' COCO(path) and loadRes(path) on the very files, as a user would run it."""
    import contextlib
    import io

    from pycocotools.cocoeval import COCOeval

    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(gt_path))
        e = COCOeval(gt, gt.loadRes(str(res_path)), "bbox")
        e.evaluate()
        e.accumulate()
        e.summarize()
    return e


def test_evaluate_cli_on_the_coco_file_convert_writes(cli, tiny_synth, tmp_path) -> None:
    """The real thing: `convert` on the synthetic dataset, detections jittered from its boxes, then the command."""
    from pointglip_data.convert import ConvertConfig, convert_dataset

    convert_dataset(
        tiny_synth, "v1.0-synth", tmp_path / "out", ConvertConfig(scale=0.25, format="sparse"), splits=["all"]
    )
    gt_path = tmp_path / "out" / "coco_all.json"
    gt = json.loads(gt_path.read_text())
    assert gt["annotations"] and "box3d" in gt["annotations"][0] and "sample_token" in gt["images"][0]
    rng = np.random.default_rng(0)
    results = []
    for ann in gt["annotations"]:
        x, y, w, h = ann["bbox"]
        for _ in range(3):
            j = rng.normal(0, 0.1, 4) * [w, h, w, h]
            cat = ann["category_id"] if rng.random() < 0.8 else int(rng.choice([c["id"] for c in gt["categories"]]))
            results.append(
                {
                    "image_id": ann["image_id"],
                    "category_id": cat,
                    "score": round(float(rng.random()), 2),
                    "bbox": [x + j[0], y + j[1], max(w + j[2], 0.0), max(h + j[3], 0.0)],
                }
            )
    res_path = _write(tmp_path / "dets.json", results)
    r = cli("evaluate", "--gt", gt_path, "--results", res_path, "--out", tmp_path / "report")
    assert r.code == 0, r.err
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    validate(report, "report")
    e = pycocotools_on_files(gt_path, res_path)
    np.testing.assert_allclose(list(report["summary"].values()), e.stats, rtol=0, atol=1e-12)
    assert report["inputs"]["num_ground_truth"] == len(gt["annotations"])


def test_evaluate_cli_on_a_plain_coco_file(cli, tmp_path) -> None:
    gt, results = plain_coco_file()
    gt_path, res_path = _write(tmp_path / "instances_val.json", gt), _write(tmp_path / "results.json", results)
    r = cli("evaluate", "--gt", gt_path, "--results", res_path, "--json")
    assert r.code == 0, r.err
    report = json.loads(r.out)
    validate(report, "report")
    e = pycocotools_on_files(gt_path, res_path)
    np.testing.assert_allclose(list(report["summary"].values()), e.stats, rtol=0, atol=1e-12)
    precision = np.array([c["precision"] for c in report["curves"]["precision"]])  # (K, T, R)
    np.testing.assert_array_equal(precision, np.transpose(e.eval["precision"][:, :, :, 0, -1], (2, 0, 1)))
    person = next(c for c in report["categories"] if c["name"] == "person")
    assert (person["tp"], person["fp"], person["fn"]) == (1, 1, 0)  # the detection in the crowd region is ignored


def test_evaluate_report_bytes_are_deterministic(cli, tmp_path) -> None:
    gt, results = convert_style_coco(np.random.default_rng(1), num_keyframes=2)
    gt_path, res_path = _write(tmp_path / "gt.json", gt), _write(tmp_path / "dets.json", results)
    for out in ("a", "b"):
        assert cli("evaluate", "--gt", gt_path, "--results", res_path, "--out", tmp_path / out, "-q").code == 0
    for name in ("report.json", "report.md"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_evaluate_help(cli) -> None:
    r = cli("evaluate", "--help")
    assert r.code == 0
    for option in ("--gt", "--results", "--out", "--categories", "--skip-invalid", "--overwrite", "--json", "--quiet"):
        assert option in r.out
    assert "bbox: [x, y, w, h]" in r.out  # not eaten as rich markup


def test_write_report_from_python(tmp_path) -> None:
    gt, results = plain_coco_file()
    report = evaluate(gt, results)
    assert isinstance(report, EvalReport)
    files = write_report(report, tmp_path / "r", plots=False)
    assert files.plots == () and not (tmp_path / "r" / "plots").exists()
    data = json.loads(files.json.read_text())
    validate(data, "report")
    assert data["summary"]["AP"] == report.ap
    assert data["inputs"]["ground_truth"] == "ground truth" and data["inputs"]["results"] == "results"
    with pytest.raises(Exception, match="already holds a report"):
        write_report(report, tmp_path / "r")
    files = write_report(report, tmp_path / "r", overwrite=True)
    assert [p.name for p in files.plots] == ["pr_curves.png", "ap_per_class.png"]


def test_evaluate_accepts_paths_dicts_coco_objects_and_arrays(tmp_path) -> None:
    gt, results = convert_style_coco(np.random.default_rng(2), num_keyframes=2)
    expected = evaluate(gt, results)
    gt_path, res_path = _write(tmp_path / "gt.json", gt), _write(tmp_path / "dets.json", results)
    assert evaluate(gt_path, res_path).stats == expected.stats
    assert evaluate(str(gt_path), str(res_path)).stats == expected.stats
    coco = COCO()
    coco.dataset = gt
    coco.createIndex()
    assert evaluate(coco, results).stats == expected.stats
    truth = load_ground_truth(gt)
    columns = {
        "image_id": np.array([d["image_id"] for d in results]),
        "category_id": np.array([d["category_id"] for d in results]),
        "bbox": np.array([d["bbox"] for d in results]),
        "score": np.array([d["score"] for d in results]),
    }
    assert evaluate(truth, columns).stats == expected.stats
    rows = np.c_[columns["image_id"], columns["bbox"], columns["score"], columns["category_id"]]  # loadNumpyAnnotations
    assert evaluate(truth, rows).stats == expected.stats
    dets = load_detections(results, truth)
    assert isinstance(dets, CocoDetections) and evaluate(truth, dets).stats == expected.stats
    assert_identical(evaluate(truth, dets), pycocotools_eval(gt, results))


def test_evaluate_counts_on_a_hand_checked_case() -> None:
    gt = {
        "images": [{"id": 1}, {"id": 2}],
        "categories": [{"id": 1, "name": "car"}, {"id": 2, "name": "bus"}],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 1, "bbox": [0, 0, 10, 10], "area": 100, "iscrowd": 0},
            {"id": 2, "image_id": 1, "category_id": 1, "bbox": [50, 50, 10, 10], "area": 100, "iscrowd": 0},
            {"id": 3, "image_id": 2, "category_id": 2, "bbox": [0, 0, 20, 20], "area": 400, "iscrowd": 0},
            {"id": 4, "image_id": 2, "category_id": 2, "bbox": [100, 100, 50, 50], "area": 2500, "iscrowd": 1},
        ],
    }
    dets = [
        {"image_id": 1, "category_id": 1, "bbox": [0, 0, 10, 10], "score": 0.9},  # TP
        {"image_id": 1, "category_id": 1, "bbox": [1, 1, 10, 10], "score": 0.8},  # FP: duplicate of a matched box
        {"image_id": 1, "category_id": 1, "bbox": [50, 50, 10, 10], "score": 0.4},  # TP, but below score 0.5
        {"image_id": 2, "category_id": 2, "bbox": [0, 0, 20, 12], "score": 0.7},  # IoU 0.6: TP at 0.5
        {"image_id": 2, "category_id": 2, "bbox": [110, 110, 20, 20], "score": 0.95},  # inside the crowd: ignored
        {"image_id": 2, "category_id": 1, "bbox": [0, 0, 20, 20], "score": 0.6},  # wrong class: FP for car
    ]
    report = evaluate(gt, dets)
    car, bus = report.category("car"), report.category("bus")
    assert (car.counts.tp, car.counts.fp, car.counts.fn) == (1, 2, 1)
    assert (bus.counts.tp, bus.counts.fp, bus.counts.fn) == (1, 0, 0)
    assert (report.counts.tp, report.counts.fp, report.counts.fn) == (2, 2, 1)
    assert report.counts.precision == 0.5 and report.counts.recall == pytest.approx(2 / 3)
    strict = evaluate(gt, dets, count_iou=0.75, score_threshold=0.0)
    assert (strict.category("bus").counts.tp, strict.category("bus").counts.fp) == (0, 1)
    assert (strict.category("car").counts.tp, strict.category("car").counts.fn) == (2, 0)
