"""The 23 nuScenes categories with what the generator needs: size priors, frequency, where they stand, shape, colour.

Sizes are (width, length, height) means in metres close to nuScenes' per-class averages; `weight` is proportional
to the class's share of v1.0-trainval annotations (so rare classes stay rare); `zone` says where an object is placed.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass


@dataclass(frozen=True)
class CategorySpec:
    name: str
    description: str
    size_wlh: tuple[float, float, float]
    size_jitter: float  # relative std-dev of each dimension
    weight: float  # share of annotations in nuScenes v1.0-trainval, in thousands
    zone: str  # lane | parking | roadside | sidewalk | road
    shape: str  # car | truck | block | rider | person | cone | flat
    moving: float  # probability of moving
    speed: float  # m/s when moving
    colour_bgr: tuple[int, int, int]
    reflectivity: float  # lidar intensity scale, 0..255

    @property
    def token(self) -> str:
        return hashlib.md5(f"category:{self.name}".encode()).hexdigest()


CATEGORIES: tuple[CategorySpec, ...] = (
    CategorySpec("human.pedestrian.adult", "Adult subcategory.", (0.67, 0.73, 1.77), 0.08, 208.0, "sidewalk", "person", 0.6, 1.3, (60, 60, 200), 18),
    CategorySpec("human.pedestrian.child", "Child subcategory.", (0.51, 0.53, 1.38), 0.08, 2.2, "sidewalk", "person", 0.6, 1.1, (80, 120, 230), 18),
    CategorySpec("human.pedestrian.wheelchair", "Wheelchairs.", (0.77, 1.09, 1.37), 0.06, 0.5, "sidewalk", "block", 0.5, 0.9, (120, 80, 200), 20),
    CategorySpec("human.pedestrian.stroller", "Strollers.", (0.63, 0.95, 1.17), 0.06, 1.1, "sidewalk", "block", 0.5, 1.0, (150, 90, 210), 16),
    CategorySpec("human.pedestrian.personal_mobility", "A small electric or self-propelled vehicle, e.g. skateboard, segway.", (0.62, 1.21, 1.71), 0.08, 1.3, "sidewalk", "person", 0.8, 2.5, (90, 160, 240), 18),
    CategorySpec("human.pedestrian.police_officer", "Police officer.", (0.72, 0.73, 1.83), 0.05, 0.7, "roadside", "person", 0.2, 1.0, (140, 40, 40), 30),
    CategorySpec("human.pedestrian.construction_worker", "Construction worker", (0.72, 0.72, 1.74), 0.06, 9.2, "roadside", "person", 0.3, 0.9, (0, 140, 255), 45),
    CategorySpec("animal", "All animals, e.g. cats, rats, dogs, deer, birds.", (0.36, 0.73, 0.51), 0.25, 0.8, "sidewalk", "block", 0.6, 1.2, (40, 90, 140), 10),
    CategorySpec("vehicle.car", "Vehicle designed primarily for personal use, e.g. sedans, hatch-backs, wagons, vans, mini-vans, SUVs and jeeps.", (1.95, 4.62, 1.73), 0.07, 493.0, "lane", "car", 0.55, 7.0, (200, 120, 40), 25),
    CategorySpec("vehicle.motorcycle", "Gasoline or electric powered 2-wheeled vehicle designed to move rapidly (at the speed of standard cars) on the road surface.", (0.77, 2.11, 1.47), 0.08, 12.6, "lane", "rider", 0.6, 6.0, (30, 30, 160), 28),
    CategorySpec("vehicle.bicycle", "Human or electric powered 2-wheeled vehicle designed to travel at lower speeds either on road surface, sidewalks or bike paths.", (0.60, 1.70, 1.28), 0.08, 11.9, "roadside", "rider", 0.4, 3.5, (40, 200, 200), 20),
    CategorySpec("vehicle.bus.bendy", "Bendy bus subcategory. Annotate each section of the bendy bus individually.", (2.94, 17.3, 3.47), 0.05, 1.8, "lane", "block", 0.6, 6.0, (20, 180, 120), 30),
    CategorySpec("vehicle.bus.rigid", "Rigid bus subcategory.", (2.95, 11.19, 3.49), 0.05, 14.5, "lane", "block", 0.6, 6.0, (40, 160, 60), 30),
    CategorySpec("vehicle.truck", "Vehicles primarily designed to haul cargo including pick-ups, lorrys, trucks and semi-tractors. Trailers hauled after a semi-tractor should be labeled as vehicle.trailer", (2.51, 6.93, 2.84), 0.12, 88.5, "lane", "truck", 0.5, 6.0, (170, 170, 170), 30),
    CategorySpec("vehicle.construction", "Vehicles primarily designed for construction. Typically very slow moving or stationary. Cranes and extremities of construction vehicles are only included in annotations if they interfere with traffic. Trucks used to haul rocks or building materials are considered vehicle.truck rather than construction vehicles.", (2.85, 6.37, 3.19), 0.12, 14.7, "parking", "truck", 0.1, 1.5, (0, 200, 240), 32),
    CategorySpec("vehicle.emergency.ambulance", "All types of ambulances.", (2.45, 6.52, 2.73), 0.05, 0.05, "lane", "truck", 0.7, 8.0, (240, 240, 240), 45),
    CategorySpec("vehicle.emergency.police", "All types of police vehicles including police bicycles and motorcycles.", (2.00, 4.98, 1.71), 0.05, 0.6, "lane", "car", 0.6, 8.0, (120, 30, 10), 40),
    CategorySpec("vehicle.trailer", "Any vehicle trailer, both for trucks, cars and bikes.", (2.90, 12.29, 3.87), 0.12, 24.9, "parking", "block", 0.2, 5.0, (110, 110, 150), 28),
    CategorySpec("movable_object.barrier", "Temporary road barrier placed in the scene in order to redirect traffic. Commonly used at construction sites. This includes concrete barrier, metal barrier and water barrier. No fences.", (2.53, 0.50, 0.98), 0.10, 152.1, "roadside", "flat", 0.0, 0.0, (200, 200, 230), 70),
    CategorySpec("movable_object.trafficcone", "All types of traffic cone.", (0.41, 0.41, 1.07), 0.10, 97.9, "roadside", "cone", 0.0, 0.0, (0, 100, 255), 90),
    CategorySpec("movable_object.pushable_pullable", "Objects that a pedestrian may push or pull. For example dolleys, wheel barrows, garbage-bins, or shopping carts.", (0.60, 0.67, 1.05), 0.15, 24.6, "sidewalk", "block", 0.1, 0.8, (50, 140, 90), 22),
    CategorySpec("movable_object.debris", "Movable object that is left on the driveable surface that is too large to be driven over safely, e.g. tree branch, full trash bag etc.", (0.50, 0.80, 0.45), 0.30, 3.0, "road", "block", 0.0, 0.0, (60, 80, 100), 12),
    CategorySpec("static_object.bicycle_rack", "Area or device intended to park or secure the bicycles in a row. It includes all the bikes parked in it and any empty slots that are intended for parking bikes.", (1.60, 6.50, 1.20), 0.25, 21.3, "sidewalk", "flat", 0.0, 0.0, (100, 100, 60), 35),
)  # fmt: skip

CATEGORY_BY_NAME: dict[str, CategorySpec] = {c.name: c for c in CATEGORIES}

ATTRIBUTES: tuple[tuple[str, str], ...] = (
    ("vehicle.moving", "Vehicle is moving."),
    ("vehicle.stopped", "Vehicle, with a driver/rider in/on it, is currently stationary but has an intent to move."),
    ("vehicle.parked", "Vehicle is stationary (usually for longer duration) with no immediate intent to move."),
    ("cycle.with_rider", "There is a rider on the bicycle or motorcycle."),
    ("cycle.without_rider", "There is NO rider on the bicycle or motorcycle."),
    ("pedestrian.sitting_lying_down", "The human is sitting or lying down."),
    ("pedestrian.standing", "The human is standing."),
    ("pedestrian.moving", "The human is moving."),
)

VISIBILITY_LEVELS: tuple[tuple[str, str, str, float], ...] = (
    # token, level, description, upper bound of the visible fraction for this bin
    ("1", "v0-40", "visibility of whole object is between 0 and 40%", 0.4),
    ("2", "v40-60", "visibility of whole object is between 40 and 60%", 0.6),
    ("3", "v60-80", "visibility of whole object is between 60 and 80%", 0.8),
    ("4", "v80-100", "visibility of whole object is between 80 and 100%", 1.0),
)
