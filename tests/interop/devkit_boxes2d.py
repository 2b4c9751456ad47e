"""Runs inside the nuscenes-devkit venv: every keyframe camera's 2D boxes as the devkit's
`scripts/export_2d_annotations_as_json.py` makes them (its get_2d_boxes, with the camera's own image size instead of
its hard-coded 1600 x 900), printed as JSON {sample_data_token: {sample_annotation_token: [x0, y0, x1, y1]}}.

Usage: python devkit_boxes2d.py DATAROOT VERSION. Only the devkit, numpy and pyquaternion, never pointglip_data.
"""

from __future__ import annotations

import json
import sys

import numpy as np
from nuscenes.nuscenes import NuScenes
from nuscenes.scripts.export_2d_annotations_as_json import post_process_coords
from nuscenes.utils.geometry_utils import view_points
from pyquaternion import Quaternion


def main() -> None:
    dataroot, version = sys.argv[1:3]
    nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
    out: dict[str, dict[str, list[float]]] = {}
    for sample in nusc.sample:
        for token in sample["data"].values():
            sd = nusc.get("sample_data", token)
            if sd["sensor_modality"] != "camera":
                continue
            cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
            pose = nusc.get("ego_pose", sd["ego_pose_token"])
            boxes = {}
            for ann_token in sample["anns"]:
                box = nusc.get_box(ann_token)
                box.translate(-np.array(pose["translation"]))
                box.rotate(Quaternion(pose["rotation"]).inverse)
                box.translate(-np.array(cs["translation"]))
                box.rotate(Quaternion(cs["rotation"]).inverse)
                corners = box.corners()
                corners = corners[:, np.argwhere(corners[2, :] > 0).flatten()]
                coords = view_points(corners, np.array(cs["camera_intrinsic"]), True).T[:, :2].tolist()
                final = post_process_coords(coords, imsize=(sd["width"], sd["height"]))
                if final is not None:
                    boxes[ann_token] = [float(v) for v in final]
            out[token] = boxes
    print(json.dumps(out))


if __name__ == "__main__":
    main()
