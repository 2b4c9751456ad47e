"""Atomic file writes: write to a temporary name in the target folder, fsync, then rename over the target.

A reader (or a rerun after `kill -9`) therefore sees either the old file, the new file, or no file, never half of one.
Temporary names start with `.tmp-` and keep the target's suffix, so encoders that pick a format by extension
(OpenCV, matplotlib) work on them.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from pointglip_data.errors import OutputError

TMP_PREFIX = ".tmp-"


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], *, fsync: bool = True) -> Iterator[Path]:
    """Yield a temporary path next to `path`; on normal exit rename it onto `path`, on error delete it."""
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(
            prefix=TMP_PREFIX + target.name + ".", suffix=_suffix(target), dir=target.parent
        )
    except OSError as exc:
        raise OutputError(f"{target.parent}: cannot write output here ({exc.strerror or exc})") from exc
    os.close(fd)
    tmp = Path(tmp_name)
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600 files; outputs get the usual umask-based mode
    try:
        yield tmp
        if fsync:
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, *, fsync: bool = True) -> None:
    """Write `data` to `path` atomically."""
    with atomic_path(path, fsync=False) as tmp:
        try:
            with open(tmp, "wb") as fh:
                fh.write(data)
                if fsync:
                    fh.flush()
                    os.fsync(fh.fileno())
        except OSError as exc:
            raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from exc


def atomic_write_text(path: str | os.PathLike[str], text: str, *, fsync: bool = True) -> None:
    """Write UTF-8 `text` to `path` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"), fsync=fsync)


def remove_stale_temporaries(folder: str | os.PathLike[str]) -> int:
    """Delete `.tmp-*` files a killed run left in `folder` (recursively); return how many were removed."""
    removed = 0
    root = Path(folder)
    if not root.exists():
        return 0
    for tmp in root.rglob(TMP_PREFIX + "*"):
        if tmp.is_file():
            with contextlib.suppress(OSError):
                tmp.unlink()
                removed += 1
    return removed


def _suffix(target: Path) -> str:
    # ".pcd.bin" and ".json" alike: keep every suffix so encoders recognise the format.
    return "".join(target.suffixes)
