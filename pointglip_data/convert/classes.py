"""Class sets: nuScenes categories mapped to the classes written to COCO (ids 1..N, prompt-ready names)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pointglip_data.errors import UsageError
from pointglip_data.io.jsonio import read_json
from pointglip_data.nuscenes.detection import CATEGORY_TO_DETECTION, DETECTION_NAMES

# The 23 object categories of nuScenes v1.0 and how to say them in a text prompt.
RAW_PROMPT_NAMES: dict[str, str] = {
    "human.pedestrian.adult": "pedestrian",
    "human.pedestrian.child": "child",
    "human.pedestrian.wheelchair": "wheelchair",
    "human.pedestrian.stroller": "stroller",
    "human.pedestrian.personal_mobility": "personal mobility vehicle",
    "human.pedestrian.police_officer": "police officer",
    "human.pedestrian.construction_worker": "construction worker",
    "animal": "animal",
    "vehicle.car": "car",
    "vehicle.motorcycle": "motorcycle",
    "vehicle.bicycle": "bicycle",
    "vehicle.bus.bendy": "bendy bus",
    "vehicle.bus.rigid": "bus",
    "vehicle.truck": "truck",
    "vehicle.construction": "construction vehicle",
    "vehicle.emergency.ambulance": "ambulance",
    "vehicle.emergency.police": "police car",
    "vehicle.trailer": "trailer",
    "movable_object.barrier": "barrier",
    "movable_object.trafficcone": "traffic cone",
    "movable_object.pushable_pullable": "pushable object",
    "movable_object.debris": "debris",
    "static_object.bicycle_rack": "bicycle rack",
}

# nuscenes-devkit's category_to_detection_name: the 10 detection classes, in the order mmdetection3d uses.
DETECTION_CLASSES: tuple[str, ...] = DETECTION_NAMES
DETECTION_MAPPING: dict[str, str] = CATEGORY_TO_DETECTION


@dataclass(frozen=True)
class ClassMap:
    """Output classes: `names[i]` (prompt text) and `keys[i]` (the raw or detection name) have COCO id i + 1."""

    names: tuple[str, ...]
    keys: tuple[str, ...]
    index_of_category: dict[str, int]  # nuScenes category name -> 0-based class index; absent = not converted

    def class_index(self, category_name: str) -> int:
        """0-based class of a nuScenes category, -1 when the class set leaves it out."""
        return self.index_of_category.get(category_name, -1)

    def coco_categories(self) -> list[dict]:
        return [
            {"id": i + 1, "name": name, "supercategory": key.split(".")[0], "nuscenes_name": key}
            for i, (name, key) in enumerate(zip(self.names, self.keys))
        ]


def class_map(spec: str, dataset_categories: list[str]) -> ClassMap:
    """Build the class set named by `spec`: "raw", "detection", or a path to a JSON object that maps nuScenes
    category names to class names (null drops a category). Class ids follow first appearance in that object."""
    if spec == "raw":
        names = tuple(RAW_PROMPT_NAMES.values())
        keys = tuple(RAW_PROMPT_NAMES)
        return ClassMap(names, keys, {k: i for i, k in enumerate(keys)})
    if spec == "detection":
        index = {c: DETECTION_CLASSES.index(d) for c, d in DETECTION_MAPPING.items()}
        return ClassMap(tuple(c.replace("_", " ") for c in DETECTION_CLASSES), DETECTION_CLASSES, index)
    path = Path(spec)
    mapping = read_json(path, error=UsageError, what="class mapping file")
    if not isinstance(mapping, dict) or not all(isinstance(k, str) for k in mapping):
        raise UsageError(f"{path}: a class mapping must be a JSON object of nuScenes category -> class name")
    known = set(dataset_categories) | set(RAW_PROMPT_NAMES)
    unknown = [k for k in mapping if k not in known]
    if unknown:
        raise UsageError(f"{path}: maps unknown nuScenes category '{unknown[0]}' (not in the dataset's category table)")
    names: list[str] = []
    index: dict[str, int] = {}
    for category, target in mapping.items():
        if target is None:
            continue
        if not isinstance(target, str) or not target.strip():
            raise UsageError(f"{path}: category '{category}' maps to {target!r}; expected a class name or null")
        if target not in names:
            names.append(target)
        index[category] = names.index(target)
    if not names:
        raise UsageError(f"{path}: the class mapping keeps no category")
    return ClassMap(tuple(names), tuple(names), index)
