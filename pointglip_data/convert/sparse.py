"""The sparse depth format: each camera's projected, densified points, losslessly, one .npz per keyframe.

Per camera `CAM/u` and `CAM/v` hold round(px * 32) + 2048 as uint16 (pixels on the 1/32 grid the converter uses,
offset so that points just outside the image stay non-negative), `CAM/depth` holds round(m * 256) as uint16
(the KITTI scale), and `meta` (JSON) gives each camera's output size and intrinsic and the splat settings.
`render_sparse` rebuilds the dense map with the same splat, so it equals the 16-bit PNG exactly.

Format 2 (written now) stores each of those integer arrays as its differences from the previous value (modulo
2^16, in the converter's point order: rings are runs of neighbouring pixels and depths), bytes regrouped
(all high bytes, then all low bytes: `(itemsize, n)` uint8) and deflated (zip method 8, zlib-ng): 6 bytes a
point become ~2 (tools/bench_convert.py), about a third of the keyframe's 16-bit PNGs. Format 1 files (the
plain arrays, stored) still load. Either is a standard .npz: `np.load` opens it.
"""

from __future__ import annotations

import io
import json
import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pointglip_data.convert.png import LEVEL, _deflater
from pointglip_data.convert.splat import splat_depth

FORMAT_1 = "pointglip-sparse-depth/1"
FORMAT = "pointglip-sparse-depth/2"

UV_SCALE = 32
UV_OFFSET = 2048  # in 1/32 px: 64 px of margin left of / above the image
DEPTH_SCALE = 256


@dataclass(frozen=True, eq=False)
class SparseView:
    camera: str
    uv: np.ndarray  # (n, 2) float64 pixels
    depth: np.ndarray  # (n,) float64 metres
    width: int
    height: int
    intrinsic: np.ndarray  # (3, 3)
    size_x: int
    size_y: int
    splat: str

    def render(self, size_x: int | None = None, size_y: int | None = None, splat: str | None = None) -> np.ndarray:
        """Dense (height, width) float32 depth map in metres; the converter's settings unless overridden."""
        return splat_depth(
            self.uv,
            self.depth,
            self.width,
            self.height,
            size_x or self.size_x,
            size_y or self.size_y,
            splat or self.splat,
        )


def _store_uv(x: np.ndarray) -> np.ndarray:
    q = np.round(np.asarray(x) * UV_SCALE).astype(np.int64) + UV_OFFSET
    if q.size and (q.min() < 0 or q.max() > 65535):
        return q.astype(np.int32)  # images wider than ~1980 px: still exact, 4 bytes
    return q.astype(np.uint16)


def _pack(values: np.ndarray) -> np.ndarray:
    """Differences modulo 2^(8 * itemsize), byte planes first: (itemsize, n) uint8."""
    a = np.ascontiguousarray(values)
    u = a.view(np.dtype(f"u{a.dtype.itemsize}"))
    d = np.diff(u, prepend=u.dtype.type(0))
    return np.ascontiguousarray(d.view(np.uint8).reshape(-1, a.dtype.itemsize).T)


def _unpack(planes: np.ndarray, dtype: str) -> np.ndarray:
    dt = np.dtype(dtype)
    u = np.ascontiguousarray(planes.T).view(np.dtype(f"u{dt.itemsize}")).reshape(-1)
    return np.cumsum(u, dtype=u.dtype).view(dt)


def _zip(members: dict[str, bytes]) -> bytes:
    """A zip archive of deflated members with fixed timestamps (identical inputs give identical bytes)."""
    out, central = [], []
    offset = 0
    for name, data in members.items():
        raw = name.encode()
        body = _deflater.compress(data, LEVEL, -15)
        crc = zlib.crc32(data)
        header = struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, 0, 8, 0, 0x21, crc, len(body), len(data), len(raw), 0)
        central.append(
            struct.pack(
                "<IHHHHHHIIIHHHHHII",
                0x02014B50,
                20,
                20,
                0,
                8,
                0,
                0x21,
                crc,
                len(body),
                len(data),
                len(raw),
                0,
                0,
                0,
                0,
                0,
                offset,
            )  # fmt: skip
            + raw
        )
        out += [header, raw, body]
        offset += len(header) + len(raw) + len(body)
    directory = b"".join(central)
    end = struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, len(central), len(central), len(directory), offset, 0)
    return b"".join(out) + directory + end


def _npy(arr: np.ndarray) -> bytes:
    payload = io.BytesIO()
    np.lib.format.write_array(payload, np.ascontiguousarray(arr), allow_pickle=False)
    return payload.getvalue()


def encode_sparse(views: list, size_x: int, size_y: int, splat: str, rendering: dict | None = None) -> bytes:
    """Bytes of a .npz (format 2) holding `views` (CameraView-like: camera, uv, depth, width, height, intrinsic);
    `rendering` (image_mode, render_min_depth, render_max_depth) is recorded for readers that render it.

    Written with fixed zip timestamps, so identical inputs give identical bytes.
    """
    meta = {
        "format": FORMAT,
        "uv_scale": UV_SCALE,
        "uv_offset": UV_OFFSET,
        "depth_scale": DEPTH_SCALE,
        "size_x": size_x,
        "size_y": size_y,
        "splat": splat,
        "cameras": {v.camera: {"width": v.width, "height": v.height, "intrinsic": v.intrinsic.tolist()} for v in views},
        "dtypes": {},
    }
    if rendering is not None:
        meta["rendering"] = rendering
    arrays: dict[str, np.ndarray] = {}
    for v in views:
        for name, values in (
            ("u", _store_uv(v.uv[:, 0])),
            ("v", _store_uv(v.uv[:, 1])),
            ("depth", np.round(v.depth * DEPTH_SCALE).astype(np.uint16)),
        ):
            meta["dtypes"][f"{v.camera}/{name}"] = values.dtype.str
            arrays[f"{v.camera}/{name}"] = _pack(values)
    members = {"meta.npy": _npy(np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8))}
    members.update({name + ".npy": _npy(arr) for name, arr in arrays.items()})
    return _zip(members)


def read_meta(path: str | os.PathLike[str]) -> dict:
    """The `meta` record of a sparse file (format, scales, splat and rendering settings, cameras)."""
    with np.load(Path(path), allow_pickle=False) as z:
        return json.loads(bytes(z["meta"]).decode())


def load_sparse(path: str | os.PathLike[str]) -> dict[str, SparseView]:
    """camera -> SparseView of one keyframe's sparse file."""
    with np.load(Path(path), allow_pickle=False) as z:
        meta = json.loads(bytes(z["meta"]).decode())
        out = {}
        for cam, info in meta["cameras"].items():
            if meta["format"] == FORMAT_1:
                raw = {k: z[f"{cam}/{k}"] for k in ("u", "v", "depth")}
            else:
                raw = {k: _unpack(z[f"{cam}/{k}"], meta["dtypes"][f"{cam}/{k}"]) for k in ("u", "v", "depth")}
            u = (raw["u"].astype(np.float64) - meta["uv_offset"]) / meta["uv_scale"]
            v = (raw["v"].astype(np.float64) - meta["uv_offset"]) / meta["uv_scale"]
            d = raw["depth"].astype(np.float64) / meta["depth_scale"]
            out[cam] = SparseView(
                cam, np.stack([u, v], axis=1), d, info["width"], info["height"], np.array(info["intrinsic"]),
                meta["size_x"], meta["size_y"], meta["splat"],
            )  # fmt: skip
    return out


def render_sparse(path: str | os.PathLike[str], camera: str, **overrides) -> np.ndarray:
    """Dense depth map (float32 metres) of one camera of a sparse file, splatted on the fly."""
    return load_sparse(path)[camera].render(**overrides)
