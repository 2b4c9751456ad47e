"""Simulated sensors: the HDL-32E-like spinning lidar and the six pinhole cameras (RGB and a visibility ray cast).

Both cast rays in the sensor's own frame through `raycast.cast`; what differs is the ray grid and how an
object's window on that grid is found (angular extent of its bounding sphere for the lidar, the projected
near-clipped box for a camera).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from pointglip_data.geometry.boxes3d import CORNER_SIGNS, box_corners
from pointglip_data.geometry.clipping import clip_box_edges_near, clip_polygon_near
from pointglip_data.geometry.transforms import apply_transform, invert_transform
from pointglip_data.synth import rig
from pointglip_data.synth.raycast import GROUND, NO_HIT, CastResult, Shapes, cast


@dataclass(frozen=True, eq=False)
class World:
    """Everything solid at one instant, global frame. Objects 0..num_actors-1 are the annotated actors.

    bounds_*: one oriented bounding box per object (centre (O, 3), size (O, 3) w/l/h, rotation (O, 4)); used to
    find each object's ray window. colours_bgr (O, 3) and reflectivity (O,) give its look for camera and lidar.
    """

    shapes: Shapes
    bounds_center: np.ndarray
    bounds_size: np.ndarray
    bounds_rotation: np.ndarray
    colours_bgr: np.ndarray
    reflectivity: np.ndarray
    num_actors: int

    @property
    def num_objects(self) -> int:
        return len(self.bounds_center)


def ground_plane_in(T_global_from_sensor: np.ndarray) -> tuple[np.ndarray, float]:
    """The global ground plane z = 0 as (normal, offset) in the sensor frame: {x : normal . x = offset}."""
    R, t = T_global_from_sensor[:3, :3], T_global_from_sensor[:3, 3]
    return R[2].copy(), float(-t[2])


# ---------------------------------------------------------------------------------------------------- lidar
def lidar_ray_grid() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit ray directions (32, 1084, 3) in the lidar frame, with elevation per ring and azimuth per column (rad).

    Columns are in firing order: azimuth decreases from +180 degrees, as in nuScenes LIDAR_TOP sweeps.
    """
    elevation = np.radians(np.array(rig.LIDAR_ELEVATION_DEG))
    step = 2 * np.pi / rig.LIDAR_COLUMNS
    azimuth = np.pi - step * np.arange(rig.LIDAR_COLUMNS)
    ce, se = np.cos(elevation)[:, None], np.sin(elevation)[:, None]
    dirs = np.stack(
        [ce * np.cos(azimuth)[None], ce * np.sin(azimuth)[None], np.broadcast_to(se, (len(elevation), len(azimuth)))],
        axis=-1,
    )
    return dirs, elevation, azimuth


def lidar_windows(
    center: np.ndarray, radius: np.ndarray, elevation: np.ndarray
) -> list[list[tuple[int, int, int, int]]]:
    """Grid windows (ring0, ring1, col0, col1) covering bounding spheres (O, 3) centre and (O,) radius, lidar frame."""
    n_rings, n_cols = len(elevation), rig.LIDAR_COLUMNS
    step = 2 * np.pi / n_cols
    dist = np.linalg.norm(center, axis=1)
    out: list[list[tuple[int, int, int, int]]] = []
    for c, r, d in zip(center, radius, dist):
        if d <= r + 0.05 or d - r > rig.LIDAR_MAX_RANGE:
            out.append([(0, n_rings, 0, n_cols)] if d <= r + 0.05 else [])
            continue
        half = np.arcsin(min(1.0, r / d)) + step
        el = np.arcsin(c[2] / d)
        r0 = int(np.searchsorted(elevation, el - half, side="left"))
        r1 = int(np.searchsorted(elevation, el + half, side="right"))
        if r1 <= r0:
            out.append([])
            continue
        az = np.arctan2(c[1], c[0])
        # column j has azimuth pi - j * step, so azimuth a sits at column (pi - a) / step
        j_lo = int(np.floor((np.pi - (az + half)) / step))
        j_hi = int(np.ceil((np.pi - (az - half)) / step)) + 1
        if j_hi - j_lo >= n_cols:
            out.append([(r0, r1, 0, n_cols)])
            continue
        a, b = j_lo % n_cols, j_hi % n_cols
        out.append([(r0, r1, a, b)] if a < b else [(r0, r1, a, n_cols), (r0, r1, 0, b)])
    return out


def simulate_sweep(
    rng: np.random.Generator,
    world: World,
    T_global_from_lidar: np.ndarray,
    ego_body: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
    *,
    range_noise: float = 0.02,
    dropout: float = 0.015,
) -> np.ndarray:
    """One revolution as (32 * 1084, 5) float32 (x, y, z, intensity, ring), lidar frame, in firing order.

    Rays that hit nothing (sky, beyond 100 m) or drop out are kept as all-zero points with intensity 0, like the
    no-return entries of real nuScenes sweeps (which always hold 32 x 1084 points).
    `ego_body` is the ego car's box (centre (3,), half extents (3,), rotation (3, 3)) in the lidar frame: the lowest
    rings hit its roof.
    """
    dirs, elevation, _ = lidar_ray_grid()
    T_lidar_from_global = invert_transform(T_global_from_lidar)
    shapes = world.shapes.transformed(T_lidar_from_global)
    centers = apply_transform(T_lidar_from_global, world.bounds_center)
    radius = 0.5 * np.linalg.norm(world.bounds_size, axis=1)
    windows = lidar_windows(centers, radius, elevation)
    reflectivity = world.reflectivity
    if ego_body is not None:
        ego_obj = world.num_objects
        shapes = _with_box(shapes, ego_body[0], ego_body[1], ego_body[2], ego_obj)
        windows.append(lidar_windows(ego_body[0][None], np.array([np.linalg.norm(ego_body[1])]), elevation)[0])
        reflectivity = np.append(reflectivity, 8.0)
    result = cast(dirs, shapes, windows, ground_plane_in(T_global_from_lidar), rig.LIDAR_MAX_RANGE)
    dist = result.distance
    hit = np.isfinite(dist) & (rng.random(dist.shape) >= dropout)
    noisy = np.where(hit, dist + range_noise * rng.standard_normal(dist.shape), 0.0)
    xyz = dirs * noisy[..., None]
    base = np.where(result.hit >= 0, reflectivity[np.maximum(result.hit, 0)], 10.0)
    intensity = np.where(hit, np.clip(np.round(base * rng.uniform(0.6, 1.4, dist.shape)), 0, 255), 0.0)
    ring = np.broadcast_to(np.arange(dirs.shape[0])[:, None], dist.shape)
    points = np.concatenate([xyz, intensity[..., None], ring[..., None]], axis=-1)  # (rings, cols, 5)
    return np.ascontiguousarray(points.transpose(1, 0, 2).reshape(-1, 5), dtype=np.float32)


def _with_box(shapes: Shapes, center: np.ndarray, half: np.ndarray, rot: np.ndarray, obj: int) -> Shapes:
    return Shapes(
        box_center=np.vstack([shapes.box_center, center]),
        box_half=np.vstack([shapes.box_half, half]),
        box_rot=np.concatenate([shapes.box_rot, rot[None]]),
        box_obj=np.append(shapes.box_obj, obj),
        cyl_center=shapes.cyl_center,
        cyl_axis=shapes.cyl_axis,
        cyl_radius=shapes.cyl_radius,
        cyl_half_height=shapes.cyl_half_height,
        cyl_obj=shapes.cyl_obj,
    )


# ---------------------------------------------------------------------------------------------------- cameras
def camera_ray_grid(K: np.ndarray, width: int, height: int, stride: int) -> np.ndarray:
    """Unit rays (H', W', 3), camera frame, through the centres of `stride` x `stride` pixel cells (read-only)."""
    return _camera_ray_grid(tuple(map(float, np.asarray(K).ravel())), width, height, stride)


@functools.lru_cache(maxsize=32)
def _camera_ray_grid(K: tuple[float, ...], width: int, height: int, stride: int) -> np.ndarray:
    u = (np.arange(width // stride) + 0.5) * stride
    v = (np.arange(height // stride) + 0.5) * stride
    uu, vv = np.meshgrid(u, v)
    pix = np.stack([uu, vv, np.ones_like(uu)], axis=-1)
    rays = pix @ np.linalg.inv(np.array(K).reshape(3, 3)).T
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    rays.flags.writeable = False
    return rays


def projected_bounds(corners_cam: np.ndarray, K: np.ndarray, z_near: float = 0.1) -> np.ndarray:
    """Image bounds (M, 4) x0, y0, x1, y1 of boxes given by corners (M, 8, 3), camera frame, near-clipped;
    rows of NaN for boxes entirely behind the near plane."""
    points, valid = clip_box_edges_near(corners_cam, z_near)
    with np.errstate(divide="ignore", invalid="ignore"):
        uvw = points @ K.T
        uv = uvw[..., :2] / uvw[..., 2:3]
    inf = np.inf
    lo = np.where(valid[..., None], uv, inf).min(axis=1)
    hi = np.where(valid[..., None], uv, -inf).max(axis=1)
    out = np.concatenate([lo, hi], axis=1)
    out[~valid.any(axis=1)] = np.nan
    return out


def camera_windows(bounds: np.ndarray, width: int, height: int, stride: int) -> list[list[tuple[int, int, int, int]]]:
    gw, gh = width // stride, height // stride
    out = []
    for x0, y0, x1, y1 in bounds:
        if not np.isfinite(x0) or x1 < 0 or y1 < 0 or x0 > width or y0 > height:
            out.append([])
            continue
        c0, c1 = max(int(np.floor(x0 / stride)) - 1, 0), min(int(np.ceil(x1 / stride)) + 1, gw)
        r0, r1 = max(int(np.floor(y0 / stride)) - 1, 0), min(int(np.ceil(y1 / stride)) + 1, gh)
        out.append([(r0, r1, c0, c1)] if (c1 > c0 and r1 > r0) else [])
    return out


def cast_camera(
    world: World, T_global_from_cam: np.ndarray, K: np.ndarray, width: int, height: int, stride: int
) -> CastResult:
    """The first surface along each `stride`-cell ray of a camera, and each object's unoccluded footprint."""
    T_cam_from_global = invert_transform(T_global_from_cam)
    shapes = world.shapes.transformed(T_cam_from_global)
    corners = box_corners(world.bounds_center, world.bounds_size, world.bounds_rotation)
    corners_cam = corners @ T_cam_from_global[:3, :3].T + T_cam_from_global[:3, 3]
    windows = camera_windows(projected_bounds(corners_cam, K), width, height, stride)
    dirs = camera_ray_grid(K, width, height, stride)
    return cast(dirs, shapes, windows, ground_plane_in(T_global_from_cam), 250.0)


_LIGHT = np.array([0.35, 0.25, 0.9]) / np.linalg.norm([0.35, 0.25, 0.9])
_BOX_FACES = np.array([[0, 1, 2, 3], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]])
_SKY_TOP, _SKY_BOTTOM = np.array([235, 190, 140.0]), np.array([250, 235, 215.0])  # BGR
_CYL_SIDES = 14


def render_camera(
    world: World,
    road_polygons: tuple[np.ndarray, np.ndarray],
    T_global_from_cam: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
) -> np.ndarray:
    """A shaded BGR image (height, width, 3) uint8: sky, ground, road surface, then objects far to near.

    `road_polygons` is (quads (Q, 4, 3) global, colours (Q, 3) BGR). Objects are painted far to near (painter's
    algorithm), each convex solid with its front faces only, which is exact for non-interpenetrating convex shapes.
    """
    T_cam_from_global = invert_transform(T_global_from_cam)
    R, t = T_cam_from_global[:3, :3], T_cam_from_global[:3, 3]
    img = _sky_and_ground(T_global_from_cam, K, width, height)
    cam_pos = T_global_from_cam[:3, 3]
    quads, quad_colours = road_polygons
    if len(quads):
        quads_cam = quads @ R.T + t
        near = (quads_cam[..., 2].max(axis=1) > 0.1) & (np.linalg.norm(quads.mean(axis=1) - cam_pos, axis=1) < 150)
        for q, c in zip(quads_cam[near], quad_colours[near]):
            _fill(img, q, K, (int(c[0]), int(c[1]), int(c[2])))
    corners = box_corners(world.bounds_center, world.bounds_size, world.bounds_rotation)
    bounds = projected_bounds(corners @ R.T + t, K)
    in_view = (
        np.isfinite(bounds[:, 0])
        & (bounds[:, 2] >= 0)
        & (bounds[:, 3] >= 0)
        & (bounds[:, 0] < width)
        & (bounds[:, 1] < height)
    )
    dist = np.linalg.norm(world.bounds_center - cam_pos, axis=1)
    shapes = world.shapes
    for obj in np.flatnonzero(in_view)[np.argsort(-dist[in_view], kind="stable")]:
        polys = []
        for i in np.flatnonzero(shapes.box_obj == obj):
            box = (CORNER_SIGNS * shapes.box_half[i]) @ shapes.box_rot[i].T + shapes.box_center[i]
            polys.append(box[_BOX_FACES])
        for i in np.flatnonzero(shapes.cyl_obj == obj):
            polys.append(_cylinder_faces(shapes.cyl_center[i], shapes.cyl_radius[i], shapes.cyl_half_height[i]))
        # nearer parts of one object last (a car's cabin over its body)
        polys.sort(key=lambda p: -float(np.linalg.norm(p.reshape(-1, 3).mean(axis=0) - cam_pos)))
        base = world.colours_bgr[obj]
        for solid in polys:
            for poly, normal in _front_faces(solid, cam_pos):
                shade = 0.45 + 0.55 * max(0.0, float(normal @ _LIGHT))
                colour = np.clip(base * shade, 0, 255)
                _fill(img, poly @ R.T + t, K, (int(colour[0]), int(colour[1]), int(colour[2])))
    return img


def _front_faces(solid: np.ndarray, cam_pos: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Faces (F, k, 3) of one convex solid, global frame, that face the camera, with outward unit normals."""
    centres = solid.mean(axis=1)
    n = np.cross(solid[:, 1] - solid[:, 0], solid[:, 2] - solid[:, 0])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    n = n / np.maximum(norm, 1e-12)
    outward = np.einsum("fi,fi->f", n, centres - solid.reshape(-1, 3).mean(axis=0)) < 0
    n[outward] *= -1
    facing = (np.einsum("fi,fi->f", n, cam_pos - centres) > 0) & (norm[:, 0] > 1e-12)
    return [(solid[f], n[f]) for f in np.flatnonzero(facing)]


def _cylinder_faces(center: np.ndarray, radius: float, half_height: float) -> np.ndarray:
    """A capped cylinder as a prism: (sides + 1, sides, 3) faces (side quads padded by repeating a vertex)."""
    ang = np.linspace(0, 2 * np.pi, _CYL_SIDES, endpoint=False)
    ring = np.stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(_CYL_SIDES)], axis=1) + center
    lo = ring - [0, 0, half_height]
    hi = ring + [0, 0, half_height]
    quads = np.stack([lo, np.roll(lo, -1, axis=0), np.roll(hi, -1, axis=0), hi], axis=1)  # (sides, 4, 3)
    pad = np.repeat(quads[:, 3:4], _CYL_SIDES - 4, axis=1)  # degenerate extra vertices do not change the fill
    return np.concatenate([np.concatenate([quads, pad], axis=1), hi[None]], axis=0)


def _fill(img: np.ndarray, poly_cam: np.ndarray, K: np.ndarray, colour: tuple[int, int, int]) -> None:
    clipped = clip_polygon_near(poly_cam, 0.1)
    if len(clipped) < 3:
        return
    uvw = clipped @ K.T
    uv = uvw[:, :2] / uvw[:, 2:3]
    h, w = img.shape[:2]
    if (uv[:, 0] < 0).all() or (uv[:, 1] < 0).all() or (uv[:, 0] >= w).all() or (uv[:, 1] >= h).all():
        return
    uv = np.clip(uv, -4 * w, 5 * w)  # keeps cv2's fixed-point arithmetic in range for near-plane vertices
    cv2.fillPoly(img, [np.round(uv * 16).astype(np.int32)], colour, lineType=cv2.LINE_AA, shift=4)


def _sky_and_ground(T_global_from_cam: np.ndarray, K: np.ndarray, width: int, height: int) -> np.ndarray:
    # Computed on a 1/8 grid and upsampled: the horizon and the gradients are smooth.
    s = 8
    dirs = camera_ray_grid(K, width, height, s) @ T_global_from_cam[:3, :3].T
    up = dirs[..., 2]
    sky_t = np.clip(up * 3, 0, 1)[..., None]
    sky = _SKY_BOTTOM * (1 - sky_t) + _SKY_TOP * sky_t
    ground = np.array([95, 120, 110.0]) * (0.85 + 0.15 * np.clip(-up * 4, 0, 1))[..., None]
    small = np.where((up > 0)[..., None], sky, ground).astype(np.float32)
    big = cv2.resize(small, (width, height), interpolation=cv2.INTER_LINEAR)
    return np.clip(big, 0, 255).astype(np.uint8)


def visible_fraction(result: CastResult, num_actors: int) -> tuple[np.ndarray, np.ndarray]:
    """Per actor: rays where it is the first surface (visible) and rays that would hit it alone (unoccluded)."""
    hits = result.hit[(result.hit >= 0) & (result.hit < num_actors)]
    visible = np.bincount(hits, minlength=num_actors)[:num_actors]
    return visible.astype(np.int64), result.unoccluded[:num_actors]


__all__ = [
    "GROUND",
    "NO_HIT",
    "World",
    "camera_ray_grid",
    "cast_camera",
    "lidar_ray_grid",
    "render_camera",
    "simulate_sweep",
    "visible_fraction",
]
