"""Image reading where the caller checks the result itself: OpenCV's own log line stays out of the user's stderr."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np


@contextmanager
def quiet_opencv() -> Iterator[None]:
    """OpenCV logs errors only inside the block (its '[ WARN ] ... findDecoder imread_' line is not shown);
    the previous level comes back after it."""
    import cv2

    previous = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(previous)


def read_image(path: str | os.PathLike[str], flags: int | None = None) -> np.ndarray | None:
    """cv2.imread (default flags: IMREAD_COLOR, BGR uint8) without OpenCV's own warning; None for a missing or
    unreadable file, which the caller reports in its own words."""
    import cv2

    with quiet_opencv():
        return cv2.imread(os.fspath(path), cv2.IMREAD_COLOR if flags is None else flags)


def encode_image(ext: str, image: np.ndarray, params: list[int] | None = None, *, where: str = "image") -> bytes:
    """cv2.imencode(ext, image, params) as bytes; an encoder refusal (bad shape or dtype for the format) raises
    OutputError naming `where` instead of writing a broken file."""
    import cv2

    from pointglip_data.errors import OutputError

    try:
        ok, buf = cv2.imencode(ext, image, params or [])
    except cv2.error:  # OpenCV raises for some refusals (an empty image) and returns False for others
        ok = False
    if not ok:
        raise OutputError(f"{where}: cannot encode a {image.dtype} {tuple(image.shape)} array as {ext}")
    return buf.tobytes()
