"""`evaluate --bootstrap N --seed S`: a replicate equals pycocotools on the resampled image set (the drawn images
repeated), intervals are deterministic per seed and hold the point estimate, and the bounds are validated."""

from __future__ import annotations

import json

import numpy as np
import pytest
from evaluate_reference import pycocotools_eval
from helpers import assert_one_line_error

from pointglip_data.evaluate import evaluate
from pointglip_data.evaluate.bootstrap import BootstrapSettings, draw_weights
from pointglip_data.evaluate.synthetic import SyntheticSpec, make_case
from pointglip_data.io.schema import validate


def _resampled(gt, results, weights):
    """The COCO set with image i repeated weights[i] times (new ids), its ground truth and detections with it."""
    images, anns, dets = [], [], []
    by_id = {img["id"]: i for i, img in enumerate(sorted(gt["images"], key=lambda m: m["id"]))}
    for img in gt["images"]:
        for copy in range(int(weights[by_id[img["id"]]])):
            new_id = img["id"] * 1000 + copy
            images.append(dict(img, id=new_id))
            anns += [dict(a, image_id=new_id) for a in gt["annotations"] if a["image_id"] == img["id"]]
            dets += [dict(d, image_id=new_id) for d in results if d["image_id"] == img["id"]]
    for i, a in enumerate(anns):
        a["id"] = i + 1
    return dict(gt, images=images, annotations=anns), dets


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_replicate_is_pycocotools_on_the_resampled_images(seed):
    # Scores without ties: a repeated image's copies then sit side by side in the score order, as weights put them.
    gt, results = make_case(
        SyntheticSpec(num_images=12, num_categories=3, gt_per_image=5, dets_per_image=30, score_decimals=12, crowd=0.1),
        np.random.default_rng(seed),
    )
    report = evaluate(gt, results, bootstrap=3, seed=seed)
    _, weights = next(draw_weights(BootstrapSettings(3, seed=seed), len(gt["images"])))
    values = report.bootstrap.values
    for j in range(3):
        gt_j, dets_j = _resampled(gt, results, weights[j])
        ref = pycocotools_eval(gt_j, dets_j)
        stats = ref.stats
        assert values["AP"][j] == pytest.approx(stats[0], abs=1e-12)
        assert values["AP50"][j] == pytest.approx(stats[1], abs=1e-12)
        assert values["AP75"][j] == pytest.approx(stats[2], abs=1e-12)
        p = ref.precision[:, :, :, 0, -1]
        for k in range(p.shape[2]):
            col = p[:, :, k]
            want = col[col > -1].mean() if (col > -1).any() else np.nan
            got = values["class_ap"][j, k]
            assert (np.isnan(want) and np.isnan(got)) or got == pytest.approx(want, abs=1e-12)


def test_all_ones_weights_give_the_report_numbers(monkeypatch):
    import pointglip_data.evaluate.bootstrap as bootstrap

    def ones(settings, num_images):
        yield 0, np.ones((settings.replicates, num_images), np.int64)

    monkeypatch.setattr(bootstrap, "draw_weights", ones)
    gt, results = make_case(SyntheticSpec(num_images=40), np.random.default_rng(9))
    report = evaluate(gt, results, bootstrap=2)
    for name in ("AP", "AP50", "AP75"):
        iv = report.bootstrap.metrics[name]
        assert iv.low == pytest.approx(report.summary[name], abs=1e-14) == iv.high
    for c, iv in zip(report.categories, report.bootstrap.classes):
        assert iv.low == pytest.approx(c.ap, abs=1e-14)


def test_intervals_are_deterministic_per_seed_and_hold_the_estimate(cli, tmp_path):
    gt, results = make_case(SyntheticSpec(num_images=60, num_categories=4), np.random.default_rng(1))
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "d.json").write_text(json.dumps(results))
    outs = []
    for name, seed in (("a", 5), ("b", 5), ("c", 6)):
        res = cli("evaluate", "--gt", tmp_path / "gt.json", "--results", tmp_path / "d.json", "--bootstrap", 200,
                  "--seed", seed, "--out", tmp_path / name, "--no-plots", "--quiet")  # fmt: skip
        assert res.code == 0, res.err
        data = json.loads((tmp_path / name / "report.json").read_text())
        validate(data, "report")
        outs.append(data["bootstrap"])
    assert outs[0] == outs[1] and outs[0] != outs[2]
    data = json.loads((tmp_path / "a" / "report.json").read_text())
    for name, iv in outs[0]["metrics"].items():
        assert iv["low"] <= data["summary"][name] <= iv["high"] and iv["low"] < iv["high"]
    assert len(outs[0]["categories"]) == 4 and outs[0]["replicates"] == 200
    assert "## Confidence intervals (95%, bootstrap over images)" in (tmp_path / "a" / "report.md").read_text()


@pytest.mark.parametrize(
    "args, match",
    [
        (("--bootstrap", "0"), "--bootstrap: 0 replicates is outside 1..100,000"),
        (("--bootstrap", "100001"), "--bootstrap: 100001 replicates is outside 1..100,000"),
        (("--bootstrap", "5", "--seed", "-1"), "--seed: -1 is not an integer >= 0"),
        (("--seed", "3"), "--seed only applies with --bootstrap N"),
        (("--bootstrap", "5", "--max-dets", "1,10,50"), "--bootstrap needs 100 among --max-dets"),
    ],
)
def test_bad_bootstrap_options(cli, tmp_path, args, match):
    gt, results = make_case(SyntheticSpec(num_images=3, num_categories=2), np.random.default_rng(0))
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "d.json").write_text(json.dumps(results))
    res = cli(
        "evaluate", "--gt", tmp_path / "gt.json", "--results", tmp_path / "d.json", "--out", tmp_path / "r", *args
    )
    assert_one_line_error(res, 2, match)
    assert not (tmp_path / "r").exists()
