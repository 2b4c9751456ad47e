"""evaluate3d without the devkit: matching against a loop reference, perfect predictions, splits, synth's splits.json."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from pointglip_data.errors import ResultsFormatError, UsageError
from pointglip_data.evaluate3d import evaluate3d, resolve_split
from pointglip_data.evaluate3d.matching import greedy_match, processing_order
from pointglip_data.nuscenes import open_dataset
from pointglip_data.nuscenes.splits import SPLITS
from pointglip_data.synth import SynthConfig, generate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evaluate3d_predictions import META, make_results, scene_samples


def reference_match(pred_sample, pred_xy, score, gt_sample, gt_xy, th):
    """The devkit's loop, verbatim in spirit: descending (score, position), nearest untaken GT, strict <."""
    order = [i for (_, i) in sorted((s, i) for i, s in enumerate(score))][::-1]
    taken, matched = set(), np.full(len(score), -1)
    for p in order:
        best, arg = np.inf, None
        for g in np.flatnonzero(gt_sample == pred_sample[p]):
            d = np.linalg.norm(pred_xy[p] - gt_xy[g])
            if g not in taken and d < best:
                best, arg = d, g
        if best < th:
            taken.add(arg)
            matched[p] = arg
    return matched


@pytest.mark.parametrize("seed", range(6))
def test_matching_equals_the_loop(seed) -> None:
    rng = np.random.default_rng(seed)
    n_s, n_g, n_p = 4, 30, 80
    gt_sample = np.sort(rng.integers(0, n_s, n_g))
    gt_xy = rng.uniform(0, 8, (n_g, 2)).round(1)  # coarse grid: equal distances happen
    pred_sample = rng.integers(0, n_s, n_p)
    pred_xy = np.where(rng.random((n_p, 1)) < 0.6, gt_xy[rng.integers(0, n_g, n_p)], rng.uniform(0, 8, (n_p, 2)))
    pred_xy = (pred_xy + rng.normal(0, 0.7, (n_p, 2))).round(1)
    score = rng.choice([0.2, 0.5, 0.9], n_p)  # many ties
    proc = processing_order(score)
    rank = np.empty(n_p, dtype=np.int64)
    rank[proc] = np.arange(n_p)
    ths = (0.5, 1.0, 2.0, 4.0)
    for th, (matched, dist) in zip(ths, greedy_match(pred_sample, pred_xy, rank, gt_sample, gt_xy, ths)):
        np.testing.assert_array_equal(matched, reference_match(pred_sample, pred_xy, score, gt_sample, gt_xy, th))
        assert np.isnan(dist[matched < 0]).all() and (dist[matched >= 0] < th).all()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth-e3d")
    generate(SynthConfig(scenes=2, samples_per_scene=3, objects_per_scene=50, sweeps=False, camera_images=False), root)
    return root


def test_synth_writes_custom_splits_the_devkit_does_not_predefine(tiny) -> None:
    splits = json.loads((tiny / "v1.0-synth" / "splits.json").read_text())
    side = json.loads((tiny / "synthetic" / "splits.json").read_text())
    assert splits == {"synth_train": side["train"], "synth_val": side["val"]}
    assert not set(splits) & set(SPLITS)
    reader = open_dataset(tiny, "v1.0-synth")
    split = resolve_split(reader, "synth_val")
    assert not split.predefined
    assert list(split.sample_tokens) == scene_samples(tiny, "v1.0-synth", side["val"])


def test_split_names_that_cannot_work(tiny, tmp_path) -> None:
    reader = open_dataset(tiny, "v1.0-synth")
    with pytest.raises(UsageError, match="neither an official split nor in .*splits.json"):
        resolve_split(reader, "holdout")
    with pytest.raises(UsageError, match="needs a \\*trainval version"):
        resolve_split(reader, "val")


def test_perfect_predictions_score_one(tiny, tmp_path) -> None:
    tokens = scene_samples(
        tiny, "v1.0-synth", json.loads((tiny / "v1.0-synth" / "splits.json").read_text())["synth_train"]
    )
    reader = open_dataset(tiny, "v1.0-synth")
    from pointglip_data.evaluate3d import load_ground_truth

    gt = load_ground_truth(reader, resolve_split(reader, "synth_train"))
    from pointglip_data.evaluate3d.config import ATTRIBUTE_NAMES, DETECTION_NAMES

    results = {t: [] for t in tokens}
    for i in range(len(gt)):
        vel = gt.velocity[i]
        results[gt.sample_tokens[gt.box_sample[i]]].append(
            {
                "sample_token": gt.sample_tokens[gt.box_sample[i]],
                "translation": gt.translation[i].tolist(),
                "size": gt.size[i].tolist(),
                "rotation": (gt.rotation[i] / np.linalg.norm(gt.rotation[i])).tolist(),
                "velocity": [0.0, 0.0] if np.isnan(vel).any() else vel.tolist(),
                "detection_name": DETECTION_NAMES[gt.label[i]],
                "detection_score": 1.0,
                "attribute_name": ATTRIBUTE_NAMES[gt.attribute[i]] if gt.attribute[i] >= 0 else "",
            }
        )
    path = tmp_path / "perfect.json"
    path.write_text(json.dumps({"meta": META, "results": results}))
    ev = evaluate3d(tiny, "v1.0-synth", path, "synth_train")
    present = [n for n, k in ev.gt_per_class.items() if k > 0]
    assert present
    for name in present:
        assert ev.metrics.mean_dist_aps[name] == pytest.approx(1.0)
        tp = ev.metrics.label_tp_errors[name]
        assert tp["trans_err"] == pytest.approx(0.0, abs=1e-9) and tp["scale_err"] == pytest.approx(0.0, abs=1e-9)
    # the summary is the devkit's: keys in its order, NaN for cone / barrier attributes
    assert list(ev.summary()) == [
        "label_aps", "mean_dist_aps", "mean_ap", "label_tp_errors", "tp_errors", "tp_scores", "nd_score",
        "eval_time", "cfg", "meta",
    ]  # fmt: skip
    assert np.isnan(ev.metrics.label_tp_errors["barrier"]["attr_err"])
    from pointglip_data.io.schema import validate

    validate(json.loads(json.dumps(ev.summary())), "metrics_summary")


def test_results_must_cover_the_split(tiny, tmp_path) -> None:
    splits = json.loads((tiny / "v1.0-synth" / "splits.json").read_text())
    res = make_results(tiny, "v1.0-synth", scene_samples(tiny, "v1.0-synth", splits["synth_train"]), "random", 0)
    path = tmp_path / "r.json"
    path.write_text(json.dumps(res))
    with pytest.raises(ResultsFormatError, match="not in the split"):
        evaluate3d(tiny, "v1.0-synth", path, "synth_val")
    first = next(iter(res["results"]))
    del res["results"][first]
    path.write_text(json.dumps(res))
    with pytest.raises(ResultsFormatError, match=f"sample '{first}' of the split is missing"):
        evaluate3d(tiny, "v1.0-synth", path, "synth_train")
