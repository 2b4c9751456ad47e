"""3D multi-object tracking by detection: a greedy closest-distance tracker (CenterPoint-style) over keyframes.

`track_dataset(dataroot, version, detections, out, split=...)` reads a nuScenes detection results file (3D boxes),
tracks each scene's keyframes in time order in the global frame and writes the official nuScenes tracking results
file (`tracks.json`), and with `write_detections` the track-refined detections (`refine_arrays`, `RefineSettings`).
`track_scene_arrays` is the tracker itself on arrays; `TrackSettings` its settings.
"""

from pointglip_data.track.pipeline import TrackRun, track_dataset
from pointglip_data.track.refine import DEFAULT_REFINE, RefineSettings, refine_arrays
from pointglip_data.track.settings import DEFAULT_TRACK_SETTINGS, TrackSettings
from pointglip_data.track.tracker import SceneTracks, greedy_pairs, track_scene_arrays

__all__ = [
    "DEFAULT_REFINE",
    "RefineSettings",
    "refine_arrays",
    "DEFAULT_TRACK_SETTINGS",
    "SceneTracks",
    "TrackRun",
    "TrackSettings",
    "greedy_pairs",
    "track_dataset",
    "track_scene_arrays",
]
