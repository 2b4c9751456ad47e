"""The exception hierarchy. The CLI turns each into a one-line message and an exit code.

Every error names where the problem is (file, table, token, field) in its message, so a user can fix the input
without reading a traceback. Each class also derives from the builtin exception a Python caller would expect
(`UsageError` and the format errors are `ValueError`s, `MissingDependencyError` is an `ImportError`), so library
users can catch either; code that catches a builtin around a call that may raise one of these must re-raise
`PointglipError` first.
"""

from __future__ import annotations


class PointglipError(Exception):
    """Base of every error the toolkit raises on purpose (bad input, bad settings, unusable environment)."""

    exit_code = 1


class UsageError(PointglipError, ValueError):
    """An option or argument that cannot work (K <= 0, a percent outside (0, 100], an unknown class name)."""

    exit_code = 2


class DatasetFormatError(PointglipError, ValueError):
    """A nuScenes dataroot that is missing, malformed or inconsistent (a table, a token, a field, a .pcd.bin)."""

    exit_code = 3


class CocoFormatError(PointglipError, ValueError):
    """A COCO ground-truth or results file that is not what it claims to be."""

    exit_code = 4


class OutputError(PointglipError):
    """An output location that cannot be written, or that holds results made with other settings.

    Not an `OSError`: most are refusals (an existing file without --overwrite, another run's settings), and library
    code wraps `OSError`s into it, which a subclass would make ambiguous."""

    exit_code = 5


class ModelError(PointglipError, ValueError):
    """A checkpoint, weights folder or prompt that the detector cannot use."""

    exit_code = 6


class PoseInputError(PointglipError, ValueError):
    """An RGB-D frame, intrinsics, box, mesh or template that pose estimation cannot use."""

    exit_code = 7


class MissingDependencyError(PointglipError, ImportError):
    """An optional dependency (an extra such as `pose` or `detector`) that is not installed."""

    exit_code = 8


class ResultsFormatError(PointglipError, ValueError):
    """A nuScenes detection results file (3D boxes, `boxes3d.json`) that is malformed or does not fit the split."""

    exit_code = 9


class GateFailedError(PointglipError):
    """An evaluation gate (`--fail-under`, `--max-drop`) that the metrics did not pass; the reports are written."""

    exit_code = 10


class Interrupted(PointglipError):
    """A Ctrl-C that a command reports in its own words (what was kept, how to resume); exit 130, the shell's code
    for SIGINT. Commands that say nothing of their own are reported as `error: interrupted` by the CLI."""

    exit_code = 130


def caused_by_interrupt(exc: BaseException) -> bool:
    """Whether `exc` is a KeyboardInterrupt or was raised because of one.

    A Ctrl-C that lands while numba's dispatcher runs Python code (loading a cached kernel, unpickling a
    constant) surfaces as `SystemError: ... returned a result with an exception set`, with the KeyboardInterrupt
    as its cause: that is an interrupt too."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def require(module: str, extra: str):
    """Import an optional dependency, or raise MissingDependencyError naming the extra that provides it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingDependencyError(
            f"{module} is not installed ({exc}); install the '{extra}' extra: pip install 'pointglip-data[{extra}]'"
        ) from exc


class PointglipWarning(UserWarning):
    """Something was repaired or approximated (a near-unit quaternion normalised, K not reachable exactly)."""
