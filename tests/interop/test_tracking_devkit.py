"""evaluate3d --task tracking against the official devkit's TrackingEval (tracking_nips_2019): every number of
metrics_summary.json and metrics_details.json equal to 1e-9, on synthetic scenes with perturbed ground-truth tracks
(jitter, dropped boxes, id switches, fragments, duplicate and false tracks, tied scores) through the custom splits of
splits.json, on `pointglip track`'s own output (which the devkit loads unchanged), and on the real fixture.
The devkit runs in .venv-devkit with pandas and motmetrics 1.4.0 (tests/interop/requirements.txt)."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pointglip_data.evaluate3d.tracking import evaluate_tracking
from pointglip_data.synth import SynthConfig, generate
from pointglip_data.track import track_dataset

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "evaluate3d"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from evaluate3d_predictions import make_results, scene_samples
from test_evaluate3d_devkit import FIXTURE, assert_same, devkit_python
from tracking_predictions import make_tracks

DRIVER = Path(__file__).with_name("devkit_tracking_eval.py")
# metrics_details.json holds every threshold's MOTP, a mean of few distances at high thresholds: the devkit computes a
# distance as sqrt(|x|^2 - 2 x.y + |y|^2) (sklearn) with BLAS, whose rounding of x.y depends on the matrix shape
# (gemv for one row or column): at global coordinates of ~1 km one ulp of |x|^2 moves a 5 cm distance by ~1e-9.
DETAILS_TOLERANCE = 1e-8


def assert_close(theirs: list, ours: list, tol: float, path: str) -> None:
    assert len(theirs) == len(ours), path
    for i, (a, b) in enumerate(zip(theirs, ours)):
        ok = (math.isnan(a) and math.isnan(b)) or abs(a - b) <= tol
        assert ok, f"{path}[{i}]: devkit {a!r}, ours {b!r}"


def run_devkit(dataroot: Path, version: str, jobs: list[dict], work: Path) -> None:
    exe = devkit_python()
    probe = subprocess.run([exe, "-c", "import motmetrics, pandas"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip("the devkit venv lacks pandas / motmetrics (pip install -r tests/interop/requirements.txt)")
    jobs_path = work / "jobs.json"
    jobs_path.write_text(json.dumps(jobs))
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run(
        [exe, str(DRIVER), str(dataroot), version, str(jobs_path)], capture_output=True, text=True, env=env, timeout=900
    )
    assert proc.returncode == 0, proc.stderr[-3000:]


def differential(dataroot: Path, version: str, files: list[tuple[Path, str]], work: Path) -> list:
    jobs = [{"results": str(p), "split": s, "out": str(work / f"devkit_{i}")} for i, (p, s) in enumerate(files)]
    ours = [evaluate_tracking(dataroot, version, p, s) for p, s in files]
    run_devkit(dataroot, version, jobs, work)
    for job, ev in zip(jobs, ours):
        out = Path(job["out"])
        assert_same(json.loads((out / "metrics_summary.json").read_text()), json.loads(json.dumps(ev.summary())))
        theirs = json.loads((out / "metrics_details.json").read_text())
        mine = json.loads(json.dumps(ev.details()))
        assert sorted(theirs) == sorted(mine)
        for c in theirs:  # the devkit lists the curves of a class in set order (varies by process): compare by name
            assert sorted(theirs[c]) == sorted(mine[c])
            for k in theirs[c]:
                assert_close(theirs[c][k], mine[c][k], DETAILS_TOLERANCE, f"{c}/{k}")
    return ours


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth-track-eval")
    generate(SynthConfig(scenes=3, samples_per_scene=10, objects_per_scene=40, sweeps=False, camera_images=False), root)
    return root


def test_perturbed_tracks_match_devkit(synth_root, tmp_path) -> None:
    splits = json.loads((synth_root / "v1.0-synth" / "splits.json").read_text())
    files = []
    for i, split in enumerate(["synth_train", "synth_val", "synth_train", "synth_val"]):
        doc = make_tracks(synth_root, "v1.0-synth", scene_samples(synth_root, "v1.0-synth", splits[split]), i)
        if i == 3:  # a class with ground truth but no prediction: the devkit's worst values
            doc["results"] = {t: [b for b in bs if b["tracking_name"] != "car"] for t, bs in doc["results"].items()}
        path = tmp_path / f"tracks_{i}.json"
        path.write_text(json.dumps(doc))
        files.append((path, split))
    evs = differential(synth_root, "v1.0-synth", files, tmp_path)
    # the cases exercise what they claim: switches, fragments, false positives, interpolated holes
    total = {m: sum(e.overall(m) for e in evs) for m in ("ids", "frag", "fp", "fn")}
    assert all(v > 0 for v in total.values()), total
    assert 0.3 < evs[0].overall("amota") < 0.98
    assert evs[3].label_metrics["gt"]["car"] > 0 and evs[3].label_metrics["amota"]["car"] == 0.0


def test_our_tracker_output_loads_and_matches_devkit(synth_root, tmp_path) -> None:
    splits = json.loads((synth_root / "v1.0-synth" / "splits.json").read_text())
    tokens = scene_samples(synth_root, "v1.0-synth", splits["synth_train"])
    (tmp_path / "dets.json").write_text(json.dumps(make_results(synth_root, "v1.0-synth", tokens, "perturbed", 5)))
    track_dataset(synth_root, "v1.0-synth", tmp_path / "dets.json", tmp_path / "tracks.json", split="synth_train")
    (ev,) = differential(synth_root, "v1.0-synth", [(tmp_path / "tracks.json", "synth_train")], tmp_path)
    assert ev.overall("amota") > 0.05


def test_real_fixture_matches_devkit(tmp_path) -> None:
    if not (FIXTURE / "v1.0-mini").is_dir():
        pytest.skip(f"real nuScenes fixture not found at {FIXTURE}")
    root = tmp_path / "root"
    shutil.copytree(FIXTURE / "v1.0-mini", root / "v1.0-mini")
    shutil.copytree(FIXTURE / "maps", root / "maps")
    (root / "v1.0-mini" / "splits.json").write_text(json.dumps({"both": ["scene-0061", "scene-0103"]}))
    files = []
    for i, (split, scenes) in enumerate([("mini_val", ["scene-0103"]), ("both", ["scene-0061", "scene-0103"])]):
        doc = make_tracks(root, "v1.0-mini", scene_samples(root, "v1.0-mini", scenes), 20 + i)
        path = tmp_path / f"real_{i}.json"
        path.write_text(json.dumps(doc))
        files.append((path, split))
    differential(root, "v1.0-mini", files, tmp_path)
