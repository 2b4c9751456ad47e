"""`make_preview`: one keyframe's six depth renderings in a grid, 2D boxes and labels drawn, camera images beside."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from pointglip_data.convert.encode import decode_depth_png, render_depth
from pointglip_data.errors import OutputError, UsageError
from pointglip_data.io.atomic import atomic_write_bytes
from pointglip_data.io.jsonio import read_json

GRID = (("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT"), ("CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT"))
TILE_WIDTH = 480


def _colour(category_id: int) -> tuple[int, int, int]:
    hue = (category_id * 47) % 180
    hsv = np.uint8([[[hue, 200, 255]]])
    return tuple(int(v) for v in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])


def make_preview(
    out_dir: str | os.PathLike[str],
    sample_token: str,
    path: str | os.PathLike[str],
    *,
    image_mode: str | None = None,
    with_camera: bool = True,
) -> Path:
    """Write a PNG for `sample_token` of a conversion in `out_dir`; returns its path.

    Tiles are the 8-bit renderings (or, with `image_mode`, the 16-bit depth rendered anew in that mode), boxes
    from the COCO files; with `with_camera`, the camera image (from the conversion's dataroot) sits beside each.
    """
    out = Path(out_dir)
    manifest = read_json(
        out / "manifest.json", error=OutputError, what="conversion manifest (run pointglip convert first)"
    )
    images, anns, cats = [], [], {}
    for coco_file in manifest["files"]["coco"].values():
        coco = read_json(out / coco_file, error=OutputError, what="COCO file")
        cats.update({c["id"]: c["name"] for c in coco["categories"]})
        mine = [im for im in coco["images"] if im.get("sample_token") == sample_token]
        ids = {im["id"] for im in mine}
        images += mine
        anns += [a for a in coco["annotations"] if a["image_id"] in ids]
    if not images:
        known = list(manifest["keyframes"])[:3]
        raise UsageError(f"{out}: no converted keyframe {sample_token} (e.g. {', '.join(known)})")
    dataroot = Path(manifest["input"]["dataroot"])
    by_cam = {im["camera"]: im for im in images}
    rows = []
    for row in GRID:
        tiles = []
        for cam in row:
            im = by_cam.get(cam)
            if im is None:
                continue
            tiles.append(
                _depth_tile(out, im, [a for a in anns if a["image_id"] == im["id"]], cats, image_mode, manifest)
            )
            if with_camera:
                tiles.append(_camera_tile(dataroot, im, tiles[-1].shape))
        if tiles:
            rows.append(np.hstack(tiles))
    width = max(r.shape[1] for r in rows)
    grid = np.vstack([np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows])
    ok, buf = cv2.imencode(".png", grid)
    atomic_write_bytes(path, buf.tobytes())
    return Path(path)


def _depth_tile(
    out: Path, im: dict, anns: list[dict], cats: dict[int, str], image_mode: str | None, manifest: dict
) -> np.ndarray:
    if image_mode is not None or "file_name" not in im:
        if "depth_file" in im:
            depth = decode_depth_png((out / im["depth_file"]).read_bytes())
        else:
            from pointglip_data.convert.sparse import render_sparse

            depth = render_sparse(out / "sparse" / f"{im['sample_token']}.npz", im["camera"])
        s = manifest["settings"]
        img = render_depth(depth, image_mode or s["image_mode"], s["render_min_depth"], s["render_max_depth"])
    else:
        img = cv2.imread(str(out / im["file_name"]), cv2.IMREAD_COLOR)
    scale = TILE_WIDTH / img.shape[1]
    # thicken sparse rings so they survive the downscale: a max filter keeps the nearest (brightest) return
    img = cv2.dilate(img, np.ones((3, 3), np.uint8), iterations=max(1, int(round(1 / scale)) // 2))
    tile = cv2.resize(img, (TILE_WIDTH, int(round(img.shape[0] * scale))), interpolation=cv2.INTER_AREA)
    for a in anns:
        x, y, w, h = (v * scale for v in a["bbox"])
        c = _colour(a["category_id"])
        cv2.rectangle(tile, (int(x), int(y)), (int(x + w), int(y + h)), c, 1, cv2.LINE_AA)
        label = f"{cats.get(a['category_id'], a['category_id'])} {a.get('visibility', 1):.0%}"
        cv2.putText(tile, label, (int(x) + 2, max(int(y) - 3, 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.35, c, 1, cv2.LINE_AA)
    cv2.putText(tile, im["camera"], (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def _camera_tile(dataroot: Path, im: dict, shape: tuple[int, ...]) -> np.ndarray:
    src = dataroot / im.get("nuscenes_filename", "")
    img = cv2.imread(str(src), cv2.IMREAD_COLOR) if src.is_file() else None
    if img is None:
        tile = np.full(shape, 40, np.uint8)
        cv2.putText(
            tile, "no camera image", (10, shape[0] // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (200, 200, 200), 1, cv2.LINE_AA
        )
        return tile
    return cv2.resize(img, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
