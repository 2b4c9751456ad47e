"""Every bad input named in the foundation issue: a one-line error naming file/table/token/field, non-zero exit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pointglip_data.errors import DatasetFormatError
from pointglip_data.nuscenes import open_dataset

VERSION = "v1.0-synth"


def edit_table(root: Path, table: str, fn) -> dict:
    path = root / VERSION / f"{table}.json"
    records = json.loads(path.read_text())
    target = fn(records)
    path.write_text(json.dumps(records, indent=1))
    return target


def assert_one_line_error(result, code: int, *needles: str) -> None:
    assert result.code == code, (result.code, result.err)
    lines = [ln for ln in result.err.splitlines() if ln.startswith("error:")]
    assert len(lines) >= 1, result.err
    assert "Traceback" not in result.err
    for needle in needles:
        assert needle in result.err, (needle, result.err)


def test_missing_dataroot(cli, tmp_path):
    r = cli("info", tmp_path / "nope", "--version", VERSION)
    assert_one_line_error(r, 3, "dataroot not found", "nope")


def test_missing_version_folder(cli, synth_copy):
    r = cli("info", synth_copy, "--version", "v1.0-trainval")
    assert_one_line_error(r, 3, "version folder 'v1.0-trainval' not found", "v1.0-synth")


def test_missing_table(cli, synth_copy):
    (synth_copy / VERSION / "ego_pose.json").unlink()
    r = cli("info", synth_copy, "--version", VERSION)
    assert_one_line_error(r, 3, "ego_pose.json", "table ego_pose is missing")


def test_malformed_table(cli, synth_copy):
    path = synth_copy / VERSION / "sample.json"
    path.write_text(path.read_text()[:-40])
    r = cli("info", synth_copy, "--version", VERSION)
    assert_one_line_error(r, 3, "sample.json", "malformed or truncated JSON")


def test_not_an_array(cli, synth_copy):
    (synth_copy / VERSION / "sensor.json").write_text('{"token": "x"}')
    r = cli("info", synth_copy, "--version", VERSION)
    assert_one_line_error(r, 3, "sensor.json", "not a JSON array")


def test_missing_field(cli, synth_copy):
    tok = edit_table(synth_copy, "sample_annotation", lambda rs: (rs[3].pop("size"), rs[3]["token"])[1])
    r = cli("info", synth_copy, "--version", VERSION)
    assert_one_line_error(r, 3, "sample_annotation.json", "record 3", tok, "no field 'size'")


def test_dangling_calibrated_sensor_token(cli, synth_copy):
    def fn(rs):
        rs[5]["calibrated_sensor_token"] = "f" * 32
        return rs[5]["token"]

    tok = edit_table(synth_copy, "sample_data", fn)
    r = cli("info", synth_copy, "--version", VERSION)
    assert_one_line_error(r, 3, "sample_data.json", tok, "calibrated_sensor_token", "does not exist", "f" * 32)
    with pytest.raises(DatasetFormatError, match="calibrated_sensor_token"):
        open_dataset(synth_copy, VERSION)


def lidar_file(root: Path) -> Path:
    return sorted((root / "samples" / "LIDAR_TOP").glob("*.pcd.bin"))[0]


def test_pcd_size_not_multiple_of_20(cli, synth_copy):
    path = lidar_file(synth_copy)
    path.write_bytes(path.read_bytes()[:-3])
    r = cli("info", synth_copy, "--version", VERSION)
    assert_one_line_error(r, 3, path.name, "not a multiple of 20")
    reader = open_dataset(synth_copy, VERSION)
    kf = next(k for k in reader.keyframes() if k.lidar.filename.endswith(path.name))
    with pytest.raises(DatasetFormatError, match="not a multiple of 20"):
        reader.load_lidar(kf.lidar)


def test_pcd_missing(cli, synth_copy):
    path = lidar_file(synth_copy)
    path.unlink()
    r = cli("info", synth_copy, "--version", VERSION)
    assert_one_line_error(r, 3, path.name, "lidar file is missing")


def test_pcd_non_finite(synth_copy):
    path = lidar_file(synth_copy)
    pts = np.fromfile(path, dtype="<f4").reshape(-1, 5)
    pts[7, 1] = np.nan
    pts.tofile(path)
    reader = open_dataset(synth_copy, VERSION)
    kf = next(k for k in reader.keyframes() if k.lidar.filename.endswith(path.name))
    with pytest.raises(DatasetFormatError, match=r"point 7 has a non-finite value"):
        reader.load_lidar(kf.lidar)


def test_non_finite_translation(cli, synth_copy):
    path = synth_copy / VERSION / "ego_pose.json"
    records = json.loads(path.read_text())
    records[2]["translation"][0] = float("nan")
    path.write_text(json.dumps(records))  # Python's json writes NaN, as a careless converter would
    r = cli("info", synth_copy, "--version", VERSION)
    assert_one_line_error(r, 3, "ego_pose.json", records[2]["token"], "'translation'", "non-finite")


def test_near_unit_quaternion_is_normalised_with_warning(cli, synth_copy):
    def fn(rs):
        rs[0]["rotation"] = [v * 1.001 for v in rs[0]["rotation"]]
        return rs[0]["token"]

    tok = edit_table(synth_copy, "sample_annotation", fn)
    r = cli("info", synth_copy, "--version", VERSION, "--quiet")
    assert r.code == 0
    assert "warning:" in r.err and tok in r.err and "normalised" in r.err
    with pytest.warns(UserWarning, match="normalised"):
        reader = open_dataset(synth_copy, VERSION)
    row = reader.tables["sample_annotation"].row(tok)
    assert abs(np.linalg.norm(reader.tables["sample_annotation"]["rotation"][row]) - 1) < 1e-12


def test_far_from_unit_quaternion_is_an_error(cli, synth_copy):
    def fn(rs):
        rs[1]["rotation"] = [0.5, 0.0, 0.0, 0.1]
        return rs[1]["token"]

    tok = edit_table(synth_copy, "calibrated_sensor", fn)
    r = cli("info", synth_copy, "--version", VERSION)
    assert_one_line_error(r, 3, "calibrated_sensor.json", tok, "not a unit quaternion")


def test_non_positive_box_size(cli, synth_copy):
    def fn(rs):
        rs[4]["size"][1] = 0.0
        return rs[4]["token"]

    tok = edit_table(synth_copy, "sample_annotation", fn)
    r = cli("info", synth_copy, "--version", VERSION)
    assert_one_line_error(r, 3, "sample_annotation.json", tok, "'size' must be positive")


def test_camera_without_intrinsic(cli, synth_copy):
    def fn(rs):
        cam = next(r for r in rs if r["camera_intrinsic"])
        cam["camera_intrinsic"] = []
        return cam["token"]

    tok = edit_table(synth_copy, "calibrated_sensor", fn)
    r = cli("info", synth_copy, "--version", VERSION)
    assert_one_line_error(r, 3, tok, "camera with no camera_intrinsic")


def test_wrong_field_type(cli, synth_copy):
    edit_table(synth_copy, "sample", lambda rs: rs[0].__setitem__("timestamp", "soon"))
    r = cli("info", synth_copy, "--version", VERSION)
    assert_one_line_error(r, 3, "sample.json", "field 'timestamp' should be an integer")


def test_duplicate_token(cli, synth_copy):
    edit_table(synth_copy, "instance", lambda rs: rs.append(dict(rs[0])))
    r = cli("info", synth_copy, "--version", VERSION)
    assert_one_line_error(r, 3, "instance", "more than once")


def test_info_summary(cli, tiny_synth):
    r = cli("info", tiny_synth, "--version", VERSION, "--json")
    assert r.code == 0
    summary = json.loads(r.out)
    assert summary["keyframes"] == 2 and summary["scenes"] == 1
    assert summary["sensors"]["LIDAR_TOP"]["keyframes"] == 2
    assert sum(summary["categories"].values()) == summary["annotations"]
