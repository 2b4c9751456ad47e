"""lift's results file in the official devkit: `load_prediction` reads every box unchanged and `DetectionEval`
scores it, with the same mAP and NDS as evaluate3d, on a synthetic dataset and on the real fixture (mini_val)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from pointglip_data.convert import ConvertConfig, convert_dataset
from pointglip_data.evaluate3d import evaluate3d
from pointglip_data.lift import lift_dataset
from pointglip_data.synth import SynthConfig, generate

ROOT = Path(__file__).resolve().parents[2]
CHECK = Path(__file__).with_name("devkit_lift_check.py")


def devkit_python() -> str:
    exe = os.environ.get("POINTGLIP_DEVKIT_PYTHON") or str(ROOT / ".venv-devkit" / "bin" / "python")
    if not Path(exe).exists():
        pytest.skip(f"nuscenes-devkit venv not found at {exe} (run tools/setup.sh or set POINTGLIP_DEVKIT_PYTHON)")
    return exe


def devkit_check(dataroot: Path, version: str, results: Path, split: str, work: Path) -> dict:
    cmd = [devkit_python(), str(CHECK), str(dataroot), version, str(results), split, str(work / "devkit")]
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "MPLBACKEND": "Agg"}, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def oracle_lift(root: Path, version: str, conv: Path, split: str, work: Path) -> tuple[Path, dict]:
    coco = json.loads((conv / f"coco_{split}.json").read_text())
    dets = [
        {"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"], "score": 1.0}
        for a in coco["annotations"]
    ]
    # one open-vocabulary box: the devkit must ignore the extension
    dets.append({**dets[0], "category_id": 999, "category_name": "stroller"})
    (work / "dets.json").write_text(json.dumps(dets))
    # no prior for "stroller": its box is the extent its points span (the documented fallback)
    out = work / "boxes3d.json"
    summary = lift_dataset(root, version, conv, work / "dets.json", out)
    return out, summary


def check(root: Path, version: str, out: Path, split: str, work: Path) -> dict:
    theirs = devkit_check(root, version, out, split, work)
    obj = json.loads(out.read_text())
    assert theirs["loaded_boxes"] == sum(len(v) for v in obj["results"].values()) > 0
    assert theirs["meta"]["use_lidar"] is True
    ours = evaluate3d(root, version, out, split).summary()
    for key in ("mean_ap", "nd_score"):
        assert abs(theirs["summary"][key] - ours[key]) <= 1e-9, key
    return theirs["summary"]


@pytest.mark.interop
def test_synthetic_lift_loads_and_scores_in_devkit(tmp_path):
    root = tmp_path / "data"
    generate(SynthConfig(scenes=2, samples_per_scene=2, camera_images=False, objects_per_scene=40, seed=5), root)
    conv = tmp_path / "conv"
    convert_dataset(root, "v1.0-synth", conv, ConvertConfig(scale=0.25, classes="detection", interp_points=0))
    out, summary = oracle_lift(root, "v1.0-synth", conv, "val", tmp_path)
    assert summary["open_vocabulary_boxes"] == 1
    metrics = check(root, "v1.0-synth", out, "synth_val", tmp_path)
    assert metrics["mean_ap"] > 0.3  # the oracle lift on synthetic data (docs/lift.md: 0.6-0.7 on larger splits)


@pytest.mark.interop
def test_real_fixture_lift_loads_and_scores_in_devkit(real_fixture, tmp_path):
    conv = tmp_path / "conv"
    convert_dataset(real_fixture, "v1.0-mini", conv, ConvertConfig(scale=0.5, classes="detection", interp_points=0))
    out, _ = oracle_lift(real_fixture, "v1.0-mini", conv, "mini_val", tmp_path)
    metrics = check(real_fixture, "v1.0-mini", out, "mini_val", tmp_path)
    # the classes present in mini_val's keyframe: cars and pedestrians are found at 2 m
    assert metrics["label_aps"]["pedestrian"]["2.0"] > 0.5
    assert metrics["label_aps"]["car"]["2.0"] > 0.3
