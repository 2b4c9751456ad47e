"""The six camera channels come from one place, `pointglip_data.nuscenes.records.CAMERAS`; everything that has to
spell them out (the synthetic rig's calibration, the COCO schema's enum, the preview grid) agrees with it."""

from __future__ import annotations

from pointglip_data.convert.preview import GRID
from pointglip_data.io.schema import load_schema
from pointglip_data.nuscenes.records import CAMERAS
from pointglip_data.synth import rig


def test_one_camera_list():
    assert len(CAMERAS) == 6 and len(set(CAMERAS)) == 6
    rig_cameras = tuple(s.channel for s in rig.CAMERA_SPECS)
    assert rig_cameras == CAMERAS  # same order: image ids and tensors follow it
    enum = load_schema("convert_coco")["properties"]["images"]["items"]["properties"]["camera"]["enum"]
    assert tuple(enum) == CAMERAS
    assert sorted(c for row in GRID for c in row) == sorted(CAMERAS)
