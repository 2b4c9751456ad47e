"""PCD files (every encoding, against Open3D's reader and writer), LZF, and RGB-D frames from organized clouds."""

from __future__ import annotations

import numpy as np
import pytest

from pointglip_data.errors import PoseInputError
from pointglip_data.pose.cloud import (
    frame_from_organized_cloud,
    intrinsics_from_organized_cloud,
    organized_cloud_from_frame,
)
from pointglip_data.pose.lzf import LzfError, lzf_compress, lzf_decompress
from pointglip_data.pose.pcd import ENCODINGS, PointCloud, read_pcd, write_pcd
from pointglip_data.pose.records import RGBDFrame

K = np.array([[525.0, 0.0, 31.5], [0.0, 530.0, 23.5], [0.0, 0.0, 1.0]])


def organized_frame(rng, h=48, w=64, holes=0.2):
    """A frame of a tilted plane with random colours and `holes` of its pixels without depth."""
    v, u = np.mgrid[0:h, 0:w]
    depth = (0.8 + 0.002 * u + 0.001 * v).astype(np.float32)
    depth[rng.random((h, w)) < holes] = 0
    color = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    return RGBDFrame.checked(color, depth, K)


@pytest.mark.parametrize(
    "data",
    [b"", b"a", b"abc", b"ab" * 5000, bytes(range(256)) * 40, "random", "runs"],
)
def test_lzf_round_trip(data):
    rng = np.random.default_rng(0)
    if data == "random":
        data = rng.integers(0, 256, 20000, dtype=np.uint8).tobytes()
    elif data == "runs":  # what NaN-padded float fields look like
        data = np.repeat(rng.integers(0, 4, 800, dtype=np.uint8), rng.integers(1, 300, 800)).tobytes()
    packed = lzf_compress(data)
    assert lzf_decompress(packed, len(data)).tobytes() == data
    if len(data) > 5000 and data[:2] == b"ab":
        assert len(packed) < len(data) / 20  # repeats become back references


def test_lzf_rejects_corrupt_streams():
    data = (b"pointglip " * 200) + bytes(range(200))
    packed = lzf_compress(data)
    with pytest.raises(LzfError, match="ends inside"):
        lzf_decompress(packed[:-5], len(data))
    with pytest.raises(LzfError, match="more than"):
        lzf_decompress(packed, len(data) - 10)
    with pytest.raises(LzfError, match="announced"):
        lzf_decompress(packed, len(data) + 10)
    with pytest.raises(LzfError, match="before the start"):
        lzf_decompress(bytes([0xE0, 0x00, 0xFF]), 50)  # a back reference as the first token


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_write_read_every_encoding_and_open3d_agrees(tmp_path, encoding):
    o3d = pytest.importorskip("open3d")
    rng = np.random.default_rng(1)
    cloud = organized_cloud_from_frame(organized_frame(rng))
    path = tmp_path / f"c_{encoding}.pcd"
    write_pcd(path, cloud.points, cloud.colors, width=cloud.width, height=cloud.height, encoding=encoding)
    back = read_pcd(path)
    assert (back.width, back.height) == (64, 48) and back.organized
    np.testing.assert_array_equal(np.isnan(back.points), np.isnan(cloud.points))
    np.testing.assert_allclose(np.nan_to_num(back.points), np.nan_to_num(cloud.points), rtol=1e-6)
    np.testing.assert_array_equal(back.colors, cloud.colors)
    # Open3D reads our files (binary and compressed: its LZF decoder accepts our stream) ...
    theirs = o3d.io.read_point_cloud(str(path), remove_nan_points=False, remove_infinite_points=False)
    ok = cloud.valid
    np.testing.assert_allclose(np.asarray(theirs.points)[ok], cloud.points[ok], rtol=1e-6)
    if encoding != "ascii":  # Open3D parses an ascii rgb as a float; PCL (and we) write it as the integer word
        np.testing.assert_allclose(np.asarray(theirs.colors)[ok] * 255, cloud.colors[ok], atol=0.01)
    # ... and we read Open3D's.
    valid_cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points[ok].astype(np.float64)))
    valid_cloud.colors = o3d.utility.Vector3dVector(cloud.colors[ok] / 255.0)
    o3d_path = tmp_path / f"o3d_{encoding}.pcd"
    o3d.io.write_point_cloud(
        str(o3d_path), valid_cloud, write_ascii=encoding == "ascii", compressed=encoding == "binary_compressed"
    )
    mine = read_pcd(o3d_path)
    np.testing.assert_allclose(mine.points, cloud.points[ok], rtol=1e-6)
    np.testing.assert_array_equal(mine.colors, cloud.colors[ok])


def test_rgba_as_uint_and_separate_channels_and_float_ascii(tmp_path):
    """PCL's rgba (TYPE U) and an older ascii writer's float-printed rgb read as the same colours."""
    rgb = np.array([[255, 0, 0], [0, 128, 255], [12, 34, 56]], dtype=np.uint32)
    word = (255 << 24) | (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
    header = "VERSION 0.7\nFIELDS x y z {f}\nSIZE 4 4 4 {s}\nTYPE F F F {t}\nCOUNT 1 1 1 {c}\nWIDTH 3\nHEIGHT 1\nPOINTS 3\nDATA {d}\n"
    xyz = np.array([[0.1, 0.2, 1.0], [0.0, 0.0, 2.0], [np.nan, np.nan, np.nan]], dtype=np.float32)
    rec = np.zeros(3, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgba", "<u4")])
    rec["x"], rec["y"], rec["z"], rec["rgba"] = xyz[:, 0], xyz[:, 1], xyz[:, 2], word
    (tmp_path / "u.pcd").write_bytes(header.format(f="rgba", s=4, t="U", c=1, d="binary").encode() + rec.tobytes())
    # An rgb float holding 0x00RRGGBB (an opaque word's float is a NaN, hence PCL's integer form).
    floats = (word & 0xFFFFFF).view(np.float32)
    lines = "".join(f"{x} {y} {z} {float(f):.9g}\n" for (x, y, z), f in zip(xyz, floats))
    (tmp_path / "f.pcd").write_text(header.format(f="rgb", s=4, t="F", c=1, d="ascii") + lines)
    sep = "".join(f"{x} {y} {z} {r} {g} {b}\n" for (x, y, z), (r, g, b) in zip(xyz, rgb))
    (tmp_path / "s.pcd").write_text(
        "VERSION 0.7\nFIELDS x y z r g b\nSIZE 4 4 4 1 1 1\nTYPE F F F U U U\nWIDTH 3\nHEIGHT 1\nPOINTS 3\nDATA ascii\n"
        + sep
    )
    for name in ("u.pcd", "f.pcd", "s.pcd"):
        cloud = read_pcd(tmp_path / name)
        np.testing.assert_array_equal(cloud.colors, rgb, err_msg=name)
        assert np.isnan(cloud.points[2]).all() and cloud.valid.tolist() == [True, True, False]


def test_bad_pcd_files_name_the_field(tmp_path):
    rng = np.random.default_rng(2)
    cloud = organized_cloud_from_frame(organized_frame(rng))
    args = dict(width=cloud.width, height=cloud.height)
    write_pcd(tmp_path / "bin.pcd", cloud.points, cloud.colors, encoding="binary", **args)
    write_pcd(tmp_path / "lzf.pcd", cloud.points, cloud.colors, encoding="binary_compressed", **args)
    write_pcd(tmp_path / "nocolor.pcd", cloud.points, None, encoding="binary", **args)
    raw, packed = (tmp_path / "bin.pcd").read_bytes(), (tmp_path / "lzf.pcd").read_bytes()
    (tmp_path / "short.pcd").write_bytes(raw[: len(raw) - 100])
    (tmp_path / "short_lzf.pcd").write_bytes(packed[: len(packed) // 2])
    body = packed.index(b"DATA binary_compressed\n") + len("DATA binary_compressed\n") + 8
    corrupt = bytearray(packed)
    corrupt[body + 10 : body + 30] = b"\xff" * 20  # back references far before the start, lengths beyond the end
    (tmp_path / "corrupt_lzf.pcd").write_bytes(bytes(corrupt))
    (tmp_path / "text.pcd").write_text("hello\nworld\n")
    (tmp_path / "enc.pcd").write_bytes(raw.replace(b"DATA binary", b"DATA zstd", 1))
    cases = {
        "short.pcd": "truncated",
        "short_lzf.pcd": "truncated",
        "corrupt_lzf.pcd": "corrupt",
        "nocolor.pcd": "no colour field",
        "text.pcd": "not a PCD file",
        "enc.pcd": "field DATA",
        "absent.pcd": "not found",
    }
    for name, fragment in cases.items():
        with pytest.raises(PoseInputError, match=fragment) as info:
            read_pcd(tmp_path / name)
        assert name in str(info.value)
    assert read_pcd(tmp_path / "nocolor.pcd", require_color=False).colors is None


def test_intrinsics_from_an_organized_cloud():
    rng = np.random.default_rng(3)
    frame = organized_frame(rng)
    cloud = organized_cloud_from_frame(frame)
    fit = intrinsics_from_organized_cloud(cloud)
    np.testing.assert_allclose(fit.intrinsic, K, atol=1e-3)
    assert fit.rms_px < 1e-3 and fit.points == int(cloud.valid.sum())
    rebuilt, fit2 = frame_from_organized_cloud(cloud)
    np.testing.assert_allclose(rebuilt.depth_m, frame.depth_m, atol=1e-6)
    np.testing.assert_array_equal(rebuilt.color, frame.color)
    # Given intrinsics are used as they are (no fit).
    _, none = frame_from_organized_cloud(cloud, K)
    assert none is None and fit2 is not None


def test_clouds_that_are_not_pinhole_frames_are_refused():
    rng = np.random.default_rng(4)
    cloud = organized_cloud_from_frame(organized_frame(rng))
    shuffled = PointCloud(rng.permutation(cloud.points), cloud.colors, cloud.width, cloud.height, cloud.viewpoint)
    with pytest.raises(PoseInputError, match="not a pinhole projection"):
        intrinsics_from_organized_cloud(shuffled, "s.pcd")
    flat = PointCloud(cloud.points, cloud.colors, cloud.width * cloud.height, 1, cloud.viewpoint)
    with pytest.raises(PoseInputError, match="unorganized"):
        frame_from_organized_cloud(flat, None, "u.pcd")
    nan = PointCloud(np.full_like(cloud.points, np.nan), cloud.colors, cloud.width, cloud.height, cloud.viewpoint)
    with pytest.raises(PoseInputError, match="all NaN"):
        frame_from_organized_cloud(nan, None, "n.pcd")


def test_unorganized_cloud_with_intrinsics_is_projected():
    rng = np.random.default_rng(5)
    frame = organized_frame(rng, holes=0.0)
    cloud = organized_cloud_from_frame(frame)
    flat = PointCloud(cloud.points, cloud.colors, cloud.width * cloud.height, 1, cloud.viewpoint)
    projected, fit = frame_from_organized_cloud(flat, K)
    assert fit is None and projected.depth_m.shape == (48, 64)
    np.testing.assert_allclose(projected.depth_m, frame.depth_m, atol=1e-6)
