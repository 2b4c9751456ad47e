"""`pointglip track` and `pointglip evaluate3d --task tracking` end to end, the evaluation's building blocks against
plain loops, and bad tracking input (one line, exit 9, nothing written)."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
from evaluate3d_predictions import make_results, scene_samples
from tracking_predictions import make_tracks

from pointglip_data.cli.main import main
from pointglip_data.evaluate3d.tracking import _track_means, evaluate_tracking
from pointglip_data.io.schema import validate
from pointglip_data.synth import SynthConfig, generate


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth-tracking")
    generate(SynthConfig(scenes=2, samples_per_scene=6, objects_per_scene=30, sweeps=False, camera_images=False), root)
    splits = json.loads((root / "v1.0-synth" / "splits.json").read_text())
    tokens = scene_samples(root, "v1.0-synth", splits["synth_train"])
    doc = make_tracks(root, "v1.0-synth", tokens, 0)
    path = root / "tracks.json"
    path.write_text(json.dumps(doc))
    return root, path, doc, tokens


def _cli(*args: str) -> int:
    return main(["evaluate3d", *args])


def test_track_then_evaluate_from_the_cli(data, tmp_path, capsys) -> None:
    root, _, _, tokens = data
    dets = tmp_path / "boxes3d.json"
    dets.write_text(json.dumps(make_results(root, "v1.0-synth", tokens, "perturbed", 1)))
    tracks = tmp_path / "tracks.json"
    base = [str(root), "-V", "v1.0-synth"]
    assert main(["track", *base, "--detections", str(dets), "--out", str(tracks), "--split", "synth_train"]) == 0
    assert main(["track", *base, "--detections", str(dets), "--out", str(tracks), "--split", "synth_train"]) == 5
    validate(json.loads(tracks.read_text()), "nuscenes_tracking_results")
    out = tmp_path / "report"
    args = [*base, "--task", "tracking", "--results", str(tracks), "--split", "synth_train", "--out", str(out)]
    assert _cli(*args) == 0
    summary = json.loads((out / "metrics_summary.json").read_text())
    validate(summary, "tracking_metrics_summary")
    assert 0 < summary["amota"] <= 1 and summary["gt"] > 0
    assert (out / "report.md").read_text().count("|") > 50 and (out / "plots" / "amota.png").stat().st_size > 0
    details = json.loads((out / "metrics_details.json").read_text())
    assert all(len(v) == 40 for d in details.values() for v in d.values())
    capsys.readouterr()
    assert _cli(*base, "--task", "tracking", "--results", str(tracks), "--split", "synth_train", "--json") == 0
    again = json.loads(capsys.readouterr().out.replace("NaN", "null"))
    assert math.isclose(again["amota"], summary["amota"])


def test_perfect_tracks_score_one(data, tmp_path) -> None:
    root, _, _, tokens = data
    from tracking_predictions import META, gt_tracks

    results: dict[str, list] = {t: [] for t in tokens}
    for k, boxes in enumerate(gt_tracks(root, "v1.0-synth", tokens).values()):
        for token, a in boxes:
            xyz = [a["translation"][0] + 0.01, a["translation"][1], a["translation"][2]]
            results[token].append(
                {"sample_token": token, "translation": xyz, "size": a["size"], "rotation": a["rotation"],
                 "velocity": [0, 0], "tracking_id": f"t{k}", "tracking_name": a["tracking_name"],
                 "tracking_score": 0.5}
            )  # fmt: skip
    path = tmp_path / "perfect.json"
    path.write_text(json.dumps({"meta": META, "results": results}))
    ev = evaluate_tracking(root, "v1.0-synth", path, "synth_train")
    assert ev.overall("ids") == 0 and ev.overall("fp") == 0 and ev.overall("fn") == 0
    assert ev.overall("amota") == pytest.approx(1.0) and ev.overall("mota") == pytest.approx(1.0)


@pytest.mark.parametrize("seed", range(4))
def test_track_means_equal_numpy_mean_of_each_list(seed) -> None:
    rng = np.random.default_rng(seed)
    track = rng.integers(0, 30, 400)
    score = rng.random(400)
    got = _track_means(score, track)
    for t in np.unique(track):
        assert (got[track == t] == np.mean(list(score[track == t]))).all()


def _first(doc: dict) -> tuple[str, dict]:
    token = next(t for t, boxes in doc["results"].items() if len(boxes) >= 2)
    return token, doc["results"][token][0]


def _drop_id(d):
    _, b = _first(d)
    del b["tracking_id"]


def _as_detection(d):
    for boxes in d["results"].values():
        for b in boxes:
            b["detection_name"] = b.pop("tracking_name")
            b["detection_score"] = b.pop("tracking_score")
            b["attribute_name"] = ""
            del b["tracking_id"]


def _class(d):
    _, b = _first(d)
    b["tracking_name"] = "barrier"


def _two_classes(d):
    token, b = _first(d)
    other = next(
        x
        for t, boxes in d["results"].items()
        for x in boxes
        if t != token and x["tracking_name"] != b["tracking_name"] and x["tracking_id"] != b["tracking_id"]
    )
    other["tracking_id"] = b["tracking_id"]


def _twice(d):
    token, b = _first(d)
    d["results"][token][1]["tracking_id"] = b["tracking_id"]
    d["results"][token][1]["tracking_name"] = b["tracking_name"]


def _missing(d):
    del d["results"][next(iter(d["results"]))]


def _outside(d):
    d["results"]["0" * 32] = []


def _nan(d):
    _, b = _first(d)
    b["translation"][0] = float("nan")


def _quaternion(d):
    _, b = _first(d)
    b["rotation"] = [0.9, 0.0, 0.0, 0.1]


def _size(d):
    _, b = _first(d)
    b["size"][1] = 0.0


def _id_type(d):
    _, b = _first(d)
    b["tracking_id"] = 7


BAD = [
    (_drop_id, "missing field 'tracking_id'"),
    (_as_detection, "this is a detection results file"),
    (_class, "unknown name 'barrier'"),
    (_two_classes, "a track has one class"),
    (_twice, "appears twice in this sample"),
    (_missing, "of the split is missing"),
    (_outside, "not in the split"),
    (_nan, "NaN or infinity"),
    (_quaternion, "not a unit quaternion"),
    (_size, "sizes must be > 0"),
    (_id_type, "tracking_id: expected a string"),
]


@pytest.mark.parametrize(("mutate", "message"), BAD, ids=[f.__name__.strip("_") for f, _ in BAD])
def test_bad_tracks_exit_9_with_one_line(data, tmp_path, capsys, mutate, message) -> None:
    root, _, doc, _ = data
    bad = copy.deepcopy(doc)
    mutate(bad)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(bad))
    out = tmp_path / "report"
    args = ["-V", "v1.0-synth", "--task", "tracking", "--results", str(path), "--split", "synth_train"]
    assert _cli(str(root), *args, "--out", str(out)) == 9
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and "Traceback" not in err, err
    assert not out.exists()


def test_no_tracks_at_all_scores_the_worst(data, tmp_path) -> None:
    root, _, doc, _ = data
    empty = {"meta": doc["meta"], "results": {t: [] for t in doc["results"]}}
    path = tmp_path / "empty.json"
    path.write_text(json.dumps(empty))
    ev = evaluate_tracking(root, "v1.0-synth", path, "synth_train")
    assert ev.overall("amota") == 0.0 and ev.overall("amotp") == 2.0
    assert ev.overall("fn") == sum(v for v in ev.label_metrics["gt"].values() if v == v)
