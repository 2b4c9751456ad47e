"""Scene layout: a curved road, the ego's drive along it, objects in lanes, on kerbs and sidewalks, and buildings.

Every position is given in road coordinates (arc length `s` along the centre line, lateral offset `d`, left
positive) and turned into global x, y, yaw. Moving objects share their track's speed, so nothing ever collides.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pointglip_data.synth.categories import CATEGORIES, CategorySpec
from pointglip_data.synth.raycast import Shapes

EGO_LANE = -1.75
EGO_SPEED_RANGE = (3.0, 8.0)


@dataclass(frozen=True, eq=False)
class RoadPath:
    """The road centre line sampled every metre: arc length (K,), positions (K, 2) global, headings (K,) rad."""

    s: np.ndarray
    xy: np.ndarray
    heading: np.ndarray

    def pose(self, s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Global xy (n, 2) and heading (n,) at arc lengths `s` and lateral offsets `d` (metres, left positive)."""
        s = np.atleast_1d(np.asarray(s, dtype=np.float64))
        d = np.broadcast_to(np.asarray(d, dtype=np.float64), s.shape)
        x = np.interp(s, self.s, self.xy[:, 0])
        y = np.interp(s, self.s, self.xy[:, 1])
        h = np.interp(s, self.s, self.heading)
        normal = np.stack([-np.sin(h), np.cos(h)], axis=-1)
        return np.stack([x, y], axis=-1) + d[:, None] * normal, h


@dataclass(frozen=True, eq=False)
class Actor:
    """An annotated object: category, size (w, l, h), road coordinates at t=0, motion and look."""

    index: int
    category: CategorySpec
    size_wlh: np.ndarray
    s0: float
    d: float
    yaw_offset: float  # relative to the road heading
    speed: float  # along +s (negative: against it)
    attribute: str
    rider: bool
    colour_bgr: tuple[int, int, int]
    coverage: bool = False  # placed to make sure its class appears in the dataset

    def pose(self, path: RoadPath, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Global box centre (n, 3) and yaw (n,) at scene times `t` (seconds)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        xy, h = path.pose(self.s0 + self.speed * t, np.full(t.shape, self.d))
        z = np.full(t.shape, 0.5 * self.size_wlh[2])
        return np.concatenate([xy, z[:, None]], axis=1), h + self.yaw_offset


@dataclass(frozen=True, eq=False)
class Scenery:
    """Unannotated static geometry (buildings, poles) as global-frame shapes, with colours for rendering."""

    shapes: Shapes
    colours_bgr: np.ndarray  # (num_objects, 3)
    reflectivity: np.ndarray  # (num_objects,)
    num_objects: int


@dataclass(frozen=True, eq=False)
class SceneLayout:
    index: int
    path: RoadPath
    ego_s0: float
    ego_speed: float
    duration: float  # seconds
    actors: list[Actor]
    scenery: Scenery
    road_half_width: float = 9.5
    sidewalk_outer: float = 13.5
    extra: dict = field(default_factory=dict)

    def ego_pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ego (rear axle, on the ground) global xy (n, 2) and yaw (n,) at times `t`."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        return self.path.pose(self.ego_s0 + self.ego_speed * t, np.full(t.shape, EGO_LANE))


def make_road(rng: np.random.Generator, length: float, origin_margin: float = 80.0) -> RoadPath:
    """A gently curving centre line of `length` metres, shifted so every point is >= `origin_margin` from the axes
    (the map raster covers the positive quadrant)."""
    s = np.arange(0.0, length + 1.0, 1.0)
    amp = rng.uniform(0.0, 0.35)
    wavelength = rng.uniform(180.0, 420.0)
    phase = rng.uniform(0, 2 * np.pi)
    h0 = rng.uniform(-np.pi, np.pi)
    heading = h0 + amp * np.sin(2 * np.pi * s / wavelength + phase) - amp * np.sin(phase)
    step = np.stack([np.cos(heading), np.sin(heading)], axis=1)
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(0.5 * (step[1:] + step[:-1]), axis=0)])
    xy += origin_margin - xy.min(axis=0)
    return RoadPath(s, xy, heading)


# Where things go: static strips (lateral offset, sides) and moving tracks (offset, direction).
STATIC_STRIPS = {
    "parking": 8.2,
    "barrier": 6.95,
    "kerb": 10.0,
    "outer": 13.0,
}
LANES = ((-1.75, +1), (-5.25, +1), (1.75, -1), (5.25, -1))
SIDEWALK_TRACKS = {"walk": (11.8, 1.3), "cycle": (10.85, 3.5)}


def _strip_for(cat: CategorySpec) -> str:
    if cat.zone in ("lane", "parking"):
        return "parking"
    if cat.name in ("movable_object.barrier", "movable_object.trafficcone", "movable_object.debris"):
        return "barrier"
    if cat.name == "static_object.bicycle_rack":
        return "outer"
    return "kerb"


def _track_for(cat: CategorySpec) -> str:
    if cat.zone == "lane" or cat.name == "vehicle.motorcycle":
        return "lane"
    if cat.name in ("vehicle.bicycle", "human.pedestrian.personal_mobility"):
        return "cycle"
    return "walk"


def _sample_categories(rng: np.random.Generator, n: int, must_have: list[CategorySpec]) -> list[CategorySpec]:
    # Tempered nuScenes frequencies: rare classes stay rare, but not so rare that a small dataset never has them.
    w = np.array([c.weight for c in CATEGORIES]) ** 0.6
    picks = rng.choice(len(CATEGORIES), size=max(n - len(must_have), 0), p=w / w.sum())
    return list(must_have) + [CATEGORIES[i] for i in picks]


def _attribute(cat: CategorySpec, moving: bool, rider: bool) -> str:
    if cat.name.startswith("human.pedestrian"):
        return "pedestrian.moving" if moving else "pedestrian.standing"
    if cat.name in ("vehicle.bicycle", "vehicle.motorcycle"):
        return "cycle.with_rider" if rider else "cycle.without_rider"
    if cat.name.startswith("vehicle."):
        return "vehicle.moving" if moving else "vehicle.parked"
    return ""


class _Intervals:
    """Occupied [lo, hi] intervals along one strip or track, for rejection sampling without overlaps."""

    def __init__(self) -> None:
        self.spans: list[tuple[float, float]] = []

    def free(self, lo: float, hi: float) -> bool:
        return all(hi <= a or lo >= b for a, b in self.spans)

    def take(self, lo: float, hi: float) -> None:
        self.spans.append((lo, hi))


def make_scene(
    rng: np.random.Generator,
    index: int,
    duration: float,
    num_objects: int,
    must_have: list[CategorySpec],
) -> SceneLayout:
    """Lay out one scene: road, ego drive, `num_objects` annotated actors (the `must_have` ones first), scenery.

    `must_have` actors are placed near the ego's drive so that they are annotated (class coverage).
    """
    ego_speed = float(rng.uniform(*EGO_SPEED_RANGE))
    travel = ego_speed * duration
    margin_behind, margin_ahead = 90.0, 110.0
    path = make_road(rng, margin_behind + travel + margin_ahead + 60.0)
    ego_s0 = margin_behind
    s_lo, s_hi = ego_s0 - 70.0, ego_s0 + travel + 80.0
    occupied: dict[tuple[str, float], _Intervals] = {}
    actors: list[Actor] = []
    lane_speed = {(-1.75, +1): ego_speed}
    for lane in LANES[1:]:
        lane_speed[lane] = float(rng.uniform(3.0, 10.0))
    track_direction = {(t, side): float(rng.choice([-1.0, 1.0])) for t in SIDEWALK_TRACKS for side in (-1.0, 1.0)}
    for k, cat in enumerate(_sample_categories(rng, num_objects, must_have)):
        near = k < len(must_have)
        size = np.maximum(np.array(cat.size_wlh) * (1 + cat.size_jitter * rng.standard_normal(3)), 0.15)
        moving = bool(rng.random() < cat.moving)
        rider = bool(cat.shape == "rider" and (moving or rng.random() < 0.3))
        placed = None
        for attempt in range(200 if near else 30):
            if near and attempt >= 100 and cat.zone in ("lane", "parking"):
                moving = True  # a coverage vehicle that finds no parking space joins the traffic
            side = float(rng.choice([-1.0, 1.0]))
            if moving:
                track = _track_for(cat)
                if track == "lane":
                    lane = LANES[int(rng.integers(len(LANES)))]
                    d, speed = lane[0], lane_speed[lane] * lane[1]
                    key = ("lane", d)
                else:
                    d0, speed0 = SIDEWALK_TRACKS[track]
                    d, speed = side * d0, speed0 * track_direction[(track, side)]
                    key = (track, d)
                yaw_offset = 0.0 if speed >= 0 else np.pi
            else:
                strip = _strip_for(cat)
                d = side * STATIC_STRIPS[strip]
                speed = 0.0
                # barriers and cones stand in the gaps between parked vehicles: they share one set of intervals
                key = ("parking" if strip == "barrier" else strip, side)
                if cat.name == "movable_object.barrier":
                    yaw_offset = np.pi / 2 + rng.normal(0, 0.05)
                elif max(size[0], size[1]) > 0.9:
                    yaw_offset = float(rng.choice([0.0, np.pi])) + rng.normal(0, 0.03)
                else:
                    yaw_offset = float(rng.uniform(-np.pi, np.pi))
            s0 = float(rng.uniform(ego_s0 - 30.0, ego_s0 + travel + 45.0) if near else rng.uniform(s_lo, s_hi))
            if key == ("lane", EGO_LANE):
                # traffic in the ego lane keeps its distance: never within 12 m ahead or 8 m behind the ego
                gap = s0 - ego_s0
                if -8.0 - size[1] < gap < 12.0 + size[1]:
                    continue
            # footprint along s: the extent of the rotated box projected on the road direction, plus clearance
            along = abs(np.cos(yaw_offset)) * size[1] + abs(np.sin(yaw_offset)) * size[0]
            clearance = 4.0 if key[0] == "lane" else 0.6
            lo, hi = s0 - along / 2 - clearance, s0 + along / 2 + clearance
            slots = occupied.setdefault(key, _Intervals())
            if slots.free(lo, hi):
                slots.take(lo, hi)
                placed = (s0, d, yaw_offset, speed)
                if near and key[0] != "lane" and key[0] != "parking":
                    # keep the parking strip on its side clear along the line of sight of the approaching ego,
                    # so class-coverage objects are actually seen
                    occupied.setdefault(("parking", float(np.sign(d))), _Intervals()).take(s0 - 9.0, s0 + 1.0)
                break
        if placed is None:
            continue
        s0, d, yaw_offset, speed = placed
        jitter = rng.integers(-25, 26, size=3)
        colour = tuple(int(np.clip(c + j, 0, 255)) for c, j in zip(cat.colour_bgr, jitter))
        actors.append(
            Actor(
                index=len(actors),
                category=cat,
                size_wlh=size,
                s0=s0,
                d=float(d),
                yaw_offset=float(yaw_offset),
                speed=float(speed),
                attribute=_attribute(cat, moving, rider),
                rider=rider,
                colour_bgr=colour,
                coverage=near,
            )
        )
    scenery = make_scenery(rng, path, s_lo - 40.0, s_hi + 60.0, first_object=len(actors))
    return SceneLayout(index, path, ego_s0, ego_speed, duration, actors, scenery)


def make_scenery(rng: np.random.Generator, path: RoadPath, s_lo: float, s_hi: float, first_object: int) -> Scenery:
    """Buildings behind the sidewalks and poles on the kerb, global frame, numbered from `first_object`."""
    centers, halves, yaws, colours, refl = [], [], [], [], []
    for side in (-1.0, 1.0):
        s = s_lo
        while s < s_hi:
            length = rng.uniform(12.0, 38.0)
            depth = rng.uniform(8.0, 18.0)
            height = rng.uniform(6.0, 24.0)
            xy, h = path.pose(s + length / 2, side * (15.5 + depth / 2))
            centers.append([xy[0, 0], xy[0, 1], height / 2])
            halves.append([length / 2, depth / 2, height / 2])
            yaws.append(h[0])
            grey = int(rng.integers(90, 200))
            colours.append([grey, grey + int(rng.integers(-15, 15)), grey + int(rng.integers(-20, 20))])
            refl.append(rng.uniform(15, 35))
            s += length + rng.uniform(3.0, 14.0)
    n_buildings = len(centers)
    pole_centers, pole_obj = [], []
    for side in (-1.0, 1.0):
        for s in np.arange(s_lo + rng.uniform(0, 10), s_hi, rng.uniform(14.0, 24.0)):
            xy, _ = path.pose(s, side * 14.6)
            pole_centers.append([xy[0, 0], xy[0, 1], 3.5])
            pole_obj.append(first_object + n_buildings + len(pole_obj))
            colours.append([70, 70, 70])
            refl.append(45.0)
    yaws_a = np.array(yaws)
    c, s_ = np.cos(yaws_a), np.sin(yaws_a)
    rot = np.zeros((n_buildings, 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s_, s_, c, 1.0
    n_poles = len(pole_centers)
    shapes = Shapes(
        box_center=np.array(centers).reshape(-1, 3),
        box_half=np.array(halves).reshape(-1, 3),
        box_rot=rot,
        box_obj=np.arange(first_object, first_object + n_buildings),
        cyl_center=np.array(pole_centers).reshape(-1, 3),
        cyl_axis=np.tile([0.0, 0.0, 1.0], (n_poles, 1)),
        cyl_radius=np.full(n_poles, 0.18),
        cyl_half_height=np.full(n_poles, 3.5),
        cyl_obj=np.array(pole_obj, dtype=np.int64),
    )
    return Scenery(shapes, np.array(colours, dtype=np.float64), np.array(refl), n_buildings + n_poles)


def actor_shapes(actor: Actor, center: np.ndarray, yaw: float, obj: int) -> Shapes:
    """The solid shapes of one actor at a global pose; all lie inside its annotation box."""
    w, l, h = (float(v) for v in actor.size_wlh)
    shape = actor.category.shape
    boxes: list[tuple[tuple[float, float, float], tuple[float, float, float]]] = []  # (local centre, half)
    cyls: list[tuple[tuple[float, float, float], float, float]] = []  # (local centre, radius, half height)
    z0 = -h / 2
    if shape == "car":
        boxes.append(((0.0, 0.0, z0 + 0.35 * h), (l / 2, w / 2, 0.23 * h)))
        boxes.append(((-0.05 * l, 0.0, z0 + 0.79 * h), (0.275 * l, 0.46 * w, 0.21 * h)))
    elif shape == "truck":
        boxes.append(((0.39 * l, 0.0, z0 + 0.475 * h), (0.11 * l, w / 2, 0.375 * h)))
        boxes.append(((-0.11 * l, 0.0, z0 + 0.55 * h), (0.39 * l, w / 2, 0.45 * h)))
    elif shape == "rider":
        frame_h = 0.5 * h if actor.rider else 0.55 * h
        boxes.append(((0.0, 0.0, z0 + 0.1 * h + frame_h / 2), (l / 2, 0.175 * w, frame_h / 2)))
        if actor.rider:
            cyls.append(((-0.05 * l, 0.0, z0 + 0.725 * h), min(0.25, 0.45 * w), 0.275 * h))
    elif shape == "person":
        cyls.append(((0.0, 0.0, 0.0), 0.45 * min(w, l), h / 2))
    elif shape == "cone":
        cyls.append(((0.0, 0.0, 0.0), 0.4 * min(w, l), h / 2))
    else:  # block, flat
        clearance = 0.08 * h if actor.category.name.startswith("vehicle.bus") else 0.0
        boxes.append(((0.0, 0.0, clearance / 2), (l / 2, w / 2, (h - clearance) / 2)))
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    bc = np.array([b[0] for b in boxes]).reshape(-1, 3) @ R.T + center
    cc = np.array([cy[0] for cy in cyls]).reshape(-1, 3) @ R.T + center
    return Shapes(
        box_center=bc,
        box_half=np.array([b[1] for b in boxes]).reshape(-1, 3),
        box_rot=np.repeat(R[None], len(boxes), axis=0),
        box_obj=np.full(len(boxes), obj, dtype=np.int64),
        cyl_center=cc,
        cyl_axis=np.tile([0.0, 0.0, 1.0], (len(cyls), 1)),
        cyl_radius=np.array([cy[1] for cy in cyls], dtype=np.float64),
        cyl_half_height=np.array([cy[2] for cy in cyls], dtype=np.float64),
        cyl_obj=np.full(len(cyls), obj, dtype=np.int64),
    )


def merge_shapes(parts: list[Shapes]) -> Shapes:
    """Concatenate shape sets (object indices are kept as given)."""
    return Shapes(
        box_center=np.concatenate([p.box_center for p in parts]).reshape(-1, 3),
        box_half=np.concatenate([p.box_half for p in parts]).reshape(-1, 3),
        box_rot=np.concatenate([p.box_rot for p in parts]).reshape(-1, 3, 3),
        box_obj=np.concatenate([p.box_obj for p in parts]).astype(np.int64),
        cyl_center=np.concatenate([p.cyl_center for p in parts]).reshape(-1, 3),
        cyl_axis=np.concatenate([p.cyl_axis for p in parts]).reshape(-1, 3),
        cyl_radius=np.concatenate([p.cyl_radius for p in parts]),
        cyl_half_height=np.concatenate([p.cyl_half_height for p in parts]),
        cyl_obj=np.concatenate([p.cyl_obj for p in parts]).astype(np.int64),
    )
