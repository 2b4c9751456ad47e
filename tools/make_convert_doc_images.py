#!/usr/bin/env python
"""Make the pictures of docs/convert.md with `pointglip preview`, on one synthetic keyframe and the real fixture.

    python tools/make_convert_doc_images.py [--work /tmp/pointglip-doc-images]

Each variant is a `pointglip convert` run with one option changed, previewed for the same keyframe; the pictures
are scaled down to docs size and written to docs/img/convert_*.png.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs" / "img"
REAL = ROOT.parent / "shared" / "fixtures" / "nuscenes-real"

VARIANTS = {
    "default": [],
    "raw_1x1": ["--interp-points", "0", "--size-x", "1", "--size-y", "1"],
    "densify_1x1": ["--size-x", "1", "--size-y", "1"],
    "zbuffer": ["--splat", "zbuffer"],
    "turbo": ["--image-mode", "turbo"],
    "devkit_boxes": ["--box-mode", "devkit"],
}


def pointglip(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "pointglip_data", *args], check=True)


def shrink(src: Path, dst: Path, width: int, crop_row: int | None = None) -> None:
    from pointglip_data.convert.preview import BAR_HEIGHT, TITLE_HEIGHT

    img = cv2.imread(str(src))
    if crop_row is not None:  # keep one row of the 2 x 3 grid (without the title and colour-bar strips)
        h = (img.shape[0] - TITLE_HEIGHT - BAR_HEIGHT) // 2
        img = img[TITLE_HEIGHT + crop_row * h : TITLE_HEIGHT + (crop_row + 1) * h]
    img = cv2.resize(img, (width, int(img.shape[0] * width / img.shape[1])), interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(dst), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(dst, dst.stat().st_size // 1024, "KiB")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", type=Path, default=Path("/tmp/pointglip-doc-images"))
    args = ap.parse_args()
    work = args.work
    data = work / "data"
    if not (data / "v1.0-synth").exists():
        pointglip(
            "synth",
            "--out",
            str(data),
            "--scenes",
            "1",
            "--samples-per-scene",
            "3",
            "--no-sweeps",
            "--seed",
            "7",
            "--quiet",
        )
    DOCS.mkdir(parents=True, exist_ok=True)
    sample = None
    for name, extra in VARIANTS.items():
        out = work / f"conv_{name}"
        pointglip(
            "convert",
            str(data),
            "--version",
            "v1.0-synth",
            "--split",
            "all",
            "--out",
            str(out),
            "--overwrite",
            "--quiet",
            *extra,
        )
        if sample is None:
            import json

            sample = list(json.loads((out / "manifest.json").read_text())["keyframes"])[1]
        png = work / f"preview_{name}.png"
        pointglip(
            "preview", str(out), "--sample", sample, "--out", str(png), *(["--no-camera"] if name != "default" else [])
        )
        shrink(png, DOCS / f"convert_{name}.png", 1400, crop_row=None if name == "default" else 0)
    if (REAL / "v1.0-mini").exists():
        out = work / "conv_real"
        pointglip("convert", str(REAL), "--version", "v1.0-mini", "--out", str(out), "--overwrite", "--quiet")
        png = work / "preview_real.png"
        pointglip("preview", str(out), "--sample", "ca9a282c9e77460f8360f564131a8af5", "--out", str(png))
        shrink(png, DOCS / "convert_real.png", 1400)


if __name__ == "__main__":
    main()
