"""The tracker: greedy association equals the sequential loop, perfect detections give one track per object, the
CLI writes a schema-valid tracks file that evaluate3d's tracking reader accepts."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from pointglip_data.errors import UsageError
from pointglip_data.evaluate3d.results import load_results
from pointglip_data.io.schema import validate
from pointglip_data.synth import SynthConfig, generate
from pointglip_data.track import DEFAULT_TRACK_SETTINGS, greedy_pairs, track_dataset, track_scene_arrays
from pointglip_data.track.settings import TrackSettings

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "evaluate3d"))
from evaluate3d_predictions import META, scene_samples


def _loop_greedy(det, trk, dist):
    order = sorted(range(len(dist)), key=lambda k: (dist[k], k))
    used_d, used_t, out = set(), set(), []
    for k in order:
        if det[k] not in used_d and trk[k] not in used_t:
            used_d.add(det[k])
            used_t.add(trk[k])
            out.append((det[k], trk[k]))
    return sorted(out)


@pytest.mark.parametrize("seed", range(20))
def test_greedy_pairs_equals_the_sequential_loop(seed) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(0, 60))
    det = rng.integers(0, 15, n)
    trk = rng.integers(0, 15, n)
    dist = np.round(rng.random(n) * 4, 1)  # ties on purpose
    d, t = greedy_pairs(det, trk, dist)
    assert sorted(zip(d.tolist(), t.tolist())) == _loop_greedy(det.tolist(), trk.tolist(), dist.tolist())


def test_moving_objects_keep_their_track_through_a_missed_frame() -> None:
    # two cars driving side by side at 10 m/s, 2.5 m apart, one missed at frame 2; one pedestrian standing
    times = np.arange(6) * 0.5
    rows = []
    for f, t in enumerate(times):
        rows.append((f, 10 * t, 0.0, 10.0, 0.0, 0))
        if f != 2:
            rows.append((f, 10 * t, 2.5, 10.0, 0.0, 0))
        rows.append((f, 5.0, 20.0, 0.0, 0.0, 5))
    a = np.array(rows)
    centre = np.c_[a[:, 1:3], np.zeros(len(a))]
    st = track_scene_arrays(
        a[:, 0].astype(int), times, centre, a[:, 3:5], a[:, 5].astype(int), np.ones(len(a)), DEFAULT_TRACK_SETTINGS
    )
    assert st.num_tracks == 3
    by_lane = {}
    for (_f, _x, y, *_), tr in zip(rows, st.track):
        by_lane.setdefault(y, set()).add(int(tr))
    assert all(len(v) == 1 for v in by_lane.values()) and len(set().union(*by_lane.values())) == 3


def test_settings_that_cannot_work() -> None:
    with pytest.raises(UsageError):
        TrackSettings(max_age=-1)
    with pytest.raises(UsageError):
        TrackSettings(gate={"car": 1.0})


@pytest.fixture(scope="module")
def synth(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth-track")
    generate(SynthConfig(scenes=2, samples_per_scene=6, objects_per_scene=30, sweeps=False, camera_images=False), root)
    return root


def gt_detections(root: Path, tokens: list[str]) -> dict:
    """The ground truth of `tokens` as a detection results file (plain json, not our reader)."""
    from evaluate3d_predictions import _table

    from pointglip_data.evaluate3d.config import CATEGORY_TO_DETECTION

    cats = {c["token"]: c["name"] for c in _table(root, "v1.0-synth", "category")}
    inst = {i["token"]: cats[i["category_token"]] for i in _table(root, "v1.0-synth", "instance")}
    results: dict[str, list] = {t: [] for t in tokens}
    for a in _table(root, "v1.0-synth", "sample_annotation"):
        name = CATEGORY_TO_DETECTION.get(inst[a["instance_token"]])
        if a["sample_token"] in results and name:
            results[a["sample_token"]].append(
                {
                    "sample_token": a["sample_token"],
                    "translation": a["translation"],
                    "size": a["size"],
                    "rotation": a["rotation"],
                    "velocity": [0.0, 0.0],
                    "detection_name": name,
                    "detection_score": 0.9,
                    "attribute_name": "",
                    "instance": a["instance_token"],
                }
            )
    return {"meta": META, "results": results}


def test_ground_truth_detections_give_one_track_per_instance(synth, tmp_path) -> None:
    splits = json.loads((synth / "v1.0-synth" / "splits.json").read_text())
    tokens = scene_samples(synth, "v1.0-synth", splits["synth_train"])
    dets = gt_detections(synth, tokens)
    (tmp_path / "dets.json").write_text(json.dumps(dets))
    run = track_dataset(synth, "v1.0-synth", tmp_path / "dets.json", tmp_path / "tracks.json", split="synth_train")
    doc = json.loads((tmp_path / "tracks.json").read_text())
    validate(doc, "nuscenes_tracking_results")
    res = load_results(tmp_path / "tracks.json", sample_tokens=tokens, tracking=True)
    assert len(res) == run.boxes == run.detections > 0
    # every instance maps to one track and every track to one instance (purity), for most objects
    pairs = set()
    for tok, boxes in doc["results"].items():
        for b, d in zip(boxes, [x for x in dets["results"][tok] if x["detection_name"] in TRACKING]):
            pairs.add((d["instance"], b["tracking_id"]))
    instances = {p[0] for p in pairs}
    tracks = {p[1] for p in pairs}
    assert len(tracks) <= 1.1 * len(instances) and len(pairs) <= 1.1 * len(instances)


TRACKING = {"bicycle", "bus", "car", "motorcycle", "pedestrian", "trailer", "truck"}


@pytest.mark.parametrize("seed", range(5))
def test_candidate_pairs_equal_the_full_matrix(seed) -> None:
    from pointglip_data.track.tracker import candidate_pairs

    rng = np.random.default_rng(seed)
    d_xy, t_xy = rng.uniform(-20, 20, (50, 2)) + 1000, rng.uniform(-20, 20, (70, 2)) + 1000
    d_lab, t_lab = rng.integers(0, 3, 50), rng.integers(0, 3, 70)
    gate = np.array([1.0, 4.0, 13.0])
    d, t, dist = candidate_pairs(d_xy, d_lab, t_xy, t_lab, gate)
    full = np.hypot(*(d_xy[:, None] - t_xy[None]).transpose(2, 0, 1))
    ok = (d_lab[:, None] == t_lab[None]) & (full < gate[d_lab][:, None])
    assert sorted(zip(d.tolist(), t.tolist())) == sorted(zip(*map(list, np.nonzero(ok))))
    assert np.allclose(dist, full[d, t])


def test_refine_gives_a_straight_track_its_velocity_heading_and_mean_score() -> None:
    from pointglip_data.track.refine import refine_arrays

    t = np.arange(5) * 0.5
    centre = np.c_[3.0 * t, 4.0 * t, np.zeros(5)]  # 5 m/s along (0.6, 0.8)
    track = np.r_[np.zeros(5, dtype=np.int64), -1]
    centre = np.r_[centre, [[0.0, 0.0, 0.0]]]
    times = np.r_[t, 0.0]
    rot = np.tile([1.0, 0.0, 0.0, 0.0], (6, 1))
    score = np.r_[0.2, 0.4, 0.6, 0.8, 1.0, 0.33]
    vel, sc, r = refine_arrays(track, times, centre, np.zeros((6, 2)), score, rot)
    assert np.allclose(vel[:5], [3.0, 4.0]) and (vel[5] == 0).all()
    assert np.allclose(sc[:5], 0.6) and sc[5] == 0.33
    yaw = 2 * np.arctan2(r[:5, 3], r[:5, 0])
    assert np.allclose(yaw, np.arctan2(4, 3)) and (r[5] == [1, 0, 0, 0]).all()


def test_write_detections_is_a_valid_detection_file(synth, tmp_path) -> None:
    splits = json.loads((synth / "v1.0-synth" / "splits.json").read_text())
    tokens = scene_samples(synth, "v1.0-synth", splits["synth_train"])
    (tmp_path / "dets.json").write_text(json.dumps(gt_detections(synth, tokens)))
    run = track_dataset(
        synth, "v1.0-synth", tmp_path / "dets.json", tmp_path / "t.json", split="synth_train",
        write_detections=tmp_path / "refined.json",
    )  # fmt: skip
    refined = load_results(tmp_path / "refined.json", sample_tokens=tokens)
    assert run.refined and len(refined) == len(load_results(tmp_path / "dets.json"))
    assert np.abs(refined.velocity).max() > 0  # the input's velocities were all zero


def test_max_age_and_min_hits() -> None:
    # one parked car seen at frames 0, 1, then missed for k frames, seen again at the end
    def run(gap: int, **kw):
        frames = [0, 1, 2 + gap]
        times = np.arange(3 + gap) * 0.5
        centre = np.array([[5.0, 5.0, 0.0]] * 3)
        return track_scene_arrays(
            np.array(frames), times, centre, np.zeros((3, 2)), np.zeros(3, dtype=int), np.ones(3),
            TrackSettings(**kw),
        ).track  # fmt: skip

    assert len(set(run(3).tolist())) == 1  # 3 missed keyframes: max_age 3 bridges them
    assert len(set(run(4).tolist())) == 2  # 4: the track died, a new one starts
    assert run(0, min_hits=2).tolist() == [-1, 0, 0]  # the first box waits for its second hit
    assert len(set(run(2, max_age=1).tolist())) == 2
