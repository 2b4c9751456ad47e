"""Procedural coloured objects and RGB-D frames rendered by Open3D's CPU ray casting (headless, no downloads).

Objects are extruded polygons with one albedo per face: an L-block (asymmetric), a box with six coloured faces and a
cylinder (symmetric about its z axis and under a flip). A scene puts the target on a tiled table in one of its
resting poses, adds distractors and sometimes an occluder between the camera and the target, and renders colour
(Lambert shading, pixel noise) and depth (Kinect-like axial noise growing with range and incidence angle, lateral
jitter, mm quantisation, dropouts at grazing angles, depth edges and at random). Frames: world z up, table top at
z = 0; camera x right, y down, z forward; object frame centred on the object's bounding box.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import ConvexHull

from pointglip_data.errors import require
from pointglip_data.geometry.transforms import apply_transform, invert_transform
from pointglip_data.pose.rotations import look_at, rotvec_to_matrix

OBJECT_NAMES = ("l_block", "box", "cylinder")
SYMMETRIES = ("none", "axis_z", "axis_z_flip")

# Saturated, well separated albedos (RGB in [0, 1]) so the HSV criterion has something to see.
PALETTE = {
    "red": (0.85, 0.12, 0.10),
    "orange": (0.95, 0.55, 0.08),
    "yellow": (0.92, 0.85, 0.12),
    "green": (0.15, 0.70, 0.20),
    "teal": (0.10, 0.65, 0.65),
    "blue": (0.12, 0.25, 0.85),
    "purple": (0.55, 0.20, 0.75),
    "pink": (0.95, 0.45, 0.70),
    "white": (0.90, 0.90, 0.88),
}


@dataclass(frozen=True)
class ColoredMesh:
    """A triangle mesh with one albedo per face, in its object frame (metres).

    vertices: (V, 3) float64; triangles: (F, 3) int64, counter-clockwise seen from outside; face_colors: (F, 3)
    float64 RGB in [0, 1]; symmetry: "none", "axis_z" (any rotation about z) or "axis_z_flip" (also z -> -z).
    """

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    face_colors: np.ndarray
    symmetry: str = "none"

    def face_normals_and_areas(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit outward face normals (F, 3) and face areas (F,) in m^2."""
        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        cross = np.cross(b - a, c - a)
        norm = np.linalg.norm(cross, axis=1)
        return cross / np.maximum(norm, 1e-300)[:, None], 0.5 * norm

    def transformed(self, T: np.ndarray) -> ColoredMesh:
        """The mesh with vertices mapped by the 4x4 transform `T`."""
        return replace(self, vertices=apply_transform(T, self.vertices))

    def to_open3d(self):
        """A legacy `open3d.geometry.TriangleMesh` with vertex colours (vertices unshared so each face keeps its
        colour), ready for `open3d.io.write_triangle_mesh`."""
        o3d = require("open3d", "pose")
        verts = self.vertices[self.triangles].reshape(-1, 3)
        mesh = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(verts),
            o3d.utility.Vector3iVector(np.arange(len(verts), dtype=np.int32).reshape(-1, 3)),
        )
        mesh.vertex_colors = o3d.utility.Vector3dVector(np.repeat(self.face_colors, 3, axis=0))
        mesh.compute_triangle_normals()
        return mesh


def triangulate_polygon(polygon_xy: np.ndarray) -> np.ndarray:
    """Triangles (K - 2, 3) of vertex indices covering a simple counter-clockwise polygon (K, 2), by ear clipping."""
    remaining = list(range(len(polygon_xy)))
    tris = []
    while len(remaining) > 3:
        for i in range(len(remaining)):
            a, b, c = remaining[i - 1], remaining[i], remaining[(i + 1) % len(remaining)]
            pa, pb, pc = polygon_xy[a], polygon_xy[b], polygon_xy[c]
            if _cross2(pb - pa, pc - pb) <= 1e-12:
                continue  # reflex or flat corner: not an ear
            others = polygon_xy[[j for j in remaining if j not in (a, b, c)]]
            if len(others) and np.any(_in_triangle(others, pa, pb, pc)):
                continue
            tris.append((a, b, c))
            remaining.pop(i)
            break
        else:
            raise ValueError("polygon is not simple and counter-clockwise")
    tris.append(tuple(remaining))
    return np.asarray(tris, dtype=np.int64)


def _cross2(u: np.ndarray, v: np.ndarray) -> float:
    return float(u[0] * v[1] - u[1] * v[0])


def _in_triangle(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    def side(p1, p2):
        return (p2[0] - p1[0]) * (p[:, 1] - p1[1]) - (p2[1] - p1[1]) * (p[:, 0] - p1[0])

    return (side(a, b) >= 0) & (side(b, c) >= 0) & (side(c, a) >= 0)


def extrude_polygon(
    name: str,
    polygon_xy: np.ndarray,
    height: float,
    side_colors: np.ndarray,
    cap_colors: np.ndarray,
    symmetry: str = "none",
) -> ColoredMesh:
    """Extrude a counter-clockwise polygon (K, 2) in metres along z by `height`, centred on its bounding box.

    side_colors: (K, 3), the colour of the face on edge k -> k+1; cap_colors: (2, 3), bottom (z-) and top (z+).
    """
    poly = np.asarray(polygon_xy, dtype=np.float64)
    k = len(poly)
    bottom = np.column_stack([poly, np.full(k, -height / 2)])
    top = np.column_stack([poly, np.full(k, height / 2)])
    verts, tris, colors = [], [], []

    def add(face_verts: np.ndarray, face_tris: np.ndarray, color: np.ndarray) -> None:
        base = sum(len(v) for v in verts)
        verts.append(face_verts)
        tris.append(face_tris + base)
        colors.append(np.repeat(np.asarray(color, dtype=np.float64)[None], len(face_tris), axis=0))

    for i in range(k):
        j = (i + 1) % k
        quad = np.stack([bottom[i], bottom[j], top[j], top[i]])
        add(quad, np.array([[0, 1, 2], [0, 2, 3]]), side_colors[i])
    cap = triangulate_polygon(poly)
    add(bottom, cap[:, ::-1], cap_colors[0])  # reversed so the bottom faces -z
    add(top, cap, cap_colors[1])
    vertices = np.concatenate(verts)
    vertices -= 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    return ColoredMesh(name, vertices, np.concatenate(tris), np.concatenate(colors), symmetry)


def _colors(*names: str) -> np.ndarray:
    return np.array([PALETTE[n] for n in names])


def make_object(name: str) -> ColoredMesh:
    """One of the benchmark objects by name: "l_block", "box" or "cylinder"."""
    if name == "l_block":
        # An L of 9 x 7 cm with 3 cm thick arms, 4 cm deep; neighbouring faces differ in colour.
        poly = np.array([[0, 0], [9, 0], [9, 3], [3, 3], [3, 7], [0, 7]], dtype=np.float64) / 100.0
        sides = _colors("red", "yellow", "blue", "green", "orange", "purple")
        return extrude_polygon(name, poly, 0.04, sides, _colors("teal", "pink"))
    if name == "box":
        poly = np.array([[0, 0], [6, 0], [6, 4], [0, 4]], dtype=np.float64) / 100.0
        return extrude_polygon(name, poly, 0.10, _colors("red", "green", "blue", "yellow"), _colors("purple", "orange"))
    if name == "cylinder":
        angles = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        poly = 0.035 * np.column_stack([np.cos(angles), np.sin(angles)])
        sides = np.repeat(_colors("teal"), 48, axis=0)
        return extrude_polygon(name, poly, 0.10, sides, _colors("orange", "orange"), symmetry="axis_z_flip")
    raise ValueError(f"unknown object {name!r}; choose from {', '.join(OBJECT_NAMES)}")


def make_box_mesh(name: str, size_xyz: tuple[float, float, float], colors: np.ndarray) -> ColoredMesh:
    """A box of `size_xyz` metres; colors: (6, 3) for the four sides then bottom and top (or (1, 3) for all)."""
    sx, sy, sz = size_xyz
    colors = np.asarray(colors, dtype=np.float64).reshape(-1, 3)
    if len(colors) == 1:
        colors = np.repeat(colors, 6, axis=0)
    poly = np.array([[0, 0], [sx, 0], [sx, sy], [0, sy]])
    return extrude_polygon(name, poly, sz, colors[:4], colors[4:6])


def make_cylinder_mesh(name: str, radius: float, height: float, color: np.ndarray, segments: int = 32) -> ColoredMesh:
    angles = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    poly = radius * np.column_stack([np.cos(angles), np.sin(angles)])
    color = np.asarray(color, dtype=np.float64).reshape(1, 3)
    return extrude_polygon(name, poly, height, np.repeat(color, segments, 0), np.repeat(color, 2, 0), "axis_z_flip")


def resting_rotations(mesh: ColoredMesh) -> tuple[np.ndarray, np.ndarray]:
    """Rotations (R, 3, 3) that put each convex-hull face of `mesh` down on a z-up table, and their probabilities
    (R,), proportional to the face area (a simple stand-in for the chance of landing on it)."""
    hull = ConvexHull(mesh.vertices)
    normals = hull.equations[:, :3]
    a, b, c = (mesh.vertices[hull.simplices[:, i]] for i in range(3))
    areas = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    keys, inverse = np.unique(np.round(normals, 6), axis=0, return_inverse=True)
    group_area = np.bincount(inverse.reshape(-1), weights=areas)
    down = np.array([0.0, 0.0, -1.0])
    rots = []
    for n in keys / np.linalg.norm(keys, axis=1, keepdims=True):
        axis = np.cross(n, down)
        s, c_ = np.linalg.norm(axis), float(np.dot(n, down))
        if s < 1e-9:
            rots.append(np.eye(3) if c_ > 0 else np.diag([1.0, -1.0, -1.0]))
        else:
            rots.append(rotvec_to_matrix(axis / s * np.arctan2(s, c_)))
    return np.stack(rots), group_area / group_area.sum()


@dataclass(frozen=True)
class SensorNoise:
    """Depth and colour noise of the simulated RGB-D camera (defaults: a Kinect-like structured-light sensor).

    Axial depth noise sigma(z, theta) = a + b (z - 0.4)^2 + c / sqrt(z) * theta^2 / (pi/2 - theta)^2 metres
    (Nguyen, Izadi and Lovell 2012); lateral jitter in pixels; depth quantised to `quantum_m`.
    """

    axial_a: float = 0.0012
    axial_b: float = 0.0019
    axial_c: float = 0.0001
    lateral_px: float = 0.5
    quantum_m: float = 0.001
    random_dropout: float = 0.01
    grazing_dropout_deg: float = 78.0
    edge_dropout: float = 0.5
    edge_jump_m: float = 0.02
    color_sigma: float = 0.015
    ambient: float = 0.4

    @classmethod
    def none(cls) -> SensorNoise:
        """A perfect sensor (for tests that need exact geometry)."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 90.0, 0.0, 1.0, 0.0)


@dataclass(frozen=True)
class SceneSettings:
    """How benchmark scenes are laid out and rendered."""

    width: int = 640
    height: int = 480
    focal_px: float = 525.0
    distance_m: tuple[float, float] = (0.5, 0.8)
    elevation_deg: tuple[float, float] = (30.0, 65.0)
    distractors: tuple[int, int] = (2, 4)
    occlusion_probability: float = 0.5
    min_visible_fraction: float = 0.45
    noise: SensorNoise = field(default_factory=SensorNoise)

    def intrinsic(self) -> np.ndarray:
        return np.array(
            [[self.focal_px, 0.0, (self.width - 1) / 2], [0.0, self.focal_px, (self.height - 1) / 2], [0.0, 0.0, 1.0]]
        )


@dataclass(frozen=True)
class PlacedMesh:
    mesh: ColoredMesh
    T_world_from_object: np.ndarray


@dataclass(frozen=True)
class Scene:
    """Meshes in the world; index 0 is the target."""

    objects: tuple[PlacedMesh, ...]
    T_world_from_cam: np.ndarray
    intrinsic: np.ndarray
    width: int
    height: int


@dataclass(frozen=True)
class RenderedFrame:
    """A rendered RGB-D frame with ground truth.

    color: (H, W, 3) uint8 RGB; depth_m: (H, W) float32 metres, 0 where invalid; intrinsic: (3, 3);
    T_cam_from_object: (4, 4) the target's true pose; box_xyxy: (4,) tight box of the target's visible pixels
    (pixel u is inside when x1 <= u < x2); target_mask: (H, W) bool; visible_fraction: share of the target's pixels
    not hidden by other objects.
    """

    color: np.ndarray
    depth_m: np.ndarray
    intrinsic: np.ndarray
    T_cam_from_object: np.ndarray
    box_xyxy: np.ndarray
    target_mask: np.ndarray
    visible_fraction: float
    mesh: ColoredMesh


def _place_on_table(mesh: ColoredMesh, rot: np.ndarray, xy: np.ndarray) -> np.ndarray:
    z_min = (mesh.vertices @ rot.T)[:, 2].min()
    T = np.eye(4)
    T[:3, :3] = rot
    T[:3, 3] = [xy[0], xy[1], -z_min]
    return T


def _random_resting_pose(mesh: ColoredMesh, xy: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    rots, probs = resting_rotations(mesh)
    rot = rotvec_to_matrix(np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)])) @ rots[rng.choice(len(rots), p=probs)]
    return _place_on_table(mesh, rot, xy)


def _table_mesh(rng: np.random.Generator, size: float = 1.2, tiles: int = 12) -> ColoredMesh:
    """A table top at z = 0 made of tiles of slightly different wood shades, 3 cm thick."""
    edge = np.linspace(-size / 2, size / 2, tiles + 1)
    x0, y0 = np.meshgrid(edge[:-1], edge[:-1], indexing="ij")
    x0, y0 = x0.ravel(), y0.ravel()
    step = size / tiles
    corners = np.stack(
        [
            np.column_stack([x0 + dx, y0 + dy, np.zeros_like(x0)])
            for dx, dy in ((0, 0), (step, 0), (step, step), (0, step))
        ],
        1,
    )
    verts = corners.reshape(-1, 3)
    base = 4 * np.arange(len(x0))[:, None]
    tris = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
    shade = rng.uniform(0.9, 1.1, size=len(x0))[:, None] * np.array([0.72, 0.58, 0.42])
    colors = np.clip(np.concatenate([shade, shade]), 0, 1)
    return ColoredMesh("table", verts, tris, colors)


def make_scene(object_name: str, rng: np.random.Generator, settings: SceneSettings = SceneSettings()) -> Scene:
    """Lay out a random scene: the target in a resting pose, distractors, maybe an occluder, and a camera."""
    target = make_object(object_name)
    T_target = _random_resting_pose(target, np.zeros(2), rng)
    centre = T_target[:3, 3]
    dist = rng.uniform(*settings.distance_m)
    elev = np.deg2rad(rng.uniform(*settings.elevation_deg))
    azim = rng.uniform(-np.pi, np.pi)
    eye = centre + dist * np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    T_world_from_cam = look_at(eye, centre + rng.normal(0.0, 0.02, 3))
    placed = [PlacedMesh(target, T_target)]
    r_target = float(np.linalg.norm(target.vertices, axis=1).max())
    occupied = [(np.zeros(2), r_target)]
    names = list(PALETTE)
    for i in range(int(rng.integers(settings.distractors[0], settings.distractors[1] + 1))):
        color = np.array(PALETTE[names[int(rng.integers(len(names)))]]) * rng.uniform(0.8, 1.0)
        if rng.random() < 0.5:
            mesh = make_box_mesh(f"distractor{i}", tuple(rng.uniform(0.03, 0.08, 3)), color)
        else:
            mesh = make_cylinder_mesh(f"distractor{i}", rng.uniform(0.015, 0.035), rng.uniform(0.04, 0.12), color)
        radius = float(np.linalg.norm(mesh.vertices, axis=1).max())
        for _ in range(30):  # rejection sampling for a free spot on the table
            xy = rng.normal(0.0, 0.15, 2)
            if all(np.linalg.norm(xy - c) > r + radius + 0.015 for c, r in occupied):
                occupied.append((xy, radius))
                placed.append(PlacedMesh(mesh, _random_resting_pose(mesh, xy, rng)))
                break
    if rng.random() < settings.occlusion_probability:
        to_cam = eye[:2] - centre[:2]
        to_cam /= np.linalg.norm(to_cam)
        side = np.array([-to_cam[1], to_cam[0]])
        footprint = (rng.uniform(0.03, 0.06), rng.uniform(0.03, 0.06))
        r_occ = float(np.linalg.norm(np.asarray(footprint)) / 2)
        gap = r_target + r_occ + rng.uniform(0.01, 0.04)
        # Tall enough to cut the line of sight to the target somewhere between 30 % and 80 % of its height.
        top_z = float(apply_transform(T_target, target.vertices)[:, 2].max())
        height = min(rng.uniform(0.3, 0.8) * top_z + gap * np.tan(elev), 0.35)
        occluder = make_box_mesh("occluder", (*footprint, height), np.array(PALETTE["white"]) * rng.uniform(0.7, 1.0))
        xy = centre[:2] + to_cam * gap + side * rng.choice([-1, 1]) * rng.uniform(0.3, 0.9) * (r_target + r_occ)
        rot = rotvec_to_matrix(np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)]))
        placed.append(PlacedMesh(occluder, _place_on_table(occluder, rot, xy)))
    placed.append(PlacedMesh(_table_mesh(rng), np.eye(4)))
    return Scene(tuple(placed), T_world_from_cam, settings.intrinsic(), settings.width, settings.height)


def camera_rays(intrinsic: np.ndarray, T_world_from_cam: np.ndarray, width: int, height: int) -> np.ndarray:
    """Rays (H, W, 6) float32 [origin, direction] in the world; the direction has camera-frame z = 1, so the ray
    parameter at a hit is the z-depth. Pixel (u, v) looks through K^-1 [u, v, 1] (pixel centres at integers)."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pix = np.stack([u, v, np.ones_like(u)], axis=-1)
    dirs_cam = pix @ np.linalg.inv(intrinsic).T
    dirs_world = dirs_cam @ T_world_from_cam[:3, :3].T
    origins = np.broadcast_to(T_world_from_cam[:3, 3], dirs_world.shape)
    return np.concatenate([origins, dirs_world], axis=-1).astype(np.float32)


def _cast(meshes: list[ColoredMesh], rays: np.ndarray) -> dict[str, np.ndarray]:
    o3d = require("open3d", "pose")
    scene = o3d.t.geometry.RaycastingScene()
    for mesh in meshes:
        scene.add_triangles(
            o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.triangles.astype(np.uint32))
        )
    ans = scene.cast_rays(o3d.core.Tensor(rays))
    return {k: ans[k].numpy() for k in ("t_hit", "geometry_ids", "primitive_ids", "primitive_normals")}


def render(scene: Scene, rng: np.random.Generator, noise: SensorNoise = SensorNoise()) -> RenderedFrame:
    """Render `scene` to a noisy RGB-D frame with the target's (objects[0]) ground truth."""
    world_meshes = [p.mesh.transformed(p.T_world_from_object) for p in scene.objects]
    rays = camera_rays(scene.intrinsic, scene.T_world_from_cam, scene.width, scene.height)
    hit = _cast(world_meshes, rays)
    t_hit = hit["t_hit"].astype(np.float64)
    ids = hit["geometry_ids"].astype(np.int64)
    valid = np.isfinite(t_hit)
    ids[~valid] = -1
    prim = np.where(valid, hit["primitive_ids"].astype(np.int64), 0)

    # Colour: per-face albedo, Lambert shading from a light above and behind the camera, pixel noise.
    albedo = np.full(t_hit.shape + (3,), 0.25)
    normals = hit["primitive_normals"].astype(np.float64)
    dirs = rays[..., 3:].astype(np.float64)
    unit_dirs = dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
    facing = np.sum(normals * unit_dirs, axis=-1)
    normals = np.where((facing > 0)[..., None], -normals, normals)  # face the camera
    for gid, mesh in enumerate(world_meshes):
        sel = ids == gid
        albedo[sel] = mesh.face_colors[prim[sel]]
    light = scene.T_world_from_cam[:3, :3] @ np.array([0.3, -1.0, -0.6])
    light = -light / np.linalg.norm(light)
    light[2] = abs(light[2])
    light /= np.linalg.norm(light)
    lambert = np.clip(normals @ light, 0.0, 1.0)
    shade = np.where(valid, noise.ambient + (1 - noise.ambient) * lambert, 1.0)
    color = albedo * shade[..., None] + rng.normal(0.0, noise.color_sigma, albedo.shape)
    color = (np.clip(color, 0, 1) * 255 + 0.5).astype(np.uint8)

    depth = _noisy_depth(t_hit, valid, np.abs(facing), rng, noise)

    T_cam_from_world = invert_transform(scene.T_world_from_cam)
    T_cam_from_object = T_cam_from_world @ scene.objects[0].T_world_from_object
    mask = ids == 0
    alone = _cast([world_meshes[0]], rays)
    alone_count = int(np.isfinite(alone["t_hit"]).sum())
    visible = float(mask.sum() / alone_count) if alone_count else 0.0
    if mask.any():
        vs, us = np.nonzero(mask)
        box = np.array([us.min(), vs.min(), us.max() + 1, vs.max() + 1], dtype=np.float64)
    else:
        box = np.zeros(4)
    return RenderedFrame(
        color, depth, scene.intrinsic.copy(), T_cam_from_object, box, mask, visible, scene.objects[0].mesh
    )


def _noisy_depth(
    z: np.ndarray, valid: np.ndarray, cos_incidence: np.ndarray, rng: np.random.Generator, noise: SensorNoise
) -> np.ndarray:
    """Depth (H, W) float32 metres with the sensor model applied; 0 marks a dropout."""
    h, w = z.shape
    z = np.where(valid, z, 0.0)
    if noise.lateral_px > 0:  # lateral jitter: each pixel reports a depth from a slightly shifted pixel
        du = np.clip(np.rint(rng.normal(0, noise.lateral_px, (h, w))).astype(np.int64) + np.arange(w), 0, w - 1)
        dv = np.clip(
            np.rint(rng.normal(0, noise.lateral_px, (h, w))).astype(np.int64) + np.arange(h)[:, None], 0, h - 1
        )
        z = z[dv, du]
        cos_incidence = cos_incidence[dv, du]
        valid = valid[dv, du]
    theta = np.arccos(np.clip(cos_incidence, 0.0, 1.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma = (
            noise.axial_a
            + noise.axial_b * (z - 0.4) ** 2
            + noise.axial_c / np.sqrt(np.maximum(z, 1e-3)) * theta**2 / np.maximum(np.pi / 2 - theta, 1e-3) ** 2
        )
    out = z + rng.normal(0.0, 1.0, z.shape) * sigma
    drop = ~valid | (theta > np.deg2rad(noise.grazing_dropout_deg)) | (rng.random(z.shape) < noise.random_dropout)
    if noise.edge_dropout > 0:
        jump = np.zeros_like(valid)
        dz_u = np.abs(np.diff(z, axis=1)) > noise.edge_jump_m
        dz_v = np.abs(np.diff(z, axis=0)) > noise.edge_jump_m
        jump[:, 1:] |= dz_u
        jump[:, :-1] |= dz_u
        jump[1:, :] |= dz_v
        jump[:-1, :] |= dz_v
        drop |= jump & (rng.random(z.shape) < noise.edge_dropout)
    if noise.quantum_m > 0:
        out = np.rint(out / noise.quantum_m) * noise.quantum_m
    out[drop] = 0.0
    return out.astype(np.float32)


def render_benchmark_frame(
    object_name: str, rng: np.random.Generator, settings: SceneSettings = SceneSettings(), max_tries: int = 10
) -> RenderedFrame:
    """A random scene rendered to a frame where at least `settings.min_visible_fraction` of the target is seen."""
    frame = None
    for _ in range(max_tries):
        frame = render(make_scene(object_name, rng, settings), rng, settings.noise)
        if frame.visible_fraction >= settings.min_visible_fraction and frame.target_mask.sum() > 200:
            return frame
    assert frame is not None
    return frame
