"""Runs inside the nuscenes-devkit venv (.venv-devkit; numpy<2) and dumps what the official devkit computes.

Usage: python devkit_dump.py DATAROOT VERSION OUT.npz [--sweeps N]

The main test suite (tests/interop/test_devkit_interop.py) runs this with the devkit's Python and compares the
dump with pointglip-data's reader and converter. It only imports the devkit and numpy, never pointglip_data.
"""

from __future__ import annotations

import argparse
import json
from functools import reduce

import numpy as np
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.data_classes import LidarPointCloud
from nuscenes.utils.geometry_utils import points_in_box, transform_matrix
from pyquaternion import Quaternion

CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")


def lidar_to_camera(nusc: NuScenes, lidar_token: str, cam_token: str) -> np.ndarray:
    """The 4x4 chain map_pointcloud_to_image applies, built with the devkit's own transform_matrix."""
    lid = nusc.get("sample_data", lidar_token)
    cam = nusc.get("sample_data", cam_token)
    cs_l = nusc.get("calibrated_sensor", lid["calibrated_sensor_token"])
    ep_l = nusc.get("ego_pose", lid["ego_pose_token"])
    cs_c = nusc.get("calibrated_sensor", cam["calibrated_sensor_token"])
    ep_c = nusc.get("ego_pose", cam["ego_pose_token"])
    return reduce(
        np.dot,
        [
            transform_matrix(cs_c["translation"], Quaternion(cs_c["rotation"]), inverse=True),
            transform_matrix(ep_c["translation"], Quaternion(ep_c["rotation"]), inverse=True),
            transform_matrix(ep_l["translation"], Quaternion(ep_l["rotation"]), inverse=False),
            transform_matrix(cs_l["translation"], Quaternion(cs_l["rotation"]), inverse=False),
        ],
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataroot")
    ap.add_argument("version")
    ap.add_argument("out")
    ap.add_argument("--sweeps", type=int, default=0, help="also dump from_file_multisweep with this many sweeps")
    args = ap.parse_args()
    nusc = NuScenes(version=args.version, dataroot=args.dataroot, verbose=False)
    arrays: dict[str, np.ndarray] = {}
    meta: dict[str, object] = {"samples": {}}
    for s_i, sample in enumerate(nusc.sample):
        lidar_token = sample["data"]["LIDAR_TOP"]
        entry = {
            "data": dict(sample["data"]),
            "anns": list(sample["anns"]),
        }
        path, boxes, _ = nusc.get_sample_data(lidar_token)  # boxes in the lidar frame
        pc = LidarPointCloud.from_file(path)
        entry["points_in_box"] = {b.token: int(points_in_box(b, pc.points[:3]).sum()) for b in boxes}
        # the six nuScenes cameras, or every camera of another rig (an `pointglip import` dataroot)
        cams = [c for c in sample["data"] if nusc.get("sample_data", sample["data"][c])["sensor_modality"] == "camera"]
        for cam in CAMERAS if set(CAMERAS) <= set(cams) else cams:
            if cam not in sample["data"]:
                continue
            arrays[f"T_{s_i}_{cam}"] = lidar_to_camera(nusc, lidar_token, sample["data"][cam])
            # map_pointcloud_to_image reads the image only for its size; fixtures may lack the file
            cam_sd = nusc.get("sample_data", sample["data"][cam])
            try:
                uv, depth, _ = nusc.explorer.map_pointcloud_to_image(lidar_token, sample["data"][cam])
                arrays[f"uv_{s_i}_{cam}"] = uv[:2].T
                arrays[f"depth_{s_i}_{cam}"] = depth
            except FileNotFoundError:
                entry.setdefault("no_image", []).append(cam)
            entry.setdefault("image_size", {})[cam] = [cam_sd["width"], cam_sd["height"]]
        if args.sweeps:
            multi, times = LidarPointCloud.from_file_multisweep(
                nusc, sample, "LIDAR_TOP", "LIDAR_TOP", nsweeps=args.sweeps
            )
            arrays[f"sweeps_{s_i}"] = multi.points.T
            arrays[f"sweeps_times_{s_i}"] = times[0]
        meta["samples"][sample["token"]] = {**entry, "index": s_i}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(args.out, **arrays)


if __name__ == "__main__":
    main()
