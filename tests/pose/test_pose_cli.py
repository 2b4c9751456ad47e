"""`pointglip pose render | template | estimate` end to end, and every bad input as a one-line error."""

from __future__ import annotations

import json

import cv2
import numpy as np

from pointglip_data.io.schema import validate
from pointglip_data.pose.rotations import rotation_angle


def estimate_args(root, **override):
    frame = root / "frame"
    args = {
        "--color": frame / "color.png",
        "--depth": frame / "depth.png",
        "--intrinsics": frame / "intrinsics.json",
        "--box": frame / "box.json",
        "--template": root / "tpl.npz",
    }
    args.update(override)
    out = ["pose", "estimate"]
    for k, v in args.items():
        if v is not None:
            out += [k, v]
    return out


def pose_error(pose, gt_json):
    """Position (m) and rotation (rad) error of a pose.json (path or parsed) against a gt_pose.json."""
    record = pose if isinstance(pose, dict) else json.loads(pose.read_text())
    T = np.asarray(record["pose"]["T_cam_from_obj"])
    T_true = np.asarray(json.loads(gt_json.read_text())["T_cam_from_obj"])
    return np.linalg.norm(T[:3, 3] - T_true[:3, 3]), float(rotation_angle(T[:3, :3], T_true[:3, :3]))


def test_render_template_estimate_end_to_end(cli, demo_files, tmp_path):
    out, overlay = tmp_path / "pose.json", tmp_path / "pose.png"
    res = cli(*estimate_args(demo_files), "--out", out, "--overlay", overlay)
    assert res.code == 0, res.err
    assert "pose estimate" in res.out and "translation" in res.out
    record = json.loads(out.read_text())
    validate(record, "pose")
    pos, rot = pose_error(out, demo_files / "frame" / "gt_pose.json")
    assert pos < 0.01 and rot < 0.2  # the success criterion; accuracy is measured in test_pose_filter
    assert overlay.stat().st_size > 10_000 and cv2.imread(str(overlay)) is not None
    assert record["settings"]["filter"]["particles"] == 3000 and record["box_source"] == {"source": "box"}
    # Existing outputs are not replaced without --overwrite.
    again = cli(*estimate_args(demo_files), "--out", out)
    assert again.code == 5 and "--overwrite" in again.err
    assert cli(*estimate_args(demo_files), "--out", out, "--overwrite", "-q").code == 0


def test_json_output_detections_list_and_npy_depth(cli, demo_files, tmp_path):
    frame = demo_files / "frame"
    box = json.loads((frame / "box.json").read_text())
    x1, y1, x2, y2 = box
    dets = [
        {"image_id": 1, "category_id": 3, "bbox": [x1 - 4, y1 - 4, x2 - x1 + 8, y2 - y1 + 8], "score": 0.9},
        {"image_id": 1, "category_id": 3, "bbox": [0, 0, 20, 20], "score": 0.2},
        {"image_id": 1, "category_id": 5, "bbox": [0, 0, 30, 30], "score": 0.95},
    ]
    (tmp_path / "dets.json").write_text(json.dumps(dets))
    depth = cv2.imread(str(frame / "depth.png"), cv2.IMREAD_UNCHANGED).astype(np.float64) / 1000.0
    np.save(tmp_path / "depth.npy", depth)
    res = cli(
        *estimate_args(demo_files, **{"--box": tmp_path / "dets.json", "--depth": tmp_path / "depth.npy"}),
        "--category",
        3,
        "--json",
    )
    assert res.code == 0, res.err
    record = json.loads(res.out)
    assert record["box_source"] == {"source": "detections", "index": 0, "category_id": 3, "score": 0.9}
    pos, rot = pose_error(record, frame / "gt_pose.json")
    assert pos < 0.01 and rot < 0.2  # the success criterion; accuracy is measured in test_pose_filter
    several = cli(*estimate_args(demo_files, **{"--box": tmp_path / "dets.json"}))
    assert several.code == 7 and "several categories [3, 5]" in several.err
    missing = cli(*estimate_args(demo_files, **{"--box": tmp_path / "dets.json"}), "--category", 9)
    assert missing.code == 7 and "no detection of category 9" in missing.err


def test_prior_tracking_and_no_box(cli, demo_files, tmp_path):
    first = tmp_path / "first.json"
    assert cli(*estimate_args(demo_files), "--out", first, "-q").code == 0
    tracked = tmp_path / "tracked.json"
    res = cli(*estimate_args(demo_files), "--prior", first, "--out", tracked, "-q")
    assert res.code == 0, res.err
    record = json.loads(tracked.read_text())
    assert record["inputs"]["prior"] == str(first) and record["filter"]["iterations"] == 3
    assert pose_error(tracked, demo_files / "frame" / "gt_pose.json")[0] < 0.01
    whole = tmp_path / "whole.json"
    res = cli(*estimate_args(demo_files, **{"--box": None}), "--no-box", "--particles", 1500, "--out", whole, "-q")
    assert res.code == 0, res.err
    assert json.loads(whole.read_text())["box_xyxy"] is None


def test_help_texts(cli):
    for args, words in [
        (("pose", "--help"), ("template", "estimate", "render")),
        (
            ("pose", "estimate", "--help"),
            (
                "--color",
                "--depth",
                "millimetres",
                "--intrinsics",
                "--box",
                "--category",
                "--particles",
                "--no-box",
                "--refine-icp",
                "--prior",
                "--seed",
                "--json",
            ),
        ),
        (("pose", "template", "--help"), ("--mesh", "--scan", "--keypoints", "farthest point")),
        (("pose", "render", "--help"), ("--object", "gt_pose.json")),
    ]:
        res = cli(*args)
        assert res.code == 0
        for w in words:
            assert w in res.out, (args, w)


def _write(path, text):
    path.write_text(text)
    return path


def _bad(cli, args, code, *fragments):
    res = cli(*args)
    assert res.code == code, (res.code, res.err)
    assert res.err.startswith("error: ") and res.err.count("\n") == 1, res.err
    assert "Traceback" not in res.err
    for f in fragments:
        assert f in res.err, (f, res.err)


def test_bad_frame_inputs(cli, demo_files, tmp_path):
    frame = demo_files / "frame"
    small = tmp_path / "small_depth.png"
    cv2.imwrite(str(small), cv2.imread(str(frame / "depth.png"), cv2.IMREAD_UNCHANGED)[:-10])
    out = tmp_path / "never.json"
    _bad(
        cli,
        estimate_args(demo_files, **{"--depth": small}) + ["--out", out],
        7,
        "small_depth.png",
        "differs from colour size",
    )
    not3 = _write(tmp_path / "k23.json", "[[525, 0, 319.5], [0, 525, 239.5]]")
    _bad(cli, estimate_args(demo_files, **{"--intrinsics": not3}), 7, "k23.json", "3x3")
    negative = _write(tmp_path / "kneg.json", "[[-525, 0, 319.5], [0, 525, 239.5], [0, 0, 1]]")
    _bad(cli, estimate_args(demo_files, **{"--intrinsics": negative}), 7, "kneg.json", "positive")
    outside = _write(tmp_path / "outside.json", "[700, 10, 760, 60]")
    _bad(cli, estimate_args(demo_files, **{"--box": outside}), 7, "outside.json", "outside the 640x480 image")
    zero = tmp_path / "holes.png"
    depth = cv2.imread(str(frame / "depth.png"), cv2.IMREAD_UNCHANGED)
    depth[:, :] = 0
    cv2.imwrite(str(zero), depth)
    _bad(cli, estimate_args(demo_files, **{"--depth": zero}), 7, "box.json", "no valid depth")
    eight_bit = tmp_path / "depth8.png"
    cv2.imwrite(str(eight_bit), np.zeros((480, 640), np.uint8))
    _bad(cli, estimate_args(demo_files, **{"--depth": eight_bit}), 7, "depth8.png", "16-bit")
    _bad(cli, estimate_args(demo_files, **{"--color": tmp_path / "nope.png"}), 7, "nope.png", "not found")
    broken = _write(tmp_path / "broken.json", "[1, 2,")
    _bad(cli, estimate_args(demo_files, **{"--box": broken}), 7, "broken.json", "malformed JSON")
    _bad(cli, estimate_args(demo_files, **{"--box": None}), 2, "--no-box")
    assert not out.exists()


PLY_HEADER = "ply\nformat ascii 1.0\nelement vertex {nv}\nproperty float x\nproperty float y\nproperty float z\nelement face {nf}\nproperty list uchar int vertex_indices\nend_header\n"


def test_bad_meshes_and_templates(cli, demo_files, tmp_path):
    empty = _write(tmp_path / "empty.ply", PLY_HEADER.format(nv=3, nf=0) + "0 0 0\n0.1 0 0\n0 0.1 0\n")
    _bad(cli, ["pose", "template", "--mesh", empty, "--out", tmp_path / "t.npz"], 7, "empty.ply", "empty")
    line = _write(
        tmp_path / "line.ply", PLY_HEADER.format(nv=3, nf=1) + "0 0 0\n0.05 0.05 0.05\n0.1 0.1 0.1\n3 0 1 2\n"
    )
    _bad(cli, ["pose", "template", "--mesh", line, "--out", tmp_path / "t.npz"], 7, "line.ply", "degenerate")
    mesh = demo_files / "frame" / "mesh.ply"
    _bad(
        cli,
        ["pose", "template", "--mesh", mesh, "--out", tmp_path / "t.npz", "--keypoints", 100000],
        7,
        "mesh.ply",
        "fewer than the 100000 keypoints",
    )
    _bad(cli, ["pose", "template", "--mesh", mesh, "--out", tmp_path / "t.txt"], 2, ".npz")
    assert not (tmp_path / "t.npz").exists()
    _bad(cli, estimate_args(demo_files, **{"--template": tmp_path / "absent.npz"}), 7, "absent.npz", "not found")
    # The template written by the fixture is not replaced without --overwrite.
    _bad(cli, ["pose", "template", "--mesh", mesh, "--out", demo_files / "tpl.npz"], 5, "tpl.npz", "--overwrite")


def test_template_with_a_scan(cli, demo_files, tmp_path):
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(demo_files / "frame" / "mesh.ply"))
    cloud = mesh.sample_points_uniformly(3000)
    pts = np.asarray(cloud.points)
    keep = pts[:, 0] > 0
    scan = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[keep] + [0.002, -0.001, 0.0]))
    scan.colors = o3d.utility.Vector3dVector(np.asarray(cloud.colors)[keep])
    o3d.io.write_point_cloud(str(tmp_path / "scan.ply"), scan)
    res = cli(
        "pose",
        "template",
        "--mesh",
        demo_files / "frame" / "mesh.ply",
        "--scan",
        tmp_path / "scan.ply",
        "--out",
        tmp_path / "merged.npz",
        "--json",
    )
    assert res.code == 0, res.err
    summary = json.loads(res.out)
    assert len(summary["scan_icp_fitness"]) == 1 and summary["scan_icp_fitness"][0] > 0.9
    assert (tmp_path / "merged.ply").exists()
