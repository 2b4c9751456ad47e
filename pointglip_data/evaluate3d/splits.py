"""Which samples a split holds: the official split names, or the devkit's custom splits (`DATAROOT/VERSION/splits.json`).

The devkit evaluates a predefined split name against its scene lists (and only on a matching version: `val` needs a
`*trainval` version, `mini_val` a `*mini` one); any other name is looked up in `splits.json`, a JSON object
{split name: [scene names]}, which is how custom data (the synthetic dataset, say) is evaluated.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pointglip_data.errors import DatasetFormatError, UsageError
from pointglip_data.io.jsonio import read_json
from pointglip_data.nuscenes.reader import NuScenesReader
from pointglip_data.nuscenes.splits import SPLITS, scenes_of_split

CUSTOM_SPLITS_FILE = "splits.json"
_VERSION_OF_SPLIT = {
    "train": "trainval",
    "val": "trainval",
    "train_detect": "trainval",
    "train_track": "trainval",
    "mini_train": "mini",
    "mini_val": "mini",
    "test": "test",
}


@dataclass(frozen=True)
class EvalSplit:
    """A resolved split: its name, whether it is predefined, and its samples in the sample table's order."""

    name: str
    predefined: bool
    sample_rows: np.ndarray  # (S,) int64 rows of the sample table, ascending (the devkit's `nusc.sample` order)
    sample_tokens: tuple[str, ...]


def custom_splits_path(dataroot: str | Path, version: str) -> Path:
    return Path(dataroot) / version / CUSTOM_SPLITS_FILE


def default_split(dataroot: str | Path, version: str) -> str:
    """The split evaluated when none is named: val for *trainval, mini_val for *mini; otherwise the custom splits
    file's split ending in "val" (synth_val, av2_val), else its only split (kitti_training), else synth_val."""
    if version.endswith("trainval"):
        return "val"
    if version.endswith("mini"):
        return "mini_val"
    path = custom_splits_path(dataroot, version)
    try:
        names = list(read_json(path, error=DatasetFormatError)) if path.is_file() else []
    except (DatasetFormatError, TypeError):
        names = []  # resolve_split names the problem with the file
    val = [n for n in names if isinstance(n, str) and n.endswith("val")]
    if len(val) == 1:
        return val[0]
    if len(names) == 1 and isinstance(names[0], str):
        return names[0]
    return "synth_val"


def resolve_split(reader: NuScenesReader, name: str) -> EvalSplit:
    """The samples of split `name` in `reader`'s dataroot, as the devkit's DetectionEval selects them."""
    if name in SPLITS:
        need = _VERSION_OF_SPLIT[name]
        if not reader.version.endswith(need):
            raise UsageError(
                f"--split {name}: this official split needs a *{need} version, not {reader.version} "
                f"(the devkit's rule); name a split of {custom_splits_path(reader.dataroot, reader.version)} instead"
            )
        scenes = set(scenes_of_split(name))
        predefined = True
    else:
        path = custom_splits_path(reader.dataroot, reader.version)
        if not path.is_file():
            raise UsageError(f"--split {name}: not an official split ({', '.join(SPLITS)}) and {path} does not exist")
        splits = read_json(path, error=DatasetFormatError, what="custom splits file")
        if not isinstance(splits, dict):
            raise DatasetFormatError(f"{path}: expected an object {{split name: [scene names]}}")
        if name not in splits:
            known = ", ".join(map(repr, splits)) or "none"
            raise UsageError(f"--split {name}: neither an official split nor in {path} (splits there: {known})")
        scenes_list = splits[name]
        if not isinstance(scenes_list, list) or not all(isinstance(s, str) for s in scenes_list):
            raise DatasetFormatError(f"{path}: split '{name}' must be a list of scene names")
        scenes = set(scenes_list)
        predefined = False
    sample, scene = reader.tables["sample"], reader.tables["scene"]
    scene_rows = scene.rows(sample["scene_token"])
    scene_in = np.array([scene.text("name", i) in scenes for i in range(len(scene))], dtype=bool)
    keep = np.flatnonzero((scene_rows >= 0) & scene_in[np.maximum(scene_rows, 0)])
    if len(keep) == 0:
        raise UsageError(f"--split {name}: no sample of {reader.dataroot / reader.version} is in this split")
    tokens = tuple(t.decode() for t in sample["token"][keep])
    return EvalSplit(name, predefined, keep.astype(np.int64), tokens)
