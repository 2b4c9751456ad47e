"""The learned detector against both baselines on a small fixed run of the real pipeline, at 10 shots.

synth (5 scenes x 6 keyframes, seed 1) -> convert (quarter resolution, the devkit's 10 classes) -> fewshot (10-shot,
instances, seed 0) -> train 12 epochs (default settings otherwise, one thread) -> AP on the held-out val scene. The
floors hold with margin what this run gives (learned AP50 0.14 vs depth-blob 0.07 and random 0.00 when written);
the experiments in docs/benchmarks.md give the full picture.
"""

from __future__ import annotations

import pytest

pytest.importorskip("torch")


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    from pointglip_data.convert import ConvertConfig, convert_dataset
    from pointglip_data.synth import SynthConfig, generate

    root = tmp_path_factory.mktemp("floor")
    cfg = SynthConfig(scenes=5, samples_per_scene=6, seed=1, sweeps=False, camera_images=False)
    generate(cfg, root / "data")
    convert_dataset(root / "data", cfg.version, root / "converted", ConvertConfig(scale=0.25, classes="detection"))
    return root / "converted"


def test_learned_detector_clearly_beats_both_baselines_at_10_shots(converted, tmp_path):
    from pointglip_data.detector.config import TrainConfig
    from pointglip_data.detector.data import load_coco
    from pointglip_data.detector.infer import DetectSettings, detect, open_backend
    from pointglip_data.detector.train import train
    from pointglip_data.evaluate import evaluate
    from pointglip_data.fewshot import FewshotConfig, make_splits
    from pointglip_data.io.jsonio import write_json

    split = make_splits(
        converted / "coco_train.json",
        FewshotConfig(protocol="instances", shots=(10,), seeds=(0,), skip_empty_classes=True),
    ).splits[0]
    split_path = tmp_path / split.file_name
    write_json(split_path, split.coco)
    val_path = converted / "coco_val.json"
    result = train(
        TrainConfig(epochs=12, val_max_images=0, threads=1), split_path, val_path, converted, tmp_path / "run"
    )
    assert result.epochs_run == 12
    val = load_coco(val_path, converted)
    model = open_backend("builtin", checkpoint=str(tmp_path / "run" / "best.pt"))
    assert model.config.input_encoding == "hha"  # convert wrote depth files and intrinsics: auto picks hha
    names = model.class_names
    ids = [val.category_id_by_name()[n] for n in names]
    scores = {}
    for name, backend in (
        ("learned", model),
        ("depth-blob", open_backend("depth-blob")),
        ("random", open_backend("random-boxes", train_json=str(split_path))),
    ):
        report = evaluate(
            val_path, detect(backend, val.images, names, ids, DetectSettings()), allow_empty=True, categories=ids
        )
        scores[name] = {"AP": report.stats[0], "AP50": report.stats[1]}
    learned, blob, random = scores["learned"], scores["depth-blob"], scores["random"]
    assert random["AP50"] < 0.01, scores
    assert learned["AP50"] >= 1.5 * blob["AP50"] and learned["AP50"] >= blob["AP50"] + 0.03, scores
    assert learned["AP"] > blob["AP"], scores
