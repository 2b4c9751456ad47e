"""Which cameras a dataroot has: the camera set convert, preview and lift work on.

nuScenes data (all six nuScenes cameras present) keeps `CAMERAS`, in its order; any other rig (an Argoverse 2 or
KITTI import) uses its sensors of modality camera in the sensor table's order. `--cameras` picks a subset.
"""

from __future__ import annotations

from collections.abc import Sequence

from pointglip_data.errors import UsageError
from pointglip_data.nuscenes.records import CAMERAS


def rig_cameras(channels: Sequence[str], modalities: Sequence[str]) -> tuple[str, ...]:
    """The camera channels of a sensor table (`channels[i]` of modality `modalities[i]`): the six nuScenes cameras
    in their order when all are there, else every camera channel in table order."""
    cams = [ch for ch, m in zip(channels, modalities) if m == "camera"]
    if set(CAMERAS) <= set(cams):
        return CAMERAS
    return tuple(dict.fromkeys(cams))


def choose_cameras(available: tuple[str, ...], wanted: Sequence[str] | None) -> tuple[str, ...]:
    """`wanted` (in the given order) checked against the dataroot's cameras; all of them when `wanted` is None."""
    if wanted is None:
        return available
    if not wanted:
        raise UsageError("--cameras names no camera")
    unknown = [c for c in wanted if c not in available]
    if unknown:
        raise UsageError(f"--cameras: '{unknown[0]}' is not a camera of this dataroot ({', '.join(available)})")
    return tuple(dict.fromkeys(wanted))
