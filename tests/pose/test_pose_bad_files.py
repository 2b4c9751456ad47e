"""The same malformed PCD gives the same one line (exit 7, nothing written) in every pose command that reads one
(estimate --cloud, template --cloud, template --scan) and in `read_pcd`; a template or mesh in millimetres is
refused before its voxel field is allocated."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_one_line_error

from pointglip_data.errors import PoseInputError
from pointglip_data.pose.pcd import read_pcd

HEADER = (
    "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\nWIDTH {w}\nHEIGHT {h}\n"
    "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {p}\nDATA ascii\n"
)
BODY = "".join(f"{0.01 * i} 0.02 0.5 {255 << 16}\n" for i in range(4))

# header values -> the message after "<file>: "
CASES = {
    "empty WIDTH": (dict(w="", h="1", p="4"), "PCD header field WIDTH must be one integer, got none"),
    "empty HEIGHT": (dict(w="4", h="", p="4"), "PCD header field HEIGHT must be one integer, got none"),
    "empty POINTS": (dict(w="4", h="1", p=""), "PCD header field POINTS must be one integer, got none"),
    "two WIDTH values": (dict(w="2 2", h="1", p="4"), "PCD header field WIDTH must be one integer, got ['2', '2']"),
    "WIDTH not a number": (dict(w="four", h="1", p="4"), "PCD header field WIDTH must be integers, got ['four']"),
    "POINTS not WIDTH x HEIGHT": (dict(w="4", h="1", p="5"), "PCD header POINTS 5 is not WIDTH 4 x HEIGHT 1"),
    "HEIGHT 0": (dict(w="4", h="0", p="0"), "PCD header POINTS 0 is not WIDTH 4 x HEIGHT 0"),
}


def _commands(bad, demo, out):
    mesh = demo / "frame" / "mesh.ply"
    yield "estimate --cloud", ("pose", "estimate", "--cloud", bad, "--box", demo / "frame" / "box.json",
                               "--template", demo / "tpl.npz", "--out", out / "pose.json")  # fmt: skip
    yield "template --cloud", ("pose", "template", "--cloud", bad, "--out", out / "t.npz")
    yield "template --scan", ("pose", "template", "--mesh", mesh, "--scan", bad, "--out", out / "t.npz")


@pytest.mark.parametrize("case", list(CASES))
def test_a_malformed_pcd_header_gives_one_line_everywhere(cli, demo_files, tmp_path, case):
    values, message = CASES[case]
    bad = tmp_path / "bad.pcd"
    bad.write_text(HEADER.format(**values) + BODY)
    with pytest.raises(PoseInputError) as info:
        read_pcd(bad)
    assert str(info.value) == f"{bad}: {message}"
    ran = []
    for label, args in _commands(bad, demo_files, tmp_path / "out"):
        r = cli(*args)
        line = assert_one_line_error(r, PoseInputError.exit_code, str(bad))
        assert line == f"error: {bad}: {message}", (label, line)
        assert not (tmp_path / "out").exists(), label
        ran.append(label)
    assert len(ran) == 3


def test_a_template_in_millimetres_is_refused_before_allocating(cli, demo_files, tmp_path):
    # the same l_block mesh with its coordinates in mm: a voxel field of ~230 TiB if it were built
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(demo_files / "frame" / "mesh.ply"))
    mesh.scale(1000.0, center=np.zeros(3))
    mm = tmp_path / "mesh_mm.ply"
    o3d.io.write_triangle_mesh(str(mm), mesh)
    r = cli("pose", "template", "--mesh", mm, "--out", tmp_path / "out" / "t.npz")
    assert_one_line_error(r, PoseInputError.exit_code, f"{mm}: the object is ")
    assert "in millimetres?" in r.err and not (tmp_path / "out").exists()
    # a template file written in mm (by another tool) is refused when it is read, before the field is built
    with np.load(demo_files / "tpl.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["points_obj"] = arrays["points_obj"] * 1000
    tpl = tmp_path / "tpl_mm.npz"
    np.savez(tpl, **arrays)
    frame = demo_files / "frame"
    args = ["--color", frame / "color.png", "--depth", frame / "depth.png", "--intrinsics", frame / "intrinsics.json"]
    r = cli("pose", "estimate", *args, "--box", frame / "box.json", "--template", tpl, "--out", tmp_path / "p.json")
    assert_one_line_error(r, PoseInputError.exit_code, f"{tpl}: array 'points_obj': the object is ")
    assert not (tmp_path / "p.json").exists()


def test_the_field_guard_names_the_template():
    from pointglip_data.pose.config import LikelihoodSettings
    from pointglip_data.pose.likelihood import build_field
    from pointglip_data.pose.records import Template

    pts = np.array([[0.0, 0, 0], [2.9, 2.9, 2.9]])  # within the extent check, far too fine a field
    tpl = Template(pts, np.ones((2, 3)) / 2, np.eye(3)[:2], np.zeros(2), np.arange(2), 0.004, 0.012, name="big")
    with pytest.raises(PoseInputError, match="template 'big': its voxel field would hold"):
        build_field(tpl, LikelihoodSettings(field_resolution_m=0.0005))


_T = np.eye(4)
_T[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
_T[:3, 3] = [0.05, -0.02, 0.6]
_REFLECT = _T.copy()
_REFLECT[:3, 2] *= -1
_ZERO = _T.copy()
_ZERO[:3, :3] = 0

# a bad T_cam_from_obj -> the message after "<file>: field '<field>'"
MATRIX_CASES = {
    "transposed": (_T.T, ": the bottom row is [0.05, -0.02, 0.6, 1.0], not [0, 0, 0, 1] (a transposed matrix?)"),
    "zero rotation": (_ZERO, " does not hold a rotation"),
    "a reflection": (_REFLECT, " does not hold a rotation"),
    "3x3": (_T[:3, :3], " must be a finite 4x4 matrix"),
}


@pytest.mark.parametrize("case", list(MATRIX_CASES))
def test_pose_score_checks_both_matrices(cli, tmp_path, case):
    import json

    matrix, message = MATRIX_CASES[case]
    good_pose, good_truth = tmp_path / "pose.json", tmp_path / "gt_pose.json"
    good_pose.write_text(json.dumps({"pose": {"T_cam_from_obj": _T.tolist()}}))
    good_truth.write_text(json.dumps({"T_cam_from_obj": _T.tolist(), "symmetry": "none"}))
    assert cli("pose", "score", good_pose, good_truth, "--json").code == 0
    bad_pose, bad_truth = tmp_path / "bad_pose.json", tmp_path / "bad_truth.json"
    bad_pose.write_text(json.dumps({"pose": {"T_cam_from_obj": matrix.tolist()}}))
    bad_truth.write_text(json.dumps({"T_cam_from_obj": matrix.tolist(), "symmetry": "none"}))
    for args, where in (
        ((good_pose, bad_truth), f"{bad_truth}: field 'T_cam_from_obj'"),
        ((bad_pose, good_truth), f"{bad_pose}: field 'pose.T_cam_from_obj'"),
    ):
        r = cli("pose", "score", *args)
        line = assert_one_line_error(r, PoseInputError.exit_code)
        assert line.startswith(f"error: {where}{message}"), line


def test_a_compressed_pcd_announcing_more_than_lzf_can_hold(tmp_path):
    # POINTS of a billion points over a few bytes of stream: refused before numpy is asked for gigabytes
    import struct

    n = 200_000_000
    head = HEADER.format(w=n, h=1, p=n).replace("DATA ascii", "DATA binary_compressed").encode()
    bad = tmp_path / "huge.pcd"
    bad.write_bytes(head + struct.pack("<II", 16, n * 16) + b"\x00" * 16)
    with pytest.raises(PoseInputError, match="more than LZF can expand"):
        read_pcd(bad)
