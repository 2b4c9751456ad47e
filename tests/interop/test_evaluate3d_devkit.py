"""evaluate3d against the official devkit's DetectionEval (detection_cvpr_2019): every number of metrics_summary.json
and metrics_details.json equal to 1e-9, on the real fixture and on synthetic data, with perturbed, random and
adversarial predictions. The devkit runs in .venv-devkit (see test_devkit_interop.py)."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pointglip_data.evaluate3d import evaluate3d
from pointglip_data.synth import SynthConfig, generate

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "evaluate3d"))
from evaluate3d_predictions import make_results, scene_samples

ROOT = Path(__file__).resolve().parents[2]
DRIVER = Path(__file__).with_name("devkit_detection_eval.py")
FIXTURE = ROOT.parent / "shared" / "fixtures" / "nuscenes-real"
KINDS = ("perturbed", "random", "adversarial")


def devkit_python() -> str:
    exe = os.environ.get("POINTGLIP_DEVKIT_PYTHON") or str(ROOT / ".venv-devkit" / "bin" / "python")
    if not Path(exe).exists():
        pytest.skip(f"nuscenes-devkit venv not found at {exe} (run tools/setup.sh or set POINTGLIP_DEVKIT_PYTHON)")
    return exe


def run_devkit(dataroot: Path, version: str, jobs: list[dict], work: Path) -> None:
    jobs_path = work / "jobs.json"
    jobs_path.write_text(json.dumps(jobs))
    env = {**os.environ, "MPLBACKEND": "Agg"}
    cmd = [devkit_python(), str(DRIVER), str(dataroot), version, str(jobs_path)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]


def assert_same(theirs, ours, path: str = "") -> None:
    """Same keys in the same order, same strings, numbers within 1e-9 (NaN equals NaN); eval_time is a timing."""
    if isinstance(theirs, dict):
        assert list(theirs) == list(ours), f"{path}: keys {list(theirs)} != {list(ours)}"
        for k in theirs:
            if k != "eval_time":
                assert_same(theirs[k], ours[k], f"{path}/{k}")
    elif isinstance(theirs, list):
        assert len(theirs) == len(ours), path
        for i, (a, b) in enumerate(zip(theirs, ours)):
            assert_same(a, b, f"{path}[{i}]")
    elif isinstance(theirs, float) or isinstance(ours, float):
        assert isinstance(ours, (int, float)), path
        ok = (math.isnan(theirs) and math.isnan(ours)) or abs(theirs - ours) <= 1e-9
        assert ok, f"{path}: devkit {theirs!r}, ours {ours!r}"
    else:
        assert theirs == ours, f"{path}: devkit {theirs!r}, ours {ours!r}"


def differential(dataroot: Path, version: str, cases: list[tuple[str, list[str], str, int]], work: Path) -> list:
    """cases: (split, scene names of the split, kind, seed); runs both evaluators and compares everything."""
    jobs, ours = [], []
    for i, (split, scenes, kind, seed) in enumerate(cases):
        results = make_results(dataroot, version, scene_samples(dataroot, version, scenes), kind, seed)
        path = work / f"results_{i}.json"
        path.write_text(json.dumps(results))
        jobs.append({"results": str(path), "split": split, "out": str(work / f"devkit_{i}")})
        ours.append(evaluate3d(dataroot, version, path, split))
    run_devkit(dataroot, version, jobs, work)
    for job, ev in zip(jobs, ours):
        out = Path(job["out"])
        summary = json.loads((out / "metrics_summary.json").read_text())
        assert_same(summary, json.loads(json.dumps(ev.summary())))
        assert_same(json.loads((out / "metrics_details.json").read_text()), json.loads(json.dumps(ev.details())))
    return ours


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth-eval3d")
    generate(SynthConfig(scenes=3, samples_per_scene=4, objects_per_scene=60, sweeps=False, camera_images=False), root)
    return root


def test_synthetic_custom_splits_match_devkit(synth_root, tmp_path) -> None:
    splits = json.loads((synth_root / "v1.0-synth" / "splits.json").read_text())
    cases = [
        ("synth_val", splits["synth_val"], "perturbed", 0),
        ("synth_train", splits["synth_train"], "perturbed", 1),
        ("synth_train", splits["synth_train"], "random", 2),
        ("synth_train", splits["synth_train"], "adversarial", 3),
        ("synth_val", splits["synth_val"], "adversarial", 4),
    ]
    evs = differential(synth_root, "v1.0-synth", cases, tmp_path)
    assert evs[1].metrics.mean_ap > 0.2  # perturbed GT scores well, random does not: the test can tell them apart
    assert evs[2].metrics.mean_ap < 0.05
    racked = sum(e.pred_counts.after_points - e.pred_counts.after_bike_racks for e in evs[3:])
    assert racked > 0  # the bike-rack filter removed predictions


def _fixture() -> Path:
    if not (FIXTURE / "v1.0-mini").is_dir():
        pytest.skip(f"real nuScenes fixture not found at {FIXTURE}")
    return FIXTURE


def test_real_fixture_mini_val_matches_devkit(tmp_path) -> None:
    root = _fixture()
    cases = [("mini_val", ["scene-0103"], kind, seed) for seed, kind in enumerate(KINDS)]
    differential(root, "v1.0-mini", cases, tmp_path)


def test_real_fixture_custom_split_matches_devkit(tmp_path) -> None:
    # both keyframes (mini_train's and mini_val's) through a custom split: a copy of the tables plus splits.json
    src = _fixture()
    root = tmp_path / "root"
    shutil.copytree(src / "v1.0-mini", root / "v1.0-mini")
    shutil.copytree(src / "maps", root / "maps")  # the devkit opens the map masks when it loads the tables
    (root / "v1.0-mini" / "splits.json").write_text(json.dumps({"both": ["scene-0061", "scene-0103"]}))
    cases = [("both", ["scene-0061", "scene-0103"], kind, 10 + seed) for seed, kind in enumerate(KINDS)]
    differential(root, "v1.0-mini", cases, tmp_path)
