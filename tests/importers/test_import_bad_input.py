"""Bad sources and outputs of `pointglip import`: one line, the documented exit code, nothing written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pytest

from pointglip_data.nuscenes import open_dataset
from tests.importers.conftest import AV2_LOG


@pytest.fixture
def av2_copy(av2_source, tmp_path) -> Path:
    dst = tmp_path / "src" / "sensor" / "val" / AV2_LOG.name
    shutil.copytree(AV2_LOG, dst)
    return dst


@pytest.fixture
def kitti_copy(kitti_source, tmp_path) -> Path:
    dst = tmp_path / "src"
    shutil.copytree(kitti_source / "training", dst / "training")
    return dst


def _assert_failed(res, code: int, *words: str) -> None:
    assert res.code == code, res.err
    lines = res.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.err
    assert "Traceback" not in res.err
    for w in words:
        assert w in lines[0], lines[0]


def _nothing_written(tmp_path: Path) -> None:
    assert not (tmp_path / "out").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def _edit_feather(path: Path, edit) -> None:
    table = feather.read_table(path).to_pandas()
    edit(table)
    feather.write_feather(pa.Table.from_pandas(table, preserve_index=False), path)


def test_av2_missing_calibration(cli, av2_copy, tmp_path):
    (av2_copy / "calibration" / "intrinsics.feather").unlink()
    _assert_failed(
        cli("import", "av2", tmp_path / "src", "--out", tmp_path / "out"),
        3,
        "intrinsics.feather",
        "calibration file is missing",
    )
    _nothing_written(tmp_path)


def test_av2_missing_lidar(cli, av2_copy, tmp_path):
    for p in (av2_copy / "sensors" / "lidar").glob("*.feather"):
        p.unlink()
    _assert_failed(cli("import", "av2", tmp_path / "src", "--out", tmp_path / "out"), 3, "lidar file is missing")
    _nothing_written(tmp_path)


def test_av2_sweep_with_nan(cli, av2_copy, tmp_path):
    sweep = sorted((av2_copy / "sensors" / "lidar").glob("*.feather"))[1]

    def poison(t):
        t.loc[7, "y"] = np.nan

    _edit_feather(sweep, poison)
    _assert_failed(
        cli("import", "av2", tmp_path / "src", "--out", tmp_path / "out"), 3, sweep.name, "point 7", "non-finite"
    )
    _nothing_written(tmp_path)


def test_av2_non_positive_size(cli, av2_copy, tmp_path):
    path = av2_copy / "annotations.feather"
    ts = int(sorted((av2_copy / "sensors" / "lidar").glob("*.feather"))[0].stem)
    holder = {}

    def shrink(t):
        row = t.index[t.timestamp_ns == ts][3]
        t.loc[row, "width_m"] = 0.0
        holder["track"] = t.loc[row, "track_uuid"]

    _edit_feather(path, shrink)
    _assert_failed(
        cli("import", "av2", tmp_path / "src", "--out", tmp_path / "out"),
        3,
        "annotations.feather",
        holder["track"],
        "non-positive size",
    )
    _nothing_written(tmp_path)


def test_av2_unknown_category_fails_or_maps_to_the_fallback(cli, av2_copy, tmp_path):
    path = av2_copy / "annotations.feather"

    def rename(t):
        t.loc[t.category == "STROLLER", "category"] = "HOVERBOARD"

    _edit_feather(path, rename)
    _assert_failed(
        cli("import", "av2", tmp_path / "src", "--out", tmp_path / "out"),
        3,
        "unknown category 'HOVERBOARD'",
        "--unknown-category",
    )
    _nothing_written(tmp_path)
    res = cli(
        "import",
        "av2",
        tmp_path / "src",
        "--out",
        tmp_path / "out",
        "--unknown-category",
        "movable_object.debris",
        "--json",
    )
    assert res.code == 0, res.err
    assert '"movable_object.debris": 2' in res.out


def test_kitti_missing_calibration_and_lidar(cli, kitti_copy, tmp_path):
    calib = kitti_copy / "training" / "calib" / "004139.txt"
    text = calib.read_text()
    calib.write_text("\n".join(ln for ln in text.splitlines() if not ln.startswith("R0_rect")))
    _assert_failed(cli("import", "kitti", kitti_copy, "--out", tmp_path / "out"), 3, "004139.txt", "R0_rect", "missing")
    calib.unlink()
    _assert_failed(cli("import", "kitti", kitti_copy, "--out", tmp_path / "out"), 3, "calibration file is missing")
    calib.write_text(text)
    (kitti_copy / "training" / "velodyne" / "004139.bin").unlink()
    _assert_failed(
        cli("import", "kitti", kitti_copy, "--out", tmp_path / "out"), 3, "004139.bin", "lidar file is missing"
    )
    _nothing_written(tmp_path)


def test_kitti_nan_point_size_and_category(cli, kitti_copy, tmp_path):
    velo = kitti_copy / "training" / "velodyne" / "004139.bin"
    raw = velo.read_bytes()
    pts = np.frombuffer(raw, dtype="<f4").reshape(-1, 4).copy()
    pts[11, 2] = np.nan
    velo.write_bytes(pts.tobytes())
    _assert_failed(cli("import", "kitti", kitti_copy, "--out", tmp_path / "out"), 3, "point 11", "non-finite")
    velo.write_bytes(raw)
    label = kitti_copy / "training" / "label_2" / "004139.txt"
    lines = label.read_text().splitlines()
    bad = lines[2].split()
    bad[9] = "-0.5"  # width
    label.write_text("\n".join([*lines[:2], " ".join(bad), *lines[3:]]))
    _assert_failed(cli("import", "kitti", kitti_copy, "--out", tmp_path / "out"), 3, "line 3", "non-positive size")
    bad[9], bad[0] = "0.66", "Hoverboard"
    label.write_text("\n".join([*lines[:2], " ".join(bad), *lines[3:]]))
    _assert_failed(
        cli("import", "kitti", kitti_copy, "--out", tmp_path / "out"), 3, "line 3", "unknown category 'Hoverboard'"
    )
    _nothing_written(tmp_path)
    res = cli("import", "kitti", kitti_copy, "--out", tmp_path / "out", "--unknown-category", "animal", "--json")
    assert res.code == 0 and '"animal": 1' in res.out, res.err


def test_existing_out_needs_overwrite(cli, kitti_source, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    _assert_failed(cli("import", "kitti", kitti_source, "--out", out), 5, str(out), "--overwrite")
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    res = cli("import", "kitti", kitti_source, "--out", out, "--overwrite", "--quiet")
    assert res.code == 0, res.err
    assert (out / "v1.0-kitti" / "sample.json").is_file() and not (out / "keep.txt").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_empty_unknown_category_is_a_usage_error(cli, kitti_source, tmp_path):
    _assert_failed(
        cli("import", "kitti", kitti_source, "--out", tmp_path / "out", "--unknown-category", " "),
        2,
        "--unknown-category",
    )


def test_not_a_source(cli, tmp_path):
    (tmp_path / "empty").mkdir()
    _assert_failed(cli("import", "av2", tmp_path / "empty", "--out", tmp_path / "out"), 3, "no Argoverse 2 log")
    _assert_failed(cli("import", "kitti", tmp_path / "empty", "--out", tmp_path / "out"), 3, "no KITTI split")


def test_info_reads_the_imports(cli, av2_root, kitti_root):
    for root, version, cams in ((av2_root, "v1.0-av2", 9), (kitti_root, "v1.0-kitti", 1)):
        res = cli("info", root, "--version", version, "--json")
        assert res.code == 0, res.err
        assert "error:" not in res.err
        assert res.out.count('"camera"') == cams


def test_av2_several_logs_and_splits_stream_into_one_dataroot(cli, av2_copy, tmp_path):
    """Two logs (the fixture's, and a copy of it under train/) become two scenes with their own instances, one custom
    split each; the tables still load in the toolkit's reader."""
    shutil.copytree(av2_copy, tmp_path / "src" / "sensor" / "train" / "0000-copy")
    res = cli("import", "av2", tmp_path / "src", "--out", tmp_path / "out", "--json")
    assert res.code == 0, res.err
    reader = open_dataset(tmp_path / "out", "v1.0-av2")
    assert sorted(reader.scene_names()) == ["0000-copy", AV2_LOG.name]
    assert len(reader.sample_tokens) == 4 and len(reader.tables["instance"]) == 2 * 81
    splits = json.loads((tmp_path / "out" / "v1.0-av2" / "splits.json").read_text())
    assert splits == {"av2_train": ["0000-copy"], "av2_val": [AV2_LOG.name]}


def test_unlabelled_splits_import_without_boxes(cli, av2_copy, kitti_source, tmp_path):
    """AV2's test split has no annotations.feather and KITTI's testing/ no label_2: keyframes without boxes."""
    test_log = tmp_path / "src" / "sensor" / "test" / "0000-test"
    shutil.copytree(av2_copy, test_log)
    (test_log / "annotations.feather").unlink()
    res = cli("import", "av2", tmp_path / "src" / "sensor" / "test", "--out", tmp_path / "a", "--json")
    assert res.code == 0, res.err
    assert json.loads(res.out)["annotations"] == 0 and json.loads(res.out)["splits"] == {"av2_test": 1}
    kitti = tmp_path / "k"
    shutil.copytree(kitti_source / "training", kitti / "testing", ignore=shutil.ignore_patterns("label_2"))
    res = cli("import", "kitti", kitti, "--out", tmp_path / "b", "--json")
    assert res.code == 0, res.err
    assert json.loads(res.out)["annotations"] == 0 and json.loads(res.out)["splits"] == {"kitti_testing": 1}
    assert cli("info", tmp_path / "b").code == 0
    # convert runs on a dataroot without a single box (boxes.parquet keeps one ghost row: Arrow lists need one)
    res = cli("convert", tmp_path / "b", "--out", tmp_path / "conv", "--scale", "0.25", "--json")
    assert res.code == 0, res.err
    assert json.loads((tmp_path / "conv" / "manifest.json").read_text())["box_tensors"]["max_boxes"] == 1


def test_av2_val_log_without_annotations_fails(cli, av2_copy, tmp_path):
    (av2_copy / "annotations.feather").unlink()
    _assert_failed(
        cli("import", "av2", tmp_path / "src", "--out", tmp_path / "out"), 3, "annotations.feather", "missing"
    )
    _nothing_written(tmp_path)
