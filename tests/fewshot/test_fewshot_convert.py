"""fewshot on COCO files shaped like `convert`'s (six cameras per keyframe, extra fields), and on convert's real
output when the convert stage is present: unlabeled counts against a direct recount, carried-over fields, grouping."""

from __future__ import annotations

import contextlib
import hashlib
import io
import warnings
from collections import Counter

import orjson
import pytest

from pointglip_data.fewshot import FewshotConfig, make_splits, write_splits
from pointglip_data.io.schema import validate


def load(path):
    return orjson.loads(path.read_bytes())


def check_split_against_source(source: dict, split: dict, entry: dict, recount) -> None:
    """The manifest entry of `split` agrees with a direct count from the two files; records are the source's."""
    validate(split, "fewshot_coco")
    direct = recount(source, split)
    assert entry["unlabeled_objects"] == sum(direct.values())
    assert {c["id"]: c["unlabeled"] for c in entry["classes"]} == {
        c["id"]: direct.get(c["id"], 0) for c in source["categories"]
    }
    boxes = Counter(a["category_id"] for a in split["annotations"] if not a["iscrowd"])
    assert {c["id"]: c["boxes"] for c in entry["classes"]} == {
        c["id"]: boxes.get(c["id"], 0) for c in source["categories"]
    }
    src_images = {im["id"]: im for im in source["images"]}
    src_anns = {a["id"]: a for a in source["annotations"]}
    for im in split["images"]:
        original = src_images[im.get("source_image_id", im["id"])]
        assert {k: v for k, v in im.items() if k not in ("id", "source_image_id", "target_category_id")} == {
            k: v for k, v in original.items() if k != "id"
        }
    for a in split["annotations"]:
        assert {k: v for k, v in a.items() if k != "image_id"} == {
            k: v for k, v in src_anns[a["id"]].items() if k != "image_id"
        }
    assert split["categories"] == source["categories"]
    assert split["licenses"] == source.get("licenses", split["licenses"])


@pytest.mark.parametrize("mode", ["union", "target-only"])
def test_ten_shot_on_convert_shaped_file(tmp_path, convert_coco, write_coco, recount, mode):
    source = convert_coco(num_keyframes=30, seed=1, crowd_rate=0.05)
    path = write_coco(source)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = make_splits(path, FewshotConfig(shots=(1, 3, 10), seeds=(0, 1), multi_class=mode, val_images=24))
    manifest = write_splits(result, tmp_path / "splits")
    validate(manifest, "splits_manifest")
    validate(load(tmp_path / "splits" / "val.json"), "fewshot_coco")
    for entry in manifest["splits"]:
        split = load(tmp_path / "splits" / entry["file"])
        check_split_against_source(source, split, entry, recount)
        info = split["info"]
        assert info["source_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest() == manifest["source"]["sha256"]
        assert (info["protocol"], info["k"], info["seed"], info["multi_class"]) == (
            "instances",
            entry["k"],
            entry["seed"],
            mode,
        )
        assert info["source_info"] == source["info"] and info["sampler_version"] == manifest["sampler_version"]
        if mode == "target-only":
            assert all(im["target_category_id"] for im in split["images"])
            assert len({a["id"] for a in split["annotations"]}) == len(split["annotations"])
            # one entry per (image, class): each entry's boxes are of its class only
            target = {im["id"]: im["target_category_id"] for im in split["images"]}
            assert all(target[a["image_id"]] == a["category_id"] for a in split["annotations"])
        # boxes per class: exactly K for the common classes of this file
        by_name = {c["name"]: c for c in entry["classes"]}
        assert by_name["car"]["boxes"] == entry["k"] and by_name["pedestrian"]["boxes"] == entry["k"]


def test_pycocotools_loads_every_split(tmp_path, convert_coco, write_coco):
    from pycocotools.coco import COCO

    path = write_coco(convert_coco(num_keyframes=12))
    for mode in ("union", "target-only"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = make_splits(path, FewshotConfig(shots=(3,), multi_class=mode))
        write_splits(result, tmp_path / mode)
        with contextlib.redirect_stdout(io.StringIO()):
            api = COCO(str(tmp_path / mode / "instances_3shot_seed0.json"))
        assert len(api.getAnnIds()) == result.splits[0].stats["annotations"]
        assert len(api.getImgIds()) == result.splits[0].stats["entries"]


def test_group_by_sample_token_keeps_keyframes_whole(tmp_path, convert_coco, write_coco, recount):
    source = convert_coco(num_keyframes=40, seed=2)
    path = write_coco(source)
    cameras_per_sample = Counter(im["sample_token"] for im in source["images"])
    for protocol in ("instances", "images", "percent"):
        cfg = FewshotConfig(
            protocol=protocol,
            shots=(1, 5),
            percents=(10, 25),
            seeds=(0, 3),
            group_by="sample_token",
            val_images=30,
            stratify=protocol == "percent",
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = make_splits(path, cfg)
        manifest = write_splits(result, tmp_path / protocol)
        val = load(tmp_path / protocol / "val.json")
        val_tokens = {im["sample_token"] for im in val["images"]}
        assert len(val["images"]) >= 30 and len(val["images"]) == 6 * len(val_tokens)
        for entry in manifest["splits"]:
            split = load(tmp_path / protocol / entry["file"])
            tokens = Counter(im["sample_token"] for im in split["images"])
            assert all(n == cameras_per_sample[t] for t, n in tokens.items())  # all six cameras, or none
            assert not set(tokens) & val_tokens
            assert entry["validation_overlap"] == {"images": 0, "groups": 0}
            check_split_against_source(source, split, entry, recount)


def test_keyframe_hold_out_with_per_image_splits(tmp_path, convert_coco, write_coco, cli, recount):
    source = convert_coco(num_keyframes=30, seed=4)
    path = write_coco(source)
    r = cli(
        "fewshot",
        path,
        "--shots",
        "1,5",
        "--seeds",
        "0-1",
        "--val-images",
        "20",
        "--val-group-by",
        "sample_token",
        "--out",
        tmp_path / "s",
        "--json",
    )
    assert r.code == 0, r.err
    manifest = orjson.loads(r.out)
    assert manifest["validation"]["group_by"] == "sample_token" and manifest["validation"]["images"] == 24
    val_tokens = {im["sample_token"] for im in load(tmp_path / "s" / "val.json")["images"]}
    assert len(val_tokens) == 4
    for entry in manifest["splits"]:
        split = load(tmp_path / "s" / entry["file"])
        assert not {im["sample_token"] for im in split["images"]} & val_tokens
        assert entry["validation_overlap"] == {"images": 0, "groups": 0}
        # single images are sampled: 1-shot takes one image per class, not whole keyframes
        if entry["k"] == 1:
            assert entry["images"] <= len(source["categories"])
        check_split_against_source(source, split, entry, recount)


def test_val_split_file_keeps_its_keyframes_out(tmp_path, convert_coco, write_coco, cli):
    source = convert_coco(num_keyframes=20, seed=3)
    # A validation file sharing three keyframes with the source, but listing only two of each one's cameras.
    shared = {"sample0002", "sample0007", "sample0011"}
    val_images = [
        im for im in source["images"] if im["sample_token"] in shared and im["camera"] in ("CAM_FRONT", "CAM_BACK")
    ]
    val = {"images": val_images, "annotations": [], "categories": source["categories"]}
    src_path, val_path = write_coco(source), write_coco(val, "coco_val.json")
    r = cli(
        "fewshot",
        src_path,
        "--count",
        "images",
        "--shots",
        "2,4",
        "--val-split",
        val_path,
        "--group-by",
        "sample_token",
        "--out",
        tmp_path / "s",
        "--json",
    )
    assert r.code == 0, r.err
    manifest = orjson.loads(r.out)
    assert manifest["validation"]["matched_images"] == 6 and manifest["validation"]["excluded_images"] == 18
    for entry in manifest["splits"]:
        split = load(tmp_path / "s" / entry["file"])
        assert not {im["sample_token"] for im in split["images"]} & shared
    # Without grouping only the listed images are kept out (matched by file_name); their sibling cameras may be used.
    r = cli(
        "fewshot",
        src_path,
        "--count",
        "images",
        "--shots",
        "30",
        "--val-split",
        val_path,
        "--out",
        tmp_path / "u",
        "--json",
    )
    assert r.code == 0, r.err
    manifest = orjson.loads(r.out)
    assert manifest["validation"]["excluded_images"] == 6
    names = {im["file_name"] for im in load(tmp_path / "u" / "images_30shot_seed0.json")["images"]}
    assert not names & {im["file_name"] for im in val_images}


def test_python_api_for_the_demo(convert_coco):
    # What `pointglip demo` does: a 10-shot split as a COCO dict, without touching the disk.
    source = convert_coco(num_keyframes=30)
    result = make_splits(source, FewshotConfig(protocol="instances", shots=(10,), seeds=(0,)))
    split = result["instances_10shot_seed0"]
    assert split.file_name == "instances_10shot_seed0.json" and split.stats["classes_short"] == []
    assert Counter(a["category_id"] for a in split.coco["annotations"] if not a["iscrowd"]) == {
        c["id"]: 10 for c in source["categories"]
    }


def _run_convert(tmp_path):
    """Synthetic dataset -> convert output folder (library calls, a small fast setting); returns the folder."""
    convert = pytest.importorskip("pointglip_data.convert", reason="the convert stage is not in this tree yet")
    if not hasattr(convert, "convert_dataset"):
        pytest.skip("pointglip_data.convert has no convert_dataset yet (convert stage in progress)")
    from pointglip_data.synth import DEFAULT_VERSION, SynthConfig, generate

    data = tmp_path / "data"
    generate(SynthConfig(scenes=3, samples_per_scene=4, sweeps=False, camera_images=False, objects_per_scene=40), data)
    config = convert.ConvertConfig(format="sparse", scale=0.25, interp_points=0, classes="detection")
    convert.convert_dataset(data, DEFAULT_VERSION, tmp_path / "conv", config)
    return tmp_path / "conv"


@pytest.mark.slow
def test_on_real_convert_output(tmp_path, cli, recount):
    conv = _run_convert(tmp_path)
    source = load(conv / "coco_train.json")
    val = load(conv / "coco_val.json")
    for mode in ("union", "target-only"):
        out = tmp_path / f"splits-{mode}"
        r = cli(
            "fewshot",
            conv / "coco_train.json",
            "--shots",
            "1,3",
            "--seeds",
            "0-1",
            "--multi-class",
            mode,
            "--val-split",
            conv / "coco_val.json",
            "--val-key",
            "sample_data_token",
            "--val-group-by",
            "sample_token",
            "--skip-empty-classes",
            "--out",
            out,
            "--json",
        )
        assert r.code == 0, r.err
        manifest = orjson.loads(r.out)
        validate(manifest, "splits_manifest")
        assert manifest["validation"]["matched_images"] == 0  # convert's val split holds other scenes
        val_tokens = {im["sample_data_token"] for im in val["images"]}
        for entry in manifest["splits"]:
            split = load(out / entry["file"])
            check_split_against_source(source, split, entry, recount)
            assert not {im["sample_data_token"] for im in split["images"]} & val_tokens
    # A hold-out of whole scenes from the training file itself, and stratified percentage splits.
    r = cli(
        "fewshot",
        conv / "coco_train.json",
        "--percent",
        "10,50",
        "--stratify",
        "--skip-empty-classes",
        "--val-images",
        "6",
        "--val-group-by",
        "scene_name",
        "--out",
        tmp_path / "pct",
        "--json",
    )
    assert r.code == 0, r.err
    manifest = orjson.loads(r.out)
    held_scenes = {im["scene_name"] for im in load(tmp_path / "pct" / "val.json")["images"]}
    assert len(held_scenes) == 1
    for entry in manifest["splits"]:
        split = load(tmp_path / "pct" / entry["file"])
        assert not {im["scene_name"] for im in split["images"]} & held_scenes
        check_split_against_source(source, split, entry, recount)
