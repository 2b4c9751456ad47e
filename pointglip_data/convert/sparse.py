"""The sparse depth format: each camera's projected, densified points, losslessly, one .npz per keyframe.

Per camera `CAM/u` and `CAM/v` hold round(px * 32) + 2048 as uint16 (pixels on the 1/32 grid the converter uses,
offset so that points just outside the image stay non-negative), `CAM/depth` holds round(m * 256) as uint16
(the KITTI scale), and `meta` (JSON) gives each camera's output size and intrinsic and the splat settings.
`render_sparse` rebuilds the dense map with the same splat, so it equals the 16-bit PNG exactly.
About 6 bytes a point, against ~2 bytes a pixel for a dense map.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pointglip_data.convert.splat import splat_depth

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


def encode_sparse(views: list, size_x: int, size_y: int, splat: str) -> bytes:
    """Bytes of a .npz holding `views` (CameraView-like: camera, uv, depth, width, height, intrinsic).

    Written with fixed zip timestamps, so identical inputs give identical bytes.
    """
    meta = {
        "format": "pointglip-sparse-depth/1",
        "uv_scale": UV_SCALE,
        "uv_offset": UV_OFFSET,
        "depth_scale": DEPTH_SCALE,
        "size_x": size_x,
        "size_y": size_y,
        "splat": splat,
        "cameras": {v.camera: {"width": v.width, "height": v.height, "intrinsic": v.intrinsic.tolist()} for v in views},
    }
    arrays: dict[str, np.ndarray] = {"meta": np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)}
    for v in views:
        arrays[f"{v.camera}/u"] = _store_uv(v.uv[:, 0])
        arrays[f"{v.camera}/v"] = _store_uv(v.uv[:, 1])
        arrays[f"{v.camera}/depth"] = np.round(v.depth * DEPTH_SCALE).astype(np.uint16)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name, arr in arrays.items():
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            payload = io.BytesIO()
            np.lib.format.write_array(payload, np.ascontiguousarray(arr), allow_pickle=False)
            zf.writestr(info, payload.getvalue())
    return buf.getvalue()


def load_sparse(path: str | os.PathLike[str]) -> dict[str, SparseView]:
    """camera -> SparseView of one keyframe's sparse file."""
    with np.load(Path(path), allow_pickle=False) as z:
        meta = json.loads(bytes(z["meta"]).decode())
        out = {}
        for cam, info in meta["cameras"].items():
            u = (z[f"{cam}/u"].astype(np.float64) - meta["uv_offset"]) / meta["uv_scale"]
            v = (z[f"{cam}/v"].astype(np.float64) - meta["uv_offset"]) / meta["uv_scale"]
            d = z[f"{cam}/depth"].astype(np.float64) / meta["depth_scale"]
            out[cam] = SparseView(
                cam, np.stack([u, v], axis=1), d, info["width"], info["height"], np.array(info["intrinsic"]),
                meta["size_x"], meta["size_y"], meta["splat"],
            )  # fmt: skip
    return out


def render_sparse(path: str | os.PathLike[str], camera: str, **overrides) -> np.ndarray:
    """Dense depth map (float32 metres) of one camera of a sparse file, splatted on the fly."""
    return load_sparse(path)[camera].render(**overrides)
