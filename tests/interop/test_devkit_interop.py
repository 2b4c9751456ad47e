"""Differential tests against the official nuscenes-devkit, which runs in its own venv (.venv-devkit, numpy<2).

`tools/setup.sh` (the README's setup command, also run by .ci/run) creates that venv; set POINTGLIP_DEVKIT_PYTHON to
use another one. Without it these tests skip with the reason.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from pointglip_data.geometry.boxes3d import points_in_boxes
from pointglip_data.geometry.transforms import (
    apply_transform,
    matrix_to_quaternion,
    quaternion_to_matrix,
)
from pointglip_data.nuscenes import CAMERAS, open_dataset
from pointglip_data.synth import SynthConfig, generate

ROOT = Path(__file__).resolve().parents[2]
DUMP = Path(__file__).with_name("devkit_dump.py")


def devkit_python() -> str:
    exe = os.environ.get("POINTGLIP_DEVKIT_PYTHON") or str(ROOT / ".venv-devkit" / "bin" / "python")
    if not Path(exe).exists():
        pytest.skip(f"nuscenes-devkit venv not found at {exe} (run tools/setup.sh or set POINTGLIP_DEVKIT_PYTHON)")
    probe = subprocess.run([exe, "-c", "import nuscenes"], capture_output=True, text=True)
    if probe.returncode:
        pytest.skip(f"{exe} cannot import nuscenes: {probe.stderr.strip().splitlines()[-1:]}")
    return exe


def run_dump(dataroot: Path, version: str, out: Path, sweeps: int = 0) -> dict:
    cmd = [devkit_python(), str(DUMP), str(dataroot), version, str(out)]
    if sweeps:
        cmd += ["--sweeps", str(sweeps)]
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    data = dict(np.load(out))
    data["meta"] = json.loads(bytes(data["meta"]).decode())
    return data


@pytest.fixture(scope="module")
def synthetic_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth-interop")
    generate(SynthConfig(scenes=2, samples_per_scene=3, objects_per_scene=40), root)
    return root


def compare_with_devkit(root: Path, version: str, dump: dict) -> None:
    reader = open_dataset(root, version)
    samples = dump["meta"]["samples"]
    assert sorted(samples) == sorted(reader.sample_tokens)
    for token, entry in samples.items():
        i = entry["index"]
        assert reader.keyframe_channels(token) == entry["data"]
        ann = reader.annotations(token)
        assert sorted(ann.tokens) == sorted(entry["anns"])
        kf = reader.keyframe(token)
        for cam in CAMERAS:
            np.testing.assert_allclose(kf.T_cam_from_lidar(cam), dump[f"T_{i}_{cam}"], rtol=0, atol=1e-9)
        # num_lidar_pts recounted by the devkit's points_in_box equals ours, box by box
        points = reader.load_lidar(kf.lidar)[:, :3].astype(np.float64)
        T_lidar_from_global = kf.lidar.T_sensor_from_global
        centers = apply_transform(T_lidar_from_global, ann.translation)
        rot = matrix_to_quaternion(T_lidar_from_global[:3, :3][None] @ quaternion_to_matrix(ann.rotation))
        ours = points_in_boxes(points, centers, ann.size, rot).sum(axis=1)
        theirs = np.array([entry["points_in_box"][t] for t in ann.tokens])
        np.testing.assert_array_equal(ours, theirs)


@pytest.mark.interop
def test_synthetic_dataset_loads_in_devkit_and_matches_reader(synthetic_root, tmp_path):
    dump = run_dump(synthetic_root, "v1.0-synth", tmp_path / "dump.npz", sweeps=4)
    compare_with_devkit(synthetic_root, "v1.0-synth", dump)
    # the synthetic annotations' num_lidar_pts are exactly what the devkit counts
    reader = open_dataset(synthetic_root, "v1.0-synth")
    for token, entry in dump["meta"]["samples"].items():
        ann = reader.annotations(token)
        np.testing.assert_array_equal(ann.num_lidar_pts, [entry["points_in_box"][t] for t in ann.tokens])


@pytest.mark.interop
def test_multisweep_matches_devkit(synthetic_root, tmp_path):
    dump = run_dump(synthetic_root, "v1.0-synth", tmp_path / "dump.npz", sweeps=4)
    reader = open_dataset(synthetic_root, "v1.0-synth")
    for token, entry in dump["meta"]["samples"].items():
        i = entry["index"]
        sweeps = reader.load_sweeps(reader.keyframe(token), 4)
        theirs = dump[f"sweeps_{i}"]
        assert sweeps.points.shape[0] == theirs.shape[0]
        np.testing.assert_allclose(sweeps.points[:, :4], theirs[:, :4], atol=2e-4)
        np.testing.assert_allclose(sweeps.time_lag, dump[f"sweeps_times_{i}"], atol=1e-6)


@pytest.mark.interop
def test_real_fixture_matches_devkit(real_fixture, tmp_path):
    dump = run_dump(real_fixture, "v1.0-mini", tmp_path / "dump.npz")
    compare_with_devkit(real_fixture, "v1.0-mini", dump)


@pytest.mark.interop
def test_devkit_renders_synthetic_dataset(synthetic_root, tmp_path):
    script = f"""
import matplotlib; matplotlib.use("Agg")
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.geometry_utils import box_in_image, BoxVisibility
nusc = NuScenes(version="v1.0-synth", dataroot={str(synthetic_root)!r}, verbose=False)
s = nusc.sample[1]
path, boxes, K = nusc.get_sample_data(s["data"]["CAM_FRONT"], box_vis_level=BoxVisibility.ANY)
assert all(box_in_image(b, K, (1600, 900), vis_level=BoxVisibility.ANY) for b in boxes)
nusc.render_sample_data(s["data"]["LIDAR_TOP"], out_path={str(tmp_path / "lidar.png")!r}, verbose=False)
nusc.render_sample_data(s["data"]["CAM_FRONT"], out_path={str(tmp_path / "cam.png")!r}, verbose=False)
print(len(boxes))
"""
    proc = subprocess.run([devkit_python(), "-c", script], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert int(proc.stdout.strip()) > 0
    assert (tmp_path / "lidar.png").stat().st_size > 10_000
    assert (tmp_path / "cam.png").stat().st_size > 10_000


@pytest.mark.interop
def test_projection_matches_map_pointcloud_to_image(real_fixture, tmp_path):
    from pointglip_data.convert.kernels import project_densify_splat
    from pointglip_data.convert.keyframe import project_to_camera

    dump = run_dump(real_fixture, "v1.0-mini", tmp_path / "dump.npz")
    reader = open_dataset(real_fixture, "v1.0-mini")
    compared = 0
    for token, entry in dump["meta"]["samples"].items():
        kf = reader.keyframe(token)
        points = reader.load_lidar(kf.lidar)[:, :3].astype(np.float64)
        for cam in CAMERAS:
            if cam in entry.get("no_image", []):
                continue
            data = kf.cameras[cam]
            T = kf.T_cam_from_lidar(cam)
            theirs_uv, theirs_depth = dump[f"uv_{entry['index']}_{cam}"], dump[f"depth_{entry['index']}_{cam}"]
            # the numpy projection, and the compiled kernel the converter runs (unquantised, no densification)
            uv_np, depth_np, _ = project_to_camera(points, T, data.intrinsic, 1.0)
            none = np.zeros(0, dtype=np.int64)
            scratch = np.zeros(data.width * data.height, dtype=np.float32)
            uv_k, depth_k, _ = project_densify_splat(
                points, none, none, none, none, np.zeros((0, 4)), np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]),
                data.intrinsic, 1.0, data.width, data.height, 0.0, 0.0, 1, 1, 0, 0.0, 0.0, 1e9, scratch, np.zeros_like(scratch),
            )  # fmt: skip
            for uv, depth in ((uv_np, depth_np), (uv_k, depth_k)):
                # map_pointcloud_to_image keeps depth > min_dist and a 1-pixel margin inside the image
                keep = (
                    (depth > 1.0)
                    & (uv[:, 0] > 1)
                    & (uv[:, 0] < data.width - 1)
                    & (uv[:, 1] > 1)
                    & (uv[:, 1] < data.height - 1)
                )
                assert keep.sum() == len(theirs_depth)
                np.testing.assert_allclose(uv[keep], theirs_uv, rtol=0, atol=0.05)
                np.testing.assert_allclose(depth[keep], theirs_depth, rtol=0, atol=1e-4)
            compared += len(theirs_depth)
    assert compared > 10_000
