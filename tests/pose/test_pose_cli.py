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
        (("pose", "--help"), ("template", "estimate", "render", "score", "pose score pose.json", "--cloud")),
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
        (
            ("pose", "template", "--help"),
            ("--mesh", "--scan", "--cloud", "--cloud-pose", "--keypoints", "farthest point"),
        ),
        (("pose", "render", "--help"), ("--object", "gt_pose.json", "scene.pcd")),
        (("pose", "score", "--help"), ("gt_pose.json", "--json", "0.2 rad")),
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


def test_score_against_the_rendered_truth(cli, demo_files, tmp_path):
    out = tmp_path / "pose.json"
    assert cli(*estimate_args(demo_files), "--out", out, "-q").code == 0
    truth = demo_files / "frame" / "gt_pose.json"
    res = cli("pose", "score", out, truth, "--json")
    assert res.code == 0, res.err
    scores = json.loads(res.out)
    pos, rot = pose_error(out, truth)
    assert abs(scores["position_error_m"] - pos) < 1e-6 and abs(scores["rotation_error_rad"] - rot) < 1e-6
    assert scores["success"] is True and scores["thresholds"] == {"position_m": 0.01, "rotation_rad": 0.2}
    table = cli("pose", "score", out, truth)
    assert table.code == 0 and "position error (mm)" in table.out
    # A pose 5 cm off fails; a truth without the matrix, or not JSON, is a one-line error.
    record = json.loads(out.read_text())
    record["pose"]["T_cam_from_obj"][0][3] += 0.05
    far = _write(tmp_path / "far.json", json.dumps(record))
    assert json.loads(cli("pose", "score", far, truth, "--json").out)["success"] is False
    _bad(cli, ["pose", "score", out, _write(tmp_path / "t.json", '{"object": "x"}')], 7, "t.json", "T_cam_from_obj")
    _bad(cli, ["pose", "score", out, _write(tmp_path / "t2.json", "[1,")], 7, "t2.json")
    _bad(cli, ["pose", "score", out, truth, "--symmetry", "round"], 2, "--symmetry")


def test_the_rendered_scene_pcd_gives_the_png_frames_pose(cli, demo_files, tmp_path):
    frame = demo_files / "frame"
    res = cli("pose", "estimate", "--cloud", frame / "scene.pcd", "--box", frame / "box.json", "--template",
              demo_files / "tpl.npz", "--json")  # fmt: skip
    assert res.code == 0, res.err
    record = json.loads(res.out)
    K = np.asarray(json.loads((frame / "intrinsics.json").read_text()))
    np.testing.assert_allclose(record["intrinsics"]["K"], K, atol=1e-3)
    pos, rot = pose_error(record, frame / "gt_pose.json")
    assert pos < 0.01 and rot < 0.2
    # --cloud with --color is a usage error; neither is one too.
    _bad(cli, ["pose", "estimate", "--cloud", frame / "scene.pcd", "--color", frame / "color.png", "--box",
               frame / "box.json", "--template", demo_files / "tpl.npz"], 2, "--cloud")  # fmt: skip
    _bad(cli, ["pose", "estimate", "--box", frame / "box.json", "--template", demo_files / "tpl.npz"], 2, "--cloud")


def test_bad_cloud_inputs(cli, demo_files, tmp_path):
    """Each bad point-cloud input: exit 7, one line naming the file and the field, nothing written."""
    from pointglip_data.pose.pcd import read_pcd, write_pcd

    frame = demo_files / "frame"
    scene = read_pcd(frame / "scene.pcd")
    out = tmp_path / "never.json"
    box = frame / "box.json"

    def estimate(cloud, box_path=box):
        return ["pose", "estimate", "--cloud", cloud, "--box", box_path, "--template", demo_files / "tpl.npz",
                "--out", out]  # fmt: skip

    shape = dict(width=scene.width, height=scene.height)
    write_pcd(tmp_path / "nocolor.pcd", scene.points, None, **shape)
    _bad(cli, estimate(tmp_path / "nocolor.pcd"), 7, "nocolor.pcd", "no colour field")
    write_pcd(tmp_path / "flat.pcd", scene.points, scene.colors)  # HEIGHT 1
    _bad(cli, estimate(tmp_path / "flat.pcd"), 7, "flat.pcd", "unorganized", "--intrinsics")
    write_pcd(tmp_path / "nan.pcd", np.full_like(scene.points, np.nan), scene.colors, **shape)
    _bad(cli, estimate(tmp_path / "nan.pcd"), 7, "nan.pcd", "all NaN")
    for encoding in ("binary", "binary_compressed"):
        write_pcd(tmp_path / f"{encoding}.pcd", scene.points, scene.colors, encoding=encoding, **shape)
        raw = (tmp_path / f"{encoding}.pcd").read_bytes()
        (tmp_path / f"cut_{encoding}.pcd").write_bytes(raw[: len(raw) * 2 // 3])
        _bad(cli, estimate(tmp_path / f"cut_{encoding}.pcd"), 7, f"cut_{encoding}.pcd", "truncated")
    raw = bytearray((tmp_path / "binary_compressed.pcd").read_bytes())
    start = raw.index(b"DATA binary_compressed\n") + 31
    raw[start : start + 64] = bytes(range(192, 256))  # back references before the start of the output
    (tmp_path / "corrupt.pcd").write_bytes(bytes(raw))
    _bad(cli, estimate(tmp_path / "corrupt.pcd"), 7, "corrupt.pcd", "corrupt")
    # A box over pixels without any reading.
    holes = scene.points.copy().reshape(scene.height, scene.width, 3)
    holes[:240, :320] = np.nan
    write_pcd(tmp_path / "holes.pcd", holes.reshape(-1, 3), scene.colors, **shape)
    dark = _write(tmp_path / "dark_box.json", "[10, 10, 200, 200]")
    _bad(cli, estimate(tmp_path / "holes.pcd", dark), 7, "dark_box.json", "no valid depth")
    assert not out.exists()


def test_bad_template_scans(cli, demo_files, tmp_path):
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(demo_files / "frame" / "mesh.ply"))
    cloud = mesh.sample_points_uniformly(4000)
    o3d.io.write_point_cloud(str(tmp_path / "near.ply"), cloud)
    cloud.translate([0.5, 0.0, 0.0])
    o3d.io.write_point_cloud(str(tmp_path / "far.ply"), cloud)
    out = tmp_path / "t.npz"
    _bad(cli, ["pose", "template", "--cloud", tmp_path / "near.ply", "--cloud", tmp_path / "far.ply", "--out", out],
         7, "far.ply", "registration failed")  # fmt: skip
    grey = o3d.geometry.PointCloud(cloud.points)
    o3d.io.write_point_cloud(str(tmp_path / "grey.ply"), grey)
    _bad(cli, ["pose", "template", "--cloud", tmp_path / "grey.ply", "--out", out], 7, "grey.ply", "colour")
    _bad(cli, ["pose", "template", "--cloud", tmp_path / "near.ply", "--mesh", demo_files / "frame" / "mesh.ply",
               "--out", out], 2, "--mesh")  # fmt: skip
    assert not out.exists() and not out.with_suffix(".ply").exists()


def test_audited_inputs(cli, demo_files, tmp_path):
    """The audit's list: a template cut to half its bytes, a three-number box, a garbage template, --depth-scale 0."""
    raw = (demo_files / "tpl.npz").read_bytes()
    half = tmp_path / "half.npz"
    half.write_bytes(raw[: len(raw) // 2])
    _bad(cli, estimate_args(demo_files, **{"--template": half}), 7, "half.npz", "not a template .npz")
    three = _write(tmp_path / "three.json", "[10, 20, 30]")
    _bad(cli, estimate_args(demo_files, **{"--box": three}), 7, "three.json", "expected 4 numbers")
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"\x93NUMPY" + bytes(range(256)) * 4)
    res = cli(*estimate_args(demo_files, **{"--template": garbage}))
    assert res.code == 7 and "garbage.npz" in res.err and "allow_pickle" not in res.err, res.err
    _bad(cli, estimate_args(demo_files) + ["--depth-scale", "0"], 2, "--depth-scale")
    _bad(cli, estimate_args(demo_files) + ["--depth-scale", "-5"], 2, "--depth-scale")


def test_no_third_party_noise_on_stderr(demo_files, tmp_path):
    """Open3D prints its own lines (RPly, [Open3D WARNING]) from C++ to file descriptor 2: run the CLI in a
    subprocess and read the whole stderr."""
    import subprocess
    import sys

    bad_ply = _write(tmp_path / "bad.ply", "this is not a mesh\n")
    bad_obj = _write(tmp_path / "bad.obj", "x\n")
    for mesh, fragment in ((bad_ply, "not a PLY file"), (bad_obj, "empty")):
        proc = subprocess.run(
            [sys.executable, "-m", "pointglip_data.cli.main", "pose", "template", "--mesh", str(mesh), "--out",
             str(tmp_path / "t.npz")],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert proc.returncode == 7, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and fragment in lines[0] and mesh.name in lines[0], proc.stderr
        assert "RPly" not in proc.stderr and "Open3D" not in proc.stderr

    from pointglip_data.pose.io import open3d_quiet

    o3d = __import__("open3d")
    before = o3d.utility.get_verbosity_level()
    with open3d_quiet():
        assert o3d.utility.get_verbosity_level() == o3d.utility.VerbosityLevel.Error
    assert o3d.utility.get_verbosity_level() == before  # set around our calls only, then restored
