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
