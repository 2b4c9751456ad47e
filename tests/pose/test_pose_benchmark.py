"""The 1-minute version of the benchmark: the filter against Open3D ICP on the same frames and initial guesses,
the criteria ablation, and the tool end to end."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pointglip_data.pose import benchmark as bench
from pointglip_data.pose.config import PoseConfig

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def small_run(pose_bank, pose_frames):
    config = PoseConfig(seed=11)
    specs = (
        bench.particle_specs(config, [3000], True) + bench.baseline_specs(config)[:1] + bench.ablation_specs(config)[1:]
    )
    return bench.run_rows(specs, pose_frames, pose_bank, seed=11)


def test_filter_meets_the_published_accuracy_and_beats_icp(small_run):
    pf = bench.summarise(small_run["PF 3000 (box)"])
    icp = bench.summarise(small_run["Open3D ICP point-to-plane"])
    assert pf["failed"] == 0 and pf["frames"] == 6
    assert pf["pos_mean_mm"] < 3.57 and pf["rot_mean_rad"] < 0.103
    assert pf["success"] == 1.0 and pf["success"] > icp["success"]
    assert pf["add_s_recall"] == 1.0
    assert pf["total_median_ms"] > 0 and pf["pre_median_ms"] > 0  # timed, not reported here (no timings in tests)


def test_each_criterion_changes_the_result(small_run):
    full = small_run["PF 3000 (box)"]
    no_distance = bench.summarise(small_run["ablation: without distance"])
    no_hsv = small_run["ablation: without hsv"]
    no_curvature = small_run["ablation: without curvature"]
    # Distance: with the gate alone the position is several times less precise.
    assert no_distance["pos_mean_mm"] > 2 * bench.summarise(full)["pos_mean_mm"]
    # HSV: the box's geometry is symmetric under half turns; only its face colours tell them apart.
    box_rot = [r.errors.rotation_rad for r in no_hsv if r.object_name == "box"]
    assert max(box_rot) > 1.0 or bench.summarise(no_hsv)["success"] < 1.0
    # Curvature: the estimates move (whether for better is the benchmark's question, see docs/pose.md).
    moved = [abs(a.errors.position_m - b.errors.position_m) for a, b in zip(full, no_curvature)]
    assert np.mean(moved) > 1e-4


def test_bench_tool_runs_and_writes_tables(tmp_path):
    out_json, out_md = tmp_path / "bench.json", tmp_path / "bench.md"
    cmd = [
        sys.executable,
        str(ROOT / "tools" / "bench_pose.py"),
        "--frames",
        "3",
        "--counts",
        "300",
        "--no-box-counts",
        "300",
        "--backend-counts",
        "300",
        "--skip-ablation",
        "--core",
        "-1",
        "--quiet",
        "--json",
        str(out_json),
        "--markdown",
        str(out_md),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=240, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    for title in ("Table 1", "Table 2", "Baselines", "Scoring one iteration"):
        assert title in done.stdout
    data = json.loads(out_json.read_text())
    assert set(data["summaries"]) >= {
        "PF 300 (box)",
        "PF 300 (no box)",
        "Open3D ICP point-to-plane",
        "Open3D RANSAC+FPFH",
        "Open3D RANSAC+FPFH+ICP",
    }
    assert len(data["results"]["PF 300 (box)"]) == 3
    assert "| PF 300 (box) | 3 |" in out_md.read_text()
