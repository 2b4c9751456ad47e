"""The split evaluate3d scores when none is named: official by version, else the custom splits file's."""

from __future__ import annotations

import json

import pytest

from pointglip_data.evaluate3d.splits import default_split


@pytest.mark.parametrize(
    ("version", "splits", "expected"),
    [
        ("v1.0-trainval", None, "val"),
        ("v1.0-mini", None, "mini_val"),
        ("v1.0-synth", {"synth_train": ["a"], "synth_val": ["b"]}, "synth_val"),
        ("v1.0-av2", {"av2_train": ["a"], "av2_val": ["b"]}, "av2_val"),
        ("v1.0-kitti", {"kitti_training": ["a"]}, "kitti_training"),
        ("v1.0-x", {"one": ["a"], "two": ["b"]}, "synth_val"),  # ambiguous: resolve_split lists what is there
        ("v1.0-x", None, "synth_val"),
    ],
)
def test_default_split(tmp_path, version, splits, expected):
    (tmp_path / version).mkdir()
    if splits is not None:
        (tmp_path / version / "splits.json").write_text(json.dumps(splits))
    assert default_split(tmp_path, version) == expected


def test_a_malformed_splits_file_is_left_to_resolve_split(tmp_path):
    (tmp_path / "v1.0-x").mkdir()
    (tmp_path / "v1.0-x" / "splits.json").write_text("{not json")
    assert default_split(tmp_path, "v1.0-x") == "synth_val"
