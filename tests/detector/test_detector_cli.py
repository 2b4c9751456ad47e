"""`pointglip train` and `pointglip detect` end to end, and every bad input as a one-line error with its exit code."""

from __future__ import annotations

import json

import pytest

torch = pytest.importorskip("torch")

from detector_scenes import tiny_config  # noqa: E402
from helpers import assert_one_line_error  # noqa: E402

from pointglip_data.errors import ModelError, OutputError, UsageError  # noqa: E402
from pointglip_data.io.schema import validate  # noqa: E402

TINY_TRAIN = ("--image-size", "128", "--batch", "4", "--val-max-images", "0", "--threads", "1")


def detect_args(toy_data, out, *extra):
    return ("detect", "--images", toy_data.val, "--out", out, "--threads", "1", *extra)


def test_train_then_detect_then_evaluate(cli, toy_data, tmp_path):
    run = tmp_path / "run"
    res = cli(
        "train",
        "--train",
        toy_data.train,
        "--val",
        toy_data.val,
        "--images",
        toy_data.root,
        "--out",
        run,
        "--epochs",
        "1",
        *TINY_TRAIN,
        "--json",
    )
    assert res.code == 0, res.err
    summary = json.loads(res.out)
    assert summary["epochs_run"] == 1 and summary["best_epoch"] == 1
    dets = tmp_path / "dets.json"
    res = cli(*detect_args(toy_data, dets, "--checkpoint", run / "best.pt", "--score-thr", "0.0", "--json"))
    assert res.code == 0, res.err
    results = json.loads(dets.read_text())
    validate(results, "detections")
    assert results and json.loads(res.out)["detections"] == len(results)
    per_image = {}
    for r in results:
        per_image[r["image_id"]] = per_image.get(r["image_id"], 0) + 1
    assert max(per_image.values()) <= 100
    res = cli("evaluate", "--gt", toy_data.val, "--results", dets, "--json")
    assert res.code == 0, res.err
    validate(json.loads(res.out), "report")


def test_detect_prints_a_table_and_refuses_to_overwrite(cli, toy_data, toy_run, tmp_path):
    out = tmp_path / "d.json"
    res = cli(*detect_args(toy_data, out, "--checkpoint", toy_run))  # a run folder means its best.pt
    assert res.code == 0 and "traffic cone" in res.out
    assert_one_line_error(cli(*detect_args(toy_data, out, "--checkpoint", toy_run)), OutputError.exit_code, "exists")


def test_prompt_with_a_class_absent_from_the_coco_file(cli, toy_data, toy_run, tmp_path):
    out = tmp_path / "d.json"
    res = cli(
        *detect_args(
            toy_data,
            out,
            "--checkpoint",
            toy_run,
            "--prompt",
            "car, bendy bus",
            "--score-thr",
            "0",
            "--max-dets",
            "500",
        )
    )
    assert res.code == 0, res.err
    assert "absent from the COCO file" in res.err and "bendy bus -> 6" in res.err
    results = json.loads(out.read_text())
    validate(results, "detections")
    assert {r["category_id"] for r in results} == {1, 6}
    assert {r["category_name"] for r in results if r["category_id"] == 6} == {"bendy bus"}


@pytest.mark.parametrize("prompt", ["", " . , "])
def test_empty_prompt(cli, toy_data, toy_run, tmp_path, prompt):
    res = cli(*detect_args(toy_data, tmp_path / "d.json", "--checkpoint", toy_run, "--prompt", prompt))
    assert_one_line_error(res, UsageError.exit_code, "names no class")
    assert not (tmp_path / "d.json").exists()


@pytest.fixture(scope="module")
def closed_set_run(toy_data, tmp_path_factory):
    from pointglip_data.detector.config import ModelConfig
    from pointglip_data.detector.train import train

    out = tmp_path_factory.mktemp("closed")
    train(
        tiny_config(epochs=1, model=ModelConfig(image_max_side=128, text_encoder="class-embedding")),
        toy_data.train,
        toy_data.val,
        toy_data.root,
        out,
    )
    return out


def test_closed_set_checkpoint_and_unknown_names(cli, toy_data, closed_set_run, tmp_path):
    res = cli(*detect_args(toy_data, tmp_path / "a.json", "--checkpoint", closed_set_run, "--prompt", "bus. tram"))
    assert_one_line_error(res, ModelError.exit_code, "names no class this builtin checkpoint knows")
    res = cli(*detect_args(toy_data, tmp_path / "b.json", "--checkpoint", closed_set_run, "--prompt", "car. tram"))
    assert res.code == 0 and "ignores names it was not trained on: ['tram']" in res.err


def _rewrite_checkpoint(src, dst, **changes):
    data = torch.load(src, map_location="cpu", weights_only=True)
    data.update(changes)
    torch.save(data, dst)


@pytest.mark.parametrize(
    "changes,match",
    [
        ({"format_version": 99}, "format version 99"),
        ({"backend": "hf-owlv2"}, "checkpoint of backend 'hf-owlv2'"),
        ({"format": "something-else"}, "not a pointglip detector checkpoint"),
    ],
)
def test_checkpoint_from_another_version_or_backend(cli, toy_data, toy_run, tmp_path, changes, match):
    bad = tmp_path / "bad.pt"
    _rewrite_checkpoint(toy_run / "best.pt", bad, **changes)
    assert_one_line_error(
        cli(*detect_args(toy_data, tmp_path / "d.json", "--checkpoint", bad)), ModelError.exit_code, match
    )


def test_files_that_are_not_checkpoints(cli, toy_data, tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00" * 64)
    assert_one_line_error(
        cli(*detect_args(toy_data, tmp_path / "d.json", "--checkpoint", junk)), ModelError.exit_code, "not a torch file"
    )
    assert_one_line_error(
        cli(*detect_args(toy_data, tmp_path / "d.json", "--checkpoint", tmp_path / "none.pt")),
        ModelError.exit_code,
        "checkpoint not found",
    )
    assert_one_line_error(
        cli(*detect_args(toy_data, tmp_path / "d.json", "--checkpoint", tmp_path)),
        ModelError.exit_code,
        "holds no checkpoint",
    )


def test_builtin_checkpoint_given_to_another_backend(cli, toy_data, toy_run, tmp_path):
    res = cli(*detect_args(toy_data, tmp_path / "d.json", "--backend", "hf-owlv2", "--checkpoint", toy_run / "best.pt"))
    assert_one_line_error(res, ModelError.exit_code, "is a builtin checkpoint")
    res = cli(*detect_args(toy_data, tmp_path / "d.json", "--backend", "nope"))
    assert_one_line_error(res, UsageError.exit_code, "--backend 'nope'")


def test_weights_folder_without_a_model(cli, toy_data, tmp_path):
    empty = tmp_path / "weights"
    empty.mkdir()
    (empty / "README.md").write_text("no model here")
    for backend in ("hf-grounding-dino", "hf-owlv2"):
        res = cli(*detect_args(toy_data, tmp_path / "d.json", "--backend", backend, "--weights", empty))
        assert_one_line_error(res, ModelError.exit_code, "no model in this folder")
    res = cli(*detect_args(toy_data, tmp_path / "d.json", "--backend", "hf-owlv2", "--weights", tmp_path / "nowhere"))
    assert_one_line_error(res, ModelError.exit_code, "must be a folder")


def _coco_with_missing_images(toy_data, tmp_path):
    data = json.loads(toy_data.val.read_text())
    data["images"][2]["file_name"] = "images/CAM_FRONT/gone.png"
    path = tmp_path / "missing.json"
    path.write_text(json.dumps(data))
    return path


def test_images_missing_on_disk(cli, toy_data, toy_run, tmp_path):
    coco = _coco_with_missing_images(toy_data, tmp_path)
    res = cli(
        "detect", "--images", coco, "--image-root", toy_data.root, "--out", tmp_path / "d.json", "--checkpoint", toy_run
    )
    assert_one_line_error(res, UsageError.exit_code, "1 of 6 images are missing on disk")
    assert "gone.png" in res.err and not (tmp_path / "d.json").exists()
    res = cli(
        "train",
        "--train",
        toy_data.train,
        "--val",
        coco,
        "--images",
        toy_data.root,
        "--out",
        tmp_path / "r",
        *TINY_TRAIN,
    )
    assert_one_line_error(res, UsageError.exit_code, "missing on disk")
    assert not (tmp_path / "r").exists()
    # Without --images, file names resolve against the split's own folder.
    res = cli("train", "--train", coco, "--val", toy_data.val, "--out", tmp_path / "r", *TINY_TRAIN)
    assert_one_line_error(res, UsageError.exit_code, "check --images")


def test_training_input_errors(cli, toy_data, tmp_path):
    data = json.loads(toy_data.train.read_text())
    no_boxes = tmp_path / "no_boxes.json"
    no_boxes.write_text(json.dumps({**data, "annotations": []}))
    res = cli(
        "train",
        "--train",
        no_boxes,
        "--val",
        toy_data.val,
        "--images",
        toy_data.root,
        "--out",
        tmp_path / "r",
        *TINY_TRAIN,
    )
    assert_one_line_error(res, UsageError.exit_code, "no annotations")
    other = tmp_path / "other_val.json"
    val = json.loads(toy_data.val.read_text())
    other.write_text(json.dumps({**val, "categories": [{"id": 1, "name": "tram"}], "annotations": []}))
    res = cli(
        "train",
        "--train",
        toy_data.train,
        "--val",
        other,
        "--images",
        toy_data.root,
        "--out",
        tmp_path / "r",
        *TINY_TRAIN,
    )
    assert_one_line_error(res, UsageError.exit_code, "no categories named")
    broken = tmp_path / "broken.json"
    broken.write_text(json.dumps({**data, "annotations": [{"image_id": 1, "category_id": 1}]}))
    res = cli(
        "train",
        "--train",
        broken,
        "--val",
        toy_data.val,
        "--images",
        toy_data.root,
        "--out",
        tmp_path / "r",
        *TINY_TRAIN,
    )
    assert_one_line_error(res, 4, "annotations[0].id: missing")
    res = cli(
        "train", "--train", toy_data.train, "--val", toy_data.val, "--out", tmp_path / "r", "--resume", "--overwrite"
    )
    assert_one_line_error(res, UsageError.exit_code, "exclude each other")
    res = cli("train", "--train", toy_data.train, "--val", toy_data.val, "--out", tmp_path / "r", "--text-encoder", "x")
    assert_one_line_error(res, UsageError.exit_code, "text encoder 'x'")


@pytest.mark.parametrize(
    "args,match",
    [
        (("--score-thr", "1.5"), "--score-thr"),
        (("--nms-iou", "0"), "--nms-iou"),
        (("--max-dets", "0"), "--max-dets"),
    ],
)
def test_bad_detect_settings(cli, toy_data, toy_run, tmp_path, args, match):
    res = cli(*detect_args(toy_data, tmp_path / "d.json", "--checkpoint", toy_run, *args))
    assert_one_line_error(res, UsageError.exit_code, match)


def test_help_texts(cli):
    for cmd in ("train", "detect", "demo"):
        res = cli(cmd, "--help")
        assert res.code == 0 and "--out" in res.out
