"""`info` reports every problem `convert` would stop on, with the same line: a camera image of size 0, a sample
without LIDAR_TOP, an empty .pcd.bin, and (with --deep) non-finite points; convert leaves no half-made output."""

from __future__ import annotations

import json

import numpy as np

from pointglip_data.errors import DatasetFormatError
from pointglip_data.nuscenes import open_dataset

VERSION = "v1.0-synth"
CONVERT = ("--version", VERSION, "--split", "all", "--scale", "0.25", "--format", "sparse", "--quiet")


def _edit(root, table, fn):
    path = root / VERSION / f"{table}.json"
    records = json.loads(path.read_text())
    out = fn(records)
    path.write_text(json.dumps(records))
    return out


def _errors(result) -> list[str]:
    return [ln for ln in result.err.splitlines() if ln.startswith("error:")]


def _lidar_keyframe(root) -> dict:
    rows = json.loads((root / VERSION / "sample_data.json").read_text())
    return next(r for r in rows if r["is_key_frame"] and "LIDAR_TOP" in r["filename"])


def test_camera_of_width_zero_is_a_dataset_error_in_info_and_convert(cli, synth_copy, tmp_path):
    def zero(rows):
        cam = next(r for r in rows if "/CAM_" in r["filename"])
        cam["width"] = 0
        return cam["token"]

    token = _edit(synth_copy, "sample_data", zero)
    line = f"error: {synth_copy / VERSION / 'sample_data.json'}: sample_data {token} field 'width' must be positive for a camera image, got 0"
    r = cli("info", synth_copy, "--version", VERSION, "--quiet")
    assert r.code == DatasetFormatError.exit_code and _errors(r) == [line], r.err
    out = tmp_path / "conv"
    r = cli("convert", synth_copy, *CONVERT, "--out", out)
    assert r.code == DatasetFormatError.exit_code and r.err.splitlines() == [line], r.err
    assert not (out / ".work" / "settings.json").exists()


def test_negative_camera_height_is_named(cli, synth_copy):
    def negative(rows):
        cam = [r for r in rows if "/CAM_" in r["filename"]][3]
        cam["height"] = -900
        return cam["token"]

    token = _edit(synth_copy, "sample_data", negative)
    r = cli("info", synth_copy, "--version", VERSION, "--quiet")
    assert r.code == 3
    assert any(
        f"sample_data {token} field 'height' must be positive for a camera image, got -900" in e for e in _errors(r)
    )


def test_sample_without_lidar_top_is_reported_by_info_as_convert_reports_it(cli, synth_copy, tmp_path):
    lidar = _lidar_keyframe(synth_copy)

    def drop(rows):
        next(r for r in rows if r["token"] == lidar["token"])["is_key_frame"] = False

    _edit(synth_copy, "sample_data", drop)
    r = cli("info", synth_copy, "--version", VERSION, "--quiet")
    assert r.code == 3
    line = f"error: {synth_copy / VERSION / 'sample.json'}: sample {lidar['sample_token']} has no LIDAR_TOP keyframe in sample_data"
    assert _errors(r) == [line], r.err
    r = cli("convert", synth_copy, *CONVERT, "--out", tmp_path / "conv")
    assert r.code == 3 and _errors(r) == [line], r.err


def test_empty_lidar_file_is_reported_by_info(cli, synth_copy, tmp_path):
    lidar = _lidar_keyframe(synth_copy)
    path = synth_copy / lidar["filename"]
    path.write_bytes(b"")
    r = cli("info", synth_copy, "--version", VERSION, "--quiet")
    assert r.code == 3 and _errors(r) == [f"error: {path}: empty lidar sweep (0 bytes, no points)"], r.err
    r = cli("convert", synth_copy, *CONVERT, "--out", tmp_path / "conv")
    assert r.code == 3 and "empty lidar sweep" in r.err and str(path) in r.err


def test_non_finite_points_need_info_deep(cli, synth_copy, tmp_path):
    lidar = _lidar_keyframe(synth_copy)
    path = synth_copy / lidar["filename"]
    points = np.frombuffer(path.read_bytes(), dtype="<f4").reshape(-1, 5).copy()
    points[7, 1] = np.inf
    path.write_bytes(points.astype("<f4").tobytes())
    assert cli("info", synth_copy, "--version", VERSION, "--quiet").code == 0  # the quick check reads sizes only
    r = cli("info", synth_copy, "--version", VERSION, "--quiet", "--deep")
    assert r.code == 3
    (line,) = _errors(r)
    assert line.startswith(f"error: {path}: point 7 has a non-finite value") and lidar["sample_token"] in line
    r = cli("convert", synth_copy, *CONVERT, "--out", tmp_path / "conv")
    assert r.code == 3 and _errors(r) == [line], r.err


def test_the_untouched_dataset_has_no_problem_for_convert(cli, tiny_synth):
    r = cli("info", tiny_synth, "--version", VERSION, "--quiet", "--deep")
    assert r.code == 0 and _errors(r) == []
    assert open_dataset(tiny_synth, VERSION).problems == []


def test_info_deep_reads_the_sweeps_between_keyframes(cli, tmp_path):
    # a bad non-keyframe sweep: info --deep names it (a warning: only --sweeps > 0 reads it), convert --sweeps stops
    from pointglip_data.synth import SynthConfig, generate

    root = tmp_path / "data"
    generate(SynthConfig(scenes=1, samples_per_scene=2, camera_images=False, objects_per_scene=10), root)
    rows = json.loads((root / VERSION / "sample_data.json").read_text())
    by_token = {r["token"]: r for r in rows}
    key = [r for r in rows if r["is_key_frame"] and "LIDAR_TOP" in r["filename"] and r["prev"]]
    sweep = by_token[key[0]["prev"]]  # the sweep just before a keyframe: what --sweeps 3 aggregates
    assert not sweep["is_key_frame"]
    path = root / sweep["filename"]
    points = np.frombuffer(path.read_bytes(), dtype="<f4").reshape(-1, 5).copy()
    points[3, 0] = np.nan
    path.write_bytes(points.astype("<f4").tobytes())
    assert cli("info", root, "--version", VERSION, "--quiet").code == 0
    r = cli("info", root, "--version", VERSION, "--quiet", "--deep")
    assert r.code == 0 and _errors(r) == []
    (warning,) = [ln for ln in r.err.splitlines() if ln.startswith(f"warning: {path}: point 3 has a non-finite")]
    assert warning.endswith("a run that aggregates sweeps (convert --sweeps > 1, and lift of its output) stops on it")
    r = cli("convert", root, *CONVERT, "--sweeps", "3", "--out", tmp_path / "conv")
    assert r.code == 3 and str(path) in r.err and "point 3 has a non-finite" in r.err
