"""Checks of the pose stage's input files and meshes that every reader shares, and Open3D kept quiet around our
calls. A leaf module (it imports no other pose module), so io, template and cloud all import it at top level.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from pointglip_data.errors import PoseInputError, require


@contextmanager
def open3d_quiet() -> Iterator[None]:
    """Open3D's own warnings off for the calls inside (we check the files ourselves and say what is wrong); the
    previous verbosity is restored after, so nothing process-global changes."""
    o3d = require("open3d", "pose")
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        yield


def check_ply_magic(path: Path) -> None:
    """PoseInputError unless the file starts like a PLY file (Open3D's PLY reader prints its own error line
    before failing: the check comes first)."""
    with open(path, "rb") as fh:
        head = fh.read(4)
    if head not in (b"ply\n", b"ply\r"):
        raise PoseInputError(f"{path}: not a PLY file (it does not start with 'ply')")


def check_mesh(vertices: np.ndarray, triangles: np.ndarray, where: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float64 and triangles (F, 3) int64 of a usable mesh, or PoseInputError naming `where`:
    no triangles, indices out of range, non-finite vertices, or zero total area."""
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if len(triangles) == 0 or len(vertices) < 3:
        raise PoseInputError(f"{where}: mesh is empty ({len(vertices)} vertices, {len(triangles)} triangles)")
    if not np.all(np.isfinite(vertices)):
        raise PoseInputError(f"{where}: mesh has non-finite vertex coordinates")
    if triangles.min() < 0 or triangles.max() >= len(vertices):
        raise PoseInputError(f"{where}: triangle indices out of range 0..{len(vertices) - 1}")
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum()
    extent = vertices[triangles.reshape(-1)].max(axis=0) - vertices[triangles.reshape(-1)].min(axis=0)
    if area <= 1e-12 or np.sort(extent)[1] <= 1e-9:
        raise PoseInputError(
            f"{where}: mesh is degenerate (total area {area:.3g} m^2, extent {np.round(extent, 6).tolist()} m)"
        )
    return vertices, triangles


MAX_TEMPLATE_EXTENT_M = 3.0  # the largest object a template may describe; a mesh in millimetres is ~1000x more


def check_template_extent(points_obj: np.ndarray, where: str) -> None:
    """PoseInputError naming `where` when the object spans more than MAX_TEMPLATE_EXTENT_M (a mesh or template
    written in millimetres, whose voxel field would ask for terabytes)."""
    pts = np.asarray(points_obj, dtype=np.float64).reshape(-1, 3)
    if not len(pts):
        return
    extent = float((pts.max(axis=0) - pts.min(axis=0)).max())
    if extent > MAX_TEMPLATE_EXTENT_M:
        raise PoseInputError(
            f"{where}: the object is {extent:.4g} units across, more than the {MAX_TEMPLATE_EXTENT_M:g} m a template "
            "may span; coordinates must be in metres (is it in millimetres?)"
        )
