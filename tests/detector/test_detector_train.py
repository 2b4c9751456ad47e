"""The training loop: run folder contents, exact resume, determinism, early stopping, guards on the run folder."""

from __future__ import annotations

import sys
from dataclasses import replace

import pytest

torch = pytest.importorskip("torch")

from detector_scenes import tiny_config  # noqa: E402

from pointglip_data.detector.checkpoint import load_checkpoint  # noqa: E402
from pointglip_data.detector.config import ModelConfig, TrainConfig  # noqa: E402
from pointglip_data.detector.scoring import Scores  # noqa: E402
from pointglip_data.detector.train import lr_at, read_metrics, train  # noqa: E402
from pointglip_data.errors import OutputError, UsageError  # noqa: E402
from pointglip_data.io.schema import validate  # noqa: E402

# the module itself: `from pointglip_data.detector import train` gives the module or the function of that name,
# depending on whether something imported the submodule first (the package's lazy __getattr__ names the function)
train_module = sys.modules["pointglip_data.detector.train"]


def weights(path):
    return load_checkpoint(path)["model_state"]


def assert_same_weights(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_run_folder_has_checkpoints_config_and_metrics(toy_run, toy_data):
    metrics = read_metrics(toy_run)
    validate(metrics, "train_metrics")
    assert [r["epoch"] for r in metrics["epochs"]] == [1, 2]
    assert metrics["classes"] == ["car", "truck", "pedestrian", "traffic cone", "barrier"]
    assert metrics["stopped"] == "max-epochs"
    best = load_checkpoint(toy_run / "best.pt")
    assert best["epoch"] + 1 == metrics["best_epoch"]
    assert list(best["config"]["model"]["class_names"]) == metrics["classes"]
    assert not any(k.startswith("text_encoder.") for k in best["model_state"])  # frozen MiniLM is not copied
    assert (toy_run / "config.json").is_file()


def test_resume_repeats_an_uninterrupted_run_exactly(toy_data, tmp_path, toy_run):
    cfg = tiny_config()

    def stop_after_first(record):
        if record["epoch"] == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(cfg, toy_data.train, toy_data.val, toy_data.root, tmp_path / "b", on_epoch=stop_after_first)
    assert read_metrics(tmp_path / "b")["stopped"] == "running"
    result = train(cfg, toy_data.train, toy_data.val, toy_data.root, tmp_path / "b", resume=True)
    assert result.epochs_run == 2
    # toy_run is the same settings run without interruption.
    assert_same_weights(weights(tmp_path / "b" / "last.pt"), weights(toy_run / "last.pt"))
    assert read_metrics(tmp_path / "b")["epochs"][1]["val_ap50"] == read_metrics(toy_run)["epochs"][1]["val_ap50"]


def test_two_fresh_runs_give_the_same_weights(toy_data, tmp_path, toy_run):
    # what must not drift: on one machine, with the same settings and thread count, training is deterministic (the
    # README's numbers depend on the machine beyond that: tools/check_train_reproducibility.py)
    train(tiny_config(), toy_data.train, toy_data.val, toy_data.root, tmp_path / "again")
    for name in ("last.pt", "best.pt"):
        assert_same_weights(weights(tmp_path / "again" / name), weights(toy_run / name))

    def losses(run):
        return [{k: v for k, v in r.items() if not k.endswith("_seconds")} for r in read_metrics(run)["epochs"]]

    assert losses(tmp_path / "again") == losses(toy_run)


def test_another_seed_gives_other_weights(toy_data, tmp_path, toy_run):
    train(tiny_config(epochs=1, seed=1), toy_data.train, toy_data.val, toy_data.root, tmp_path / "s1")
    a, b = weights(tmp_path / "s1" / "last.pt"), weights(toy_run / "best.pt")
    assert any(not torch.equal(a[k], b[k]) for k in a if a[k].is_floating_point())


def test_early_stopping_after_patience_epochs(toy_data, tmp_path, monkeypatch):
    values = iter([0.3, 0.5, 0.4, 0.45, 0.2, 0.9, 0.9])
    monkeypatch.setattr(
        train_module, "score_detections", lambda gt, res: (lambda v: Scores(v / 2, v, v / 3))(next(values))
    )
    result = train(tiny_config(epochs=7, patience=3), toy_data.train, toy_data.val, toy_data.root, tmp_path / "p")
    assert result.stopped == "patience" and result.epochs_run == 5
    assert result.best_epoch == 2 and result.best_ap50 == 0.5
    assert load_checkpoint(tmp_path / "p" / "best.pt")["epoch"] == 1
    # A finished run resumes to nothing.
    again = train(
        tiny_config(epochs=7, patience=3), toy_data.train, toy_data.val, toy_data.root, tmp_path / "p", resume=True
    )
    assert again.epochs_run == 5 and again.stopped == "patience"


def test_min_epochs_delays_early_stopping(toy_data, tmp_path, monkeypatch):
    monkeypatch.setattr(train_module, "score_detections", lambda gt, res: Scores(0.1, 0.2, 0.05))
    result = train(
        tiny_config(epochs=4, patience=1, min_epochs=3), toy_data.train, toy_data.val, toy_data.root, tmp_path / "m"
    )
    assert result.epochs_run == 3 and result.stopped == "patience"


def test_run_folder_guards(toy_data, toy_run, tmp_path):
    with pytest.raises(OutputError, match="pass --resume or --overwrite"):
        train(tiny_config(), toy_data.train, toy_data.val, toy_data.root, toy_run)
    with pytest.raises(OutputError, match="lr="):
        train(tiny_config(lr=1e-3), toy_data.train, toy_data.val, toy_data.root, toy_run, resume=True)
    with pytest.raises(OutputError, match="nothing to resume"):
        train(tiny_config(), toy_data.train, toy_data.val, toy_data.root, tmp_path / "empty", resume=True)


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("epochs", 0, "--epochs"),
        ("patience", 0, "--patience"),
        ("lr", -1.0, "--lr"),
        ("image_field", "rgb", "--image-field"),
    ],
)
def test_bad_settings(field, value, match):
    with pytest.raises(UsageError, match=match):
        replace(TrainConfig(), **{field: value}).validate()
    with pytest.raises(UsageError, match="too small"):
        TrainConfig(model=ModelConfig(image_max_side=32)).validate()


def test_learning_rate_schedule_warms_up_then_decays():
    cfg = TrainConfig(lr=1.0, warmup_iters=10)
    lrs = [lr_at(s, 100, cfg) for s in range(101)]
    assert lrs[0] == pytest.approx(0.1) and lrs[10] == pytest.approx(1.0)
    assert all(a <= b for a, b in zip(lrs[:10], lrs[1:11])) and all(a >= b for a, b in zip(lrs[10:], lrs[11:]))
    assert lrs[100] == pytest.approx(0.05)


def test_auto_input_encoding_follows_the_depth_files(toy_data, toy_run, tmp_path):
    import json

    assert load_checkpoint(toy_run / "best.pt")["config"]["model"]["input_encoding"] == "hha"
    data = json.loads(toy_data.train.read_text())
    for im in data["images"]:
        del im["depth_file"]
    bare = tmp_path / "no_depth.json"
    bare.write_text(json.dumps(data))
    train(tiny_config(epochs=1), bare, toy_data.val, toy_data.root, tmp_path / "r")
    assert load_checkpoint(tmp_path / "r" / "last.pt")["config"]["model"]["input_encoding"] == "rendering"
    with pytest.raises(UsageError, match="needs 'depth_file'"):
        train(
            tiny_config(epochs=1, model=ModelConfig(image_max_side=128, input_encoding="hha")),
            bare,
            toy_data.val,
            toy_data.root,
            tmp_path / "h",
        )
    assert not (tmp_path / "h").exists()


def test_training_on_camera_images_validates_on_depth(toy_data, tmp_path):
    """The paper's transfer setting: `camera_file_name` for training, depth renderings for validation."""
    import json
    import shutil

    data = json.loads(toy_data.train.read_text())
    for im in data["images"]:
        camera = "camera/" + im["file_name"].split("/", 1)[1]
        (toy_data.root / camera).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(toy_data.root / im["file_name"], toy_data.root / camera)  # stands in for the RGB image
        im["camera_file_name"] = camera
        im["file_name"] = "images/CAM_FRONT/not-used.png"  # training must not read the depth rendering
    split = toy_data.root / "camera_split.json"
    split.write_text(json.dumps(data))
    result = train(
        tiny_config(epochs=1, image_field="camera_file_name"), split, toy_data.val, toy_data.root, tmp_path / "cam"
    )
    assert result.epochs_run == 1
    cfg = load_checkpoint(tmp_path / "cam" / "last.pt")["config"]
    assert cfg["image_field"] == "camera_file_name" and cfg["model"]["input_encoding"] == "rendering"
    with pytest.raises(UsageError, match="cannot train on camera images"):
        tiny_config(image_field="camera_file_name", model=ModelConfig(input_encoding="hha")).validate()
