"""`make_preview`: one keyframe's six depth renderings in a grid, 2D boxes and labels drawn, camera images beside,
a title naming the sample and explaining the labels, and a depth colour bar."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from pointglip_data.coco import load_dataset
from pointglip_data.convert.encode import decode_depth_png, render_depth
from pointglip_data.convert.sparse import render_sparse
from pointglip_data.errors import OutputError, UsageError
from pointglip_data.io.atomic import atomic_write_bytes
from pointglip_data.io.images import read_image
from pointglip_data.io.jsonio import read_json

GRID = (("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT"), ("CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT"))
TILE_WIDTH = 480
FONT = cv2.FONT_HERSHEY_SIMPLEX
LABEL_SCALE = 0.38
TITLE_HEIGHT = 66  # pixels of the title strip above the tiles (two lines)
BAR_HEIGHT = 58  # pixels of the colour-bar strip below them


def _colour(category_id: int) -> tuple[int, int, int]:
    hue = (category_id * 47) % 180
    hsv = np.uint8([[[hue, 200, 255]]])
    return tuple(int(v) for v in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])


@dataclass(frozen=True)
class PreviewInfo:
    """What a preview shows: its sample, the cameras drawn, the boxes, and labels left out to avoid overlaps."""

    path: Path
    sample_token: str
    scene_name: str | None
    cameras: tuple[str, ...]
    boxes: int
    hidden_labels: int

    def to_dict(self) -> dict:
        return {
            "out": str(self.path),
            "sample_token": self.sample_token,
            "scene_name": self.scene_name,
            "cameras": list(self.cameras),
            "boxes": self.boxes,
            "hidden_labels": self.hidden_labels,
        }


def make_preview(
    out_dir: str | os.PathLike[str],
    sample_token: str,
    path: str | os.PathLike[str],
    *,
    image_mode: str | None = None,
    with_camera: bool = True,
) -> Path:
    """Write a PNG for `sample_token` of a conversion in `out_dir`; returns its path (see `preview_image`)."""
    return write_preview(out_dir, sample_token, path, image_mode=image_mode, with_camera=with_camera).path


def write_preview(
    out_dir: str | os.PathLike[str],
    sample_token: str,
    path: str | os.PathLike[str],
    *,
    image_mode: str | None = None,
    with_camera: bool = True,
) -> PreviewInfo:
    """`make_preview`, returning what the picture shows."""
    grid, info = preview_image(out_dir, sample_token, image_mode=image_mode, with_camera=with_camera)
    ok, buf = cv2.imencode(".png", grid)
    if not ok:  # pragma: no cover
        raise OutputError(f"{path}: PNG encoding failed")
    atomic_write_bytes(path, buf.tobytes())
    return PreviewInfo(Path(path), *info)


def preview_image(
    out_dir: str | os.PathLike[str], sample_token: str, *, image_mode: str | None = None, with_camera: bool = True
) -> tuple[np.ndarray, tuple]:
    """(H, W, 3) uint8 BGR picture of one keyframe, and (sample, scene, cameras, boxes, hidden labels).

    A title strip names the sample and explains the labels (class and estimated visible fraction); tiles are the
    8-bit renderings (or, with `image_mode`, the 16-bit depth rendered anew in that mode) with the 2D boxes of the
    COCO files; with `with_camera`, the camera image (from the conversion's dataroot) sits beside each, boxes drawn
    on it too; a colour bar maps the rendering back to metres.
    """
    out = Path(out_dir)
    manifest = read_conversion_manifest(out)
    images, anns, cats = [], [], {}
    for coco_file in manifest["files"]["coco"].values():
        coco = load_dataset(out / coco_file, keep_records=True, what="COCO file of the conversion").raw
        cats.update({c["id"]: c["name"] for c in coco["categories"]})
        mine = [im for im in coco["images"] if im.get("sample_token") == sample_token]
        ids = {im["id"] for im in mine}
        images += mine
        anns += [a for a in coco["annotations"] if a["image_id"] in ids]
    if not images:
        known = list(manifest["keyframes"])[:3]
        raise UsageError(f"{out}: no converted keyframe {sample_token} (e.g. {', '.join(known)})")
    dataroot = Path(manifest["input"]["dataroot"])
    settings = manifest["settings"]
    mode = image_mode or settings["image_mode"]
    by_cam = {im["camera"]: im for im in images}
    rows, hidden, cameras = [], 0, []
    for row in _grid(list(by_cam)):
        tiles = []
        for cam in row:
            im = by_cam.get(cam)
            if im is None:
                continue
            cameras.append(cam)
            mine = [a for a in anns if a["image_id"] == im["id"]]
            tile, scale, n_hidden = _depth_tile(out, im, mine, cats, image_mode, manifest)
            hidden += n_hidden
            tiles.append(tile)
            if with_camera:
                tiles.append(_camera_tile(dataroot, im, tile.shape, mine, scale))
        if tiles:
            height = max(t.shape[0] for t in tiles)  # another rig's cameras may differ in size (AV2's portrait front)
            rows.append(np.hstack([np.pad(t, ((0, height - t.shape[0]), (0, 0), (0, 0))) for t in tiles]))
    width = max(r.shape[1] for r in rows)
    body = np.vstack([np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows])
    scene = images[0].get("scene_name")
    title = [
        f"sample {sample_token}"
        + (f"   scene {scene}" if scene else "")
        + f"   {len(anns)} 2D boxes"
        + f"   depth rendering: {mode}"
        + ("   (camera image right of each depth map)" if with_camera else ""),
        "label = class and the box's estimated visible fraction in the depth map (boxes under "
        f"{settings.get('min_visibility', 0):.0%} visible, or with fewer than {settings.get('min_points', 1)} lidar "
        "points, were culled)" + (f"; {hidden} labels left out where they would overlap" if hidden else ""),
    ]
    header = _text_strip(width, title)
    footer = _colour_bar(width, mode, settings["render_min_depth"], settings["render_max_depth"])
    grid = np.vstack([header, body, footer])
    return grid, (sample_token, scene, tuple(cameras), len(anns), hidden)


def _grid(cameras: list[str], per_row: int = 3) -> tuple[tuple[str, ...], ...]:
    """The rows of cameras a preview shows: nuScenes' 2 x 3 layout when its cameras are there, else the
    conversion's cameras in their order, `per_row` to a row."""
    if any(cam in cameras for row in GRID for cam in row):
        return GRID
    return tuple(tuple(cameras[i : i + per_row]) for i in range(0, len(cameras), per_row))


def _text_strip(width: int, lines: list[str]) -> np.ndarray:
    strip = np.full((TITLE_HEIGHT, width, 3), 24, np.uint8)
    for i, line in enumerate(lines):
        scale = 0.65 if i == 0 else 0.55
        cv2.putText(strip, line, (10, 28 + 26 * i), FONT, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return strip


def _colour_bar(width: int, mode: str, min_depth: float, max_depth: float) -> np.ndarray:
    """A strip with the rendering's depth scale, near (left) to far: each x is one rendered value (so the bar is
    even in what the picture shows: inverse depth, or depth for `linear`), ticks in metres."""
    strip = np.full((BAR_HEIGHT, width, 3), 24, np.uint8)
    x0, x1, y0, y1 = 260, min(width - 40, 260 + 900), 10, 30
    inv_near, inv_far = 1.0 / min_depth, 1.0 / max_depth

    def value(depth_m: np.ndarray | float) -> np.ndarray | float:  # 1 at min_depth .. 0 at max_depth
        if mode == "linear":
            return 1.0 - (depth_m - min_depth) / (max_depth - min_depth)
        return (1.0 / depth_m - inv_far) / (inv_near - inv_far)

    v = np.linspace(1.0, 0.0, x1 - x0)
    depth = max_depth - v * (max_depth - min_depth) if mode == "linear" else 1.0 / (v * (inv_near - inv_far) + inv_far)
    row = np.repeat(depth.astype(np.float32)[None, :], y1 - y0, axis=0)
    strip[y0:y1, x0:x1] = render_depth(row, mode, min_depth, max_depth)
    cv2.putText(strip, "depth (m), as rendered:", (10, 25), FONT, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    ticks = [t for t in (1, 2, 3, 5, 7, 10, 15, 20, 30, 50, 80, 100, 150, 200) if min_depth <= t <= max_depth]
    left_of = width
    for t in sorted({min_depth, *ticks, max_depth}, reverse=True):  # from the far end, so max_depth is labelled
        x = int(round(x0 + (1.0 - float(value(t))) * (x1 - x0 - 1)))
        label = f"{t:g}"
        (tw, _), _ = cv2.getTextSize(label, FONT, 0.45, 1)
        if x + tw // 2 > left_of - 6:
            continue  # ticks crowd at the far end of an inverse scale
        cv2.line(strip, (x, y1), (x, y1 + 5), (255, 255, 255), 1)
        cv2.putText(strip, label, (x - tw // 2, y1 + 20), FONT, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        left_of = x - tw // 2
    cv2.putText(
        strip, f"black: no lidar return; nearer than {min_depth:g} m shows as {min_depth:g} m, farther than "
        f"{max_depth:g} m as {max_depth:g} m", (x1 + 20, 25), FONT, 0.5, (200, 200, 200), 1, cv2.LINE_AA
    )  # fmt: skip
    return strip


def _depth_tile(
    out: Path, im: dict, anns: list[dict], cats: dict[int, str], image_mode: str | None, manifest: dict
) -> tuple[np.ndarray, float, int]:
    """(tile, scale from output pixels to tile pixels, labels left out)."""
    if image_mode is not None or "file_name" not in im:
        if "depth_file" in im:
            path = out / im["depth_file"]
            data = _read_file(path, "depth PNG")
            try:
                depth = decode_depth_png(data)
            except ValueError as exc:
                raise UsageError(f"{path}: {exc} (a depth PNG convert writes)") from None
        else:
            depth = render_sparse(out / "sparse" / f"{im['sample_token']}.npz", im["camera"])  # UsageError if broken
        s = manifest["settings"]
        img = render_depth(depth, image_mode or s["image_mode"], s["render_min_depth"], s["render_max_depth"])
    else:
        path = out / im["file_name"]
        _read_file(path, "rendering")  # a missing one is named as such
        img = read_image(path)
        if img is None:
            raise UsageError(f"{path}: not a readable image (a rendering convert writes)")
    scale = TILE_WIDTH / img.shape[1]
    # thicken sparse rings so they survive the downscale: a max filter keeps the nearest (brightest) return
    img = cv2.dilate(img, np.ones((3, 3), np.uint8), iterations=max(1, int(round(1 / scale)) // 2))
    tile = cv2.resize(img, (TILE_WIDTH, int(round(img.shape[0] * scale))), interpolation=cv2.INTER_AREA)
    _draw_boxes(tile, anns, scale)
    hidden = _draw_labels(tile, anns, cats, scale)
    cv2.putText(tile, im["camera"], (6, 16), FONT, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return tile, scale, hidden


def _read_file(path: Path, what: str) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise UsageError(f"{path}: {what} not found (was the conversion folder changed after convert?)") from None
    except OSError as exc:
        raise UsageError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None


def read_conversion_manifest(out_dir: str | os.PathLike[str]) -> dict:
    """A conversion folder's manifest.json with the fields preview reads; UsageError (a bad argument, as in lift)
    for a folder that is not a conversion."""
    path = Path(out_dir) / "manifest.json"
    manifest = read_json(path, error=UsageError, what="conversion manifest (is it a convert output folder?)")
    try:
        if not isinstance(manifest, dict):
            raise TypeError("not an object")
        for section, fields in _MANIFEST_FIELDS.items():
            for f in fields:
                manifest[section][f]
        if not isinstance(manifest["files"]["coco"], dict) or not isinstance(manifest["keyframes"], dict):
            raise TypeError("files.coco and keyframes must be objects")
    except (KeyError, TypeError) as exc:
        raise UsageError(f"{path}: not a convert manifest (missing or malformed {exc})") from None
    return manifest


_MANIFEST_FIELDS = {
    "input": ("dataroot",),
    "settings": ("image_mode", "render_min_depth", "render_max_depth"),
    "files": ("coco",),
}


def default_sample(manifest: dict) -> str | None:
    """The first keyframe a conversion finished, the one preview draws without --sample."""
    return next(
        (t for t, k in manifest["keyframes"].items() if isinstance(k, dict) and k.get("status") == "done"), None
    )


def _draw_boxes(tile: np.ndarray, anns: list[dict], scale: float) -> None:
    for a in anns:
        x, y, w, h = (v * scale for v in a["bbox"])
        cv2.rectangle(tile, (int(x), int(y)), (int(x + w), int(y + h)), _colour(a["category_id"]), 1, cv2.LINE_AA)


def _draw_labels(tile: np.ndarray, anns: list[dict], cats: dict[int, str], scale: float) -> int:
    """Label each box where the label overlaps no other label (nearest boxes first); returns how many did not fit."""
    placed: list[tuple[int, int, int, int]] = [(0, 0, 200, 22)]  # the camera name
    height, width = tile.shape[:2]
    hidden = 0
    for a in sorted(anns, key=lambda a: a.get("depth", 0.0)):
        x, y, w, h = (int(round(v * scale)) for v in a["bbox"])
        text = f"{cats.get(a['category_id'], a['category_id'])} {a.get('visibility', 1):.0%}"
        (tw, th), base = cv2.getTextSize(text, FONT, LABEL_SCALE, 1)
        lw, lh = tw + 4, th + base + 3
        candidates = [(x, y - lh), (x, y + 1), (x, y + h + 1), (x + w - lw, y - lh), (x + w - lw, y + h + 1)]
        spot = next((c for c in candidates if _free(c, lw, lh, width, height, placed)), None)
        if spot is None:
            hidden += 1
            continue
        lx, ly = spot
        placed.append((lx, ly, lx + lw, ly + lh))
        cv2.rectangle(tile, (lx, ly), (lx + lw, ly + lh), (0, 0, 0), -1)
        cv2.putText(tile, text, (lx + 2, ly + th + 1), FONT, LABEL_SCALE, _colour(a["category_id"]), 1, cv2.LINE_AA)
    return hidden


def _free(corner: tuple[int, int], w: int, h: int, width: int, height: int, placed: list) -> bool:
    x, y = corner
    if x < 0 or y < 0 or x + w > width or y + h > height:
        return False
    return all(x >= r[2] or x + w <= r[0] or y >= r[3] or y + h <= r[1] for r in placed)


def _camera_tile(dataroot: Path, im: dict, shape: tuple[int, ...], anns: list[dict], scale: float) -> np.ndarray:
    src = dataroot / im.get("nuscenes_filename", "")
    img = read_image(src) if src.is_file() else None
    if img is None:
        tile = np.full(shape, 40, np.uint8)
        cv2.putText(tile, "no camera image", (10, shape[0] // 2), FONT, 0.6, (200, 200, 200), 1, cv2.LINE_AA)
        return tile
    tile = cv2.resize(img, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
    _draw_boxes(tile, anns, scale)  # the same boxes: both tiles are the output resolution scaled to TILE_WIDTH
    return tile
