"""Ray casting against oriented boxes, vertical cylinders and a ground plane, in a sensor frame (rays start at 0).

Rays are laid out on a grid (lidar: rings x azimuth columns; camera: pixel rows x columns). Each object is tested
only on the rectangular window of the grid its bounding sphere or box can cover, so a sweep costs about the
number of rays that can actually hit something, not rays x objects.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NO_HIT = -1
GROUND = -2


@dataclass(frozen=True, eq=False)
class Shapes:
    """Solid shapes in one (sensor) frame, each tagged with the object index it belongs to.

    Boxes: centre (B, 3), half extents (B, 3) along their own axes, rotation (B, 3, 3) box-to-frame.
    Cylinders: centre (C, 3) of the axis midpoint, unit axis (C, 3), radius (C,), half height (C,).
    """

    box_center: np.ndarray
    box_half: np.ndarray
    box_rot: np.ndarray
    box_obj: np.ndarray
    cyl_center: np.ndarray
    cyl_axis: np.ndarray
    cyl_radius: np.ndarray
    cyl_half_height: np.ndarray
    cyl_obj: np.ndarray

    def transformed(self, T: np.ndarray) -> Shapes:
        """The same shapes after the rigid transform `T` (4x4, new frame from current frame)."""
        R, t = T[:3, :3], T[:3, 3]
        return Shapes(
            box_center=self.box_center @ R.T + t,
            box_half=self.box_half,
            box_rot=R[None] @ self.box_rot,
            box_obj=self.box_obj,
            cyl_center=self.cyl_center @ R.T + t,
            cyl_axis=self.cyl_axis @ R.T,
            cyl_radius=self.cyl_radius,
            cyl_half_height=self.cyl_half_height,
            cyl_obj=self.cyl_obj,
        )


def ray_box_distance(dirs: np.ndarray, center: np.ndarray, half: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Entry distance along unit rays `dirs` (..., 3) from the origin into one oriented box; inf if missed."""
    d_local = dirs @ rot  # rot.T @ d for every ray
    # a zero direction component would give 0 * inf = nan below; nudging it keeps the slab test exact in effect
    d_local = np.where(np.abs(d_local) < 1e-12, 1e-12, d_local)
    o_local = -(center @ rot)
    inv = 1.0 / d_local
    t1 = (-half - o_local) * inv
    t2 = (half - o_local) * inv
    lo = np.minimum(t1, t2)
    hi = np.maximum(t1, t2)
    t_near = np.maximum(np.maximum(lo[..., 0], lo[..., 1]), lo[..., 2])
    t_far = np.minimum(np.minimum(hi[..., 0], hi[..., 1]), hi[..., 2])
    hit = (t_far >= t_near) & (t_near > 1e-6)
    return np.where(hit, t_near, np.inf)


def ray_cylinder_distance(
    dirs: np.ndarray, center: np.ndarray, axis: np.ndarray, radius: float, half_height: float
) -> np.ndarray:
    """Entry distance along unit rays (..., 3) from the origin into one capped cylinder; inf if missed."""
    w = -center
    da = dirs @ axis
    wa = float(w @ axis)
    d_perp = dirs - da[..., None] * axis
    w_perp = w - wa * axis
    a = np.einsum("...i,...i->...", d_perp, d_perp)
    b = 2.0 * (d_perp @ w_perp)
    c = float(w_perp @ w_perp) - radius * radius
    disc = b * b - 4 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
        side_ok = (disc >= 0) & (a > 1e-12) & (t_side > 1e-6) & (np.abs(wa + t_side * da) <= half_height)
        t = np.where(side_ok, t_side, np.inf)
        for cap in (half_height, -half_height):
            t_cap = (cap - wa) / da
            p = w + t_cap[..., None] * dirs
            radial = p - ((p @ axis)[..., None]) * axis
            cap_ok = (t_cap > 1e-6) & (np.einsum("...i,...i->...", radial, radial) <= radius * radius)
            t = np.where(cap_ok & (t_cap < t), t_cap, t)
    return t


def ray_plane_distance(dirs: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Distance along rays (..., 3) from the origin to the plane {x : normal . x = offset}, inf if parallel/behind."""
    dn = dirs @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        t = offset / dn
    return np.where((t > 1e-6) & np.isfinite(t), t, np.inf)


def object_distance(dirs: np.ndarray, shapes: Shapes, obj: int) -> np.ndarray:
    """Nearest entry distance (...,) of rays into every shape of object `obj`."""
    t = np.full(dirs.shape[:-1], np.inf)
    for i in np.flatnonzero(shapes.box_obj == obj):
        t = np.minimum(t, ray_box_distance(dirs, shapes.box_center[i], shapes.box_half[i], shapes.box_rot[i]))
    for i in np.flatnonzero(shapes.cyl_obj == obj):
        t = np.minimum(
            t,
            ray_cylinder_distance(
                dirs, shapes.cyl_center[i], shapes.cyl_axis[i], shapes.cyl_radius[i], shapes.cyl_half_height[i]
            ),
        )
    return t


@dataclass(frozen=True)
class CastResult:
    """Per ray: distance to the first hit (inf for none) and what it hit (object index, GROUND or NO_HIT);
    per object: how many rays would hit it if nothing else were there (its unoccluded footprint on the grid)."""

    distance: np.ndarray  # (H, W) float64
    hit: np.ndarray  # (H, W) int32
    unoccluded: np.ndarray  # (num_objects,) int64


def cast(
    dirs: np.ndarray,
    shapes: Shapes,
    windows: list[list[tuple[int, int, int, int]]],
    ground: tuple[np.ndarray, float] | None,
    max_range: float,
) -> CastResult:
    """Cast the grid of unit rays `dirs` (H, W, 3) against the ground plane and every object.

    `windows[o]` lists the (row0, row1, col0, col1) grid rectangles object o may cover (empty: not visible).
    """
    H, W = dirs.shape[:2]
    dist = np.full((H, W), np.inf)
    hit = np.full((H, W), NO_HIT, dtype=np.int32)
    if ground is not None:
        dist = ray_plane_distance(dirs, ground[0], ground[1])
        hit[np.isfinite(dist)] = GROUND
    unoccluded = np.zeros(len(windows), dtype=np.int64)
    for obj, rects in enumerate(windows):
        for r0, r1, c0, c1 in rects:
            if r1 <= r0 or c1 <= c0:
                continue
            t = object_distance(dirs[r0:r1, c0:c1], shapes, obj)
            t[t > max_range] = np.inf
            unoccluded[obj] += int(np.isfinite(t).sum())
            sub_d = dist[r0:r1, c0:c1]
            better = t < sub_d
            sub_d[better] = t[better]
            hit[r0:r1, c0:c1][better] = obj
    far = dist > max_range
    dist[far] = np.inf
    hit[far] = NO_HIT
    return CastResult(dist, hit, unoccluded)
