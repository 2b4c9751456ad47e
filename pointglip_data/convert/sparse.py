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
import zipfile
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pointglip_data.convert.png import LEVEL, _deflater
from pointglip_data.convert.splat import splat_depth
from pointglip_data.errors import PointglipError, UsageError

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
    """The `meta` record of a sparse file (format, scales, splat and rendering settings, cameras); UsageError
    naming the file for a missing, truncated or foreign one."""
    p = Path(path)
    with _opened(p) as z:
        return _meta(z, p)


def load_sparse(path: str | os.PathLike[str]) -> dict[str, SparseView]:
    """camera -> SparseView of one keyframe's sparse file. A missing, truncated or foreign file, or one whose
    members do not fit its meta, raises UsageError naming the file (and the member)."""
    p = Path(path)
    with _opened(p) as z:
        meta = _meta(z, p)
        out = {}
        for cam, info in meta["cameras"].items():
            raw = {}
            for k in ("u", "v", "depth"):
                member = f"{cam}/{k}"
                if member not in z.files:
                    raise UsageError(f"{p}: member {member!r} is missing (the meta lists camera {cam})")
                if meta["format"] == FORMAT_1:
                    raw[k] = z[member]
                else:
                    raw[k] = _unpack(z[member], meta["dtypes"][member])
            if not (raw["u"].ndim == raw["v"].ndim == raw["depth"].ndim == 1) or not (
                len(raw["u"]) == len(raw["v"]) == len(raw["depth"])
            ):
                raise UsageError(f"{p}: camera {cam}: u, v and depth hold different numbers of points")
            u = (raw["u"].astype(np.float64) - meta["uv_offset"]) / meta["uv_scale"]
            v = (raw["v"].astype(np.float64) - meta["uv_offset"]) / meta["uv_scale"]
            d = raw["depth"].astype(np.float64) / meta["depth_scale"]
            out[cam] = SparseView(
                cam, np.stack([u, v], axis=1), d, info["width"], info["height"], np.array(info["intrinsic"]),
                meta["size_x"], meta["size_y"], meta["splat"],
            )  # fmt: skip
    return out


def sparse_view(path: str | os.PathLike[str], camera: str) -> SparseView:
    """One camera of a sparse file; UsageError naming the file and the camera when the file lacks it."""
    views = load_sparse(path)
    if camera not in views:
        held = ", ".join(views) or "none"
        raise UsageError(f"{path}: no camera {camera} in this sparse depth file (it holds {held})")
    return views[camera]


_META_FIELDS = {"format": str, "uv_scale": (int, float), "uv_offset": (int, float), "depth_scale": (int, float),
                "size_x": int, "size_y": int, "splat": str, "cameras": dict}  # fmt: skip


def _meta(z, path: Path) -> dict:
    """The checked `meta` record of an open sparse file."""
    if "meta" not in z.files:
        raise UsageError(f"{path}: not a sparse depth file (no 'meta' member)")
    try:
        meta = json.loads(bytes(z["meta"]).decode())
    except (ValueError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: meta: not a JSON record ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") not in (FORMAT, FORMAT_1):
        found = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise UsageError(f"{path}: meta.format: {found!r} is not {FORMAT!r} or {FORMAT_1!r}")
    for key, kind in _META_FIELDS.items():
        if not isinstance(meta.get(key), kind) or isinstance(meta.get(key), bool):
            raise UsageError(f"{path}: meta.{key}: missing or not a {getattr(kind, '__name__', 'number')}")
    for cam, info in meta["cameras"].items():
        ok = isinstance(info, dict) and all(type(info.get(k)) is int and info[k] > 0 for k in ("width", "height"))
        if not ok or np.asarray(info.get("intrinsic"), dtype=object).shape != (3, 3):
            raise UsageError(f"{path}: meta.cameras.{cam}: expected width, height and a 3x3 intrinsic")
    if meta["format"] == FORMAT and not isinstance(meta.get("dtypes"), dict):
        raise UsageError(f"{path}: meta.dtypes: missing")
    return meta


@contextmanager
def _opened(path: Path) -> Iterator:
    """np.load of a sparse file; whatever numpy or zipfile raise for a missing, truncated or foreign file (or a
    member that does not decode) becomes one UsageError naming the file."""
    try:
        with path.open("rb") as f:
            head = f.read(4)
        if head != b"PK\x03\x04":
            raise UsageError(f"{path}: not a sparse depth file (not an .npz archive: it does not start as a zip file)")
        z = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise UsageError(f"{path}: sparse depth file not found") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        if isinstance(exc, PointglipError):
            raise
        raise UsageError(f"{path}: not a readable sparse depth file (damaged or truncated: {_why(exc)})") from None
    try:
        with z:
            yield z
    except PointglipError:
        raise
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise UsageError(f"{path}: not a readable sparse depth file (damaged: {_why(exc)})") from None


def _why(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}: {text[:160]}" if text else type(exc).__name__


def render_sparse(path: str | os.PathLike[str], camera: str, **overrides) -> np.ndarray:
    """Dense depth map (float32 metres) of one camera of a sparse file, splatted on the fly."""
    return sparse_view(path, camera).render(**overrides)
