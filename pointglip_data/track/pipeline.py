"""`track_dataset`: a detection results file in, the official nuScenes tracking results file (tracks.json) out.

The detections are read and validated by evaluate3d's results reader (against the split's samples with `split`),
scenes and keyframe times come from the dataroot's tables, and each scene is tracked on its own
(`track_scene_arrays`). The output keeps the input's `meta` and lists every input sample (an empty list where no
box was written), as the devkit's TrackingEval requires; each box is its detection's box with `tracking_id`
("<scene name>-<n>", unique in the file), `tracking_name` (its class) and `tracking_score` (its score).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pointglip_data.errors import OutputError
from pointglip_data.evaluate3d.config import ATTRIBUTE_NAMES, DETECTION_NAMES, TRACKING_NAMES
from pointglip_data.evaluate3d.results import DetectionResults, load_results, validate_results
from pointglip_data.evaluate3d.splits import resolve_split
from pointglip_data.io.atomic import remove_stale_temporaries_of
from pointglip_data.io.jsonio import write_json
from pointglip_data.io.outputs import check_output_file
from pointglip_data.nuscenes.reader import NuScenesReader, open_dataset
from pointglip_data.track.refine import DEFAULT_REFINE, RefineSettings, refine_arrays
from pointglip_data.track.settings import DEFAULT_TRACK_SETTINGS, TrackSettings
from pointglip_data.track.tracker import track_scene_arrays


@dataclass(frozen=True)
class TrackRun:
    """What `track_dataset` did."""

    output: str
    samples: int
    scenes: int
    detections: int  # input boxes of the 7 tracking classes
    boxes: int  # boxes written (with a track)
    tracks: int
    track_seconds: float  # CPU-bound tracker time (association etc.), without reading and writing files
    refined: str | None = None  # the track-refined detection results file, when asked for


@dataclass(frozen=True, eq=False)
class SceneFrames:
    """The samples of a results file grouped into scenes and ordered in time."""

    scene_of_sample: np.ndarray  # (S,) int64 scene index of each results sample
    frame_of_sample: np.ndarray  # (S,) int64 keyframe index within its scene (time order)
    time_of_sample: np.ndarray  # (S,) float64 seconds
    scene_names: tuple[str, ...]


def scene_frames(reader: NuScenesReader, sample_tokens: tuple[str, ...]) -> SceneFrames:
    """Scene and time order of `sample_tokens` (all in the dataroot: the results reader checked the split)."""
    sample, scene = reader.tables["sample"], reader.tables["scene"]
    rows = sample.rows(np.array([t.encode() for t in sample_tokens], dtype=sample["token"].dtype))
    if (rows < 0).any():
        bad = sample_tokens[int(np.argmax(rows < 0))]
        raise OutputError(f"sample {bad!r} of the detections is not in {sample.path}")  # pragma: no cover
    scene_rows = scene.rows(sample["scene_token"][rows])
    uniq, scene_idx = np.unique(scene_rows, return_inverse=True)
    ts = sample["timestamp"][rows].astype(np.int64)
    order = np.lexsort((ts, scene_idx))
    frame = np.empty(len(rows), dtype=np.int64)
    first = np.searchsorted(scene_idx[order], scene_idx[order])
    frame[order] = np.arange(len(order)) - first
    names = tuple(scene.text("name", int(r)) for r in uniq)
    return SceneFrames(scene_idx.astype(np.int64), frame, ts * 1e-6, names)


def track_results(
    res: DetectionResults, frames: SceneFrames, settings: TrackSettings = DEFAULT_TRACK_SETTINGS
) -> tuple[np.ndarray, float]:
    """(N,) global track number of every box of `res` (-1: not written) and the seconds the tracker took."""
    tracked = np.isin(res.label, [DETECTION_NAMES.index(n) for n in TRACKING_NAMES])
    box_scene = frames.scene_of_sample[res.box_sample]
    out = np.full(len(res), -1, dtype=np.int64)
    order = np.argsort(box_scene, kind="stable")
    bounds = np.searchsorted(box_scene[order], np.arange(len(frames.scene_names) + 1))
    spent, base = 0.0, 0
    for s in range(len(frames.scene_names)):
        idx = order[bounds[s] : bounds[s + 1]]
        idx = idx[tracked[idx]]
        in_scene = np.flatnonzero(frames.scene_of_sample == s)
        times = np.empty(len(in_scene))
        times[frames.frame_of_sample[in_scene]] = frames.time_of_sample[in_scene]
        start = time.process_time()
        st = track_scene_arrays(
            frames.frame_of_sample[res.box_sample[idx]],
            times,
            res.translation[idx],
            res.velocity[idx],
            res.label[idx],
            res.score[idx],
            settings,
        )
        spent += time.process_time() - start
        out[idx] = np.where(st.track >= 0, st.track + base, -1)
        base += st.num_tracks
    return out, spent


def tracks_document(
    res: DetectionResults, track: np.ndarray, frames: SceneFrames, settings: TrackSettings = DEFAULT_TRACK_SETTINGS
) -> dict[str, Any]:
    """The tracking results file: meta, per sample its boxes that have a track, and (top-level extension
    `pointglip`, which the devkit ignores) the tracker's settings."""
    keep = np.flatnonzero(track >= 0)
    box_scene = frames.scene_of_sample[res.box_sample[keep]]
    # ids: "<scene name>-<n>", n counting the scene's tracks from 0 in order of first appearance
    t = track[keep]
    first_of_scene = np.full(len(frames.scene_names), np.iinfo(np.int64).max)
    np.minimum.at(first_of_scene, box_scene, t)
    results: dict[str, list[dict[str, Any]]] = {tok: [] for tok in res.sample_tokens}
    tr, sz, rot, vel = (res.translation.tolist(), res.size.tolist(), res.rotation.tolist(), res.velocity.tolist())
    score = res.score.tolist()
    for k, i in enumerate(keep.tolist()):
        s = int(box_scene[k])
        token = res.sample_tokens[res.box_sample[i]]
        results[token].append(
            {
                "sample_token": token,
                "translation": tr[i],
                "size": sz[i],
                "rotation": rot[i],
                "velocity": vel[i],
                "tracking_id": f"{frames.scene_names[s]}-{int(t[k] - first_of_scene[s])}",
                "tracking_name": DETECTION_NAMES[res.label[i]],
                "tracking_score": score[i],
            }
        )
    return {"meta": dict(res.meta), "results": results, "pointglip": {"track_settings": settings.to_dict()}}


def refined_document(
    res: DetectionResults, track: np.ndarray, frames: SceneFrames, settings: RefineSettings = DEFAULT_REFINE
) -> dict[str, Any]:
    """The detection results file with each tracked box's velocity, score and heading refined along its track
    (`refine_arrays`); untracked boxes as they were. Extensions of the input (open-vocabulary boxes, per-box
    `pointglip` objects) are not carried over."""
    box_time = frames.time_of_sample[res.box_sample]
    vel, score, rot = refine_arrays(track, box_time, res.translation, res.velocity, res.score, res.rotation, settings)
    attrs = ("", *ATTRIBUTE_NAMES)
    results: dict[str, list[dict[str, Any]]] = {tok: [] for tok in res.sample_tokens}
    tr, sz = res.translation.tolist(), res.size.tolist()
    vel_l, rot_l, score_l = vel.tolist(), rot.tolist(), score.tolist()
    for i in range(len(res)):
        token = res.sample_tokens[res.box_sample[i]]
        results[token].append(
            {
                "sample_token": token,
                "translation": tr[i],
                "size": sz[i],
                "rotation": rot_l[i],
                "velocity": vel_l[i],
                "detection_name": DETECTION_NAMES[res.label[i]],
                "detection_score": score_l[i],
                "attribute_name": attrs[res.attribute[i] + 1],
            }
        )
    return {"meta": dict(res.meta), "results": results}


def check_output(out: Path, overwrite: bool, what: str = "tracks file", example: str = "tracks.json") -> None:
    """The output file must be new (or overwrite) and its folder writable; checked before any work."""
    check_output_file(out, overwrite, what=what, example=example)


def track_dataset(
    dataroot: str | os.PathLike[str],
    version: str,
    detections: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    split: str | None = None,
    settings: TrackSettings = DEFAULT_TRACK_SETTINGS,
    overwrite: bool = False,
    write_detections: str | os.PathLike[str] | None = None,
    refine: RefineSettings = DEFAULT_REFINE,
) -> TrackRun:
    """Track the detections of a results file (every sample of `split`, or the file's samples) into `out`; with
    `write_detections`, also write the track-refined detection results file there."""
    out = Path(out)
    check_output(out, overwrite)
    if write_detections is not None:
        check_output(Path(write_detections), overwrite, "refined detections file", "refined.json")
    reader = open_dataset(dataroot, version)
    tokens = resolve_split(reader, split).sample_tokens if split is not None else None
    res = load_results(Path(detections), sample_tokens=tokens)
    frames = scene_frames(reader, res.sample_tokens)
    track, spent = track_results(res, frames, settings)
    doc = tracks_document(res, track, frames, settings)
    validate_results(doc, str(out), sample_tokens=tokens, tracking=True)
    if write_detections is not None:
        refined = refined_document(res, track, frames, refine)
        validate_results(refined, str(write_detections), sample_tokens=tokens)
        remove_stale_temporaries_of(write_detections)  # a killed run's half-written file
        write_json(write_detections, refined, indent=False)
    remove_stale_temporaries_of(out)
    write_json(out, doc, indent=False)
    return TrackRun(
        output=str(out),
        samples=len(res.sample_tokens),
        scenes=len(frames.scene_names),
        detections=int(np.isin(res.label, [DETECTION_NAMES.index(n) for n in TRACKING_NAMES]).sum()),
        boxes=int((track >= 0).sum()),
        tracks=len(np.unique(track[track >= 0])),
        track_seconds=spent,
        refined=str(write_detections) if write_detections is not None else None,
    )
