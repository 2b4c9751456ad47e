"""Atomic file writes: write to a temporary name in the target folder, fsync, then rename over the target.

A reader (or a rerun after `kill -9`) therefore sees either the old file, the new file, or no file, never half of one.
Temporary names start with `.tmp-` and keep the target's suffix, so encoders that pick a format by extension
(OpenCV, matplotlib) work on them.
"""

from __future__ import annotations

import contextlib
import itertools
import os
from collections.abc import Iterator
from pathlib import Path

from pointglip_data.errors import OutputError

TMP_PREFIX = ".tmp-"
_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0) | getattr(os, "O_CLOEXEC", 0)
_SERIAL = itertools.count()  # with the pid, a name no other writer of this folder uses (O_EXCL checks it)


def _open_temporary(target: Path) -> tuple[int, Path]:
    """A new, exclusively created temporary file next to `target` (its folder made if missing), mode 0o666 less
    the umask: (file descriptor, path). Few system calls: convert writes a dozen files a keyframe."""
    folder = target.parent
    try:
        for _ in range(1000):
            tmp = folder / f"{TMP_PREFIX}{target.name}.{os.getpid()}-{next(_SERIAL)}{_suffix(target)}"
            try:
                return os.open(tmp, _FLAGS, 0o666), tmp
            except FileNotFoundError:
                folder.mkdir(parents=True, exist_ok=True)
            except FileExistsError:  # left by a killed run of a process with the same pid, or another host's
                continue
        raise FileExistsError(f"no free temporary name for {target.name}")
    except OSError as exc:
        raise OutputError(f"{folder}: cannot write output here ({exc.strerror or exc})") from exc


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], *, fsync: bool = True) -> Iterator[Path]:
    """Yield a temporary path next to `path`; on normal exit rename it onto `path`, on error delete it."""
    target = Path(path)
    fd, tmp = _open_temporary(target)
    os.close(fd)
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
    target = Path(path)
    fd, tmp = _open_temporary(target)
    try:
        with open(fd, "wb") as fh:
            fh.write(data)
            if fsync:
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError):
            raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from exc
        raise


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


def remove_stale_temporaries_of(target: str | os.PathLike[str]) -> int:
    """Delete the temporaries of `target` (`.tmp-<name>.*` next to it) that a killed writer left; other files of
    its folder are not touched. Returns how many were removed."""
    path = Path(target)
    removed = 0
    if not path.parent.is_dir():
        return 0
    for tmp in path.parent.glob(f"{TMP_PREFIX}{path.name}.*"):
        if tmp.is_file():
            with contextlib.suppress(OSError):
                tmp.unlink()
                removed += 1
    return removed


def pid_alive(pid: int) -> bool:
    """Whether a process `pid` runs on this machine (a leftover named by a live writer's pid is not stale)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True  # it exists, owned by someone else
    return True


def writable_folder_problem(folder: str | os.PathLike[str]) -> str | None:
    """Why files cannot be created in `folder` (or in the folders that would be made for it), or None; nothing
    is created: an output is checked before the work, and made only when it is written."""
    p = Path(folder) if str(folder) else Path(".")
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    if not p.is_dir():
        return f"{p} is not a folder"
    if not os.access(p, os.W_OK | os.X_OK):
        return f"{p} is not writable"
    return None


def _suffix(target: Path) -> str:
    # ".pcd.bin" and ".json" alike: keep every suffix so encoders recognise the format.
    return "".join(target.suffixes)
