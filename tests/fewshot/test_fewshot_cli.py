"""`pointglip fewshot` as a user runs it: outputs, --json/--quiet, --overwrite, and one-line errors on bad input."""

from __future__ import annotations

import hashlib

import orjson
import pytest

from pointglip_data.io.schema import validate


def small_coco():
    images = [{"id": i, "file_name": f"{i}.png", "width": 32, "height": 32} for i in range(1, 9)]
    anns = []
    for i in range(1, 9):
        anns.append({"id": 10 * i, "image_id": i, "category_id": 1, "bbox": [0, 0, 4, 4], "area": 16, "iscrowd": 0})
        if i % 2:
            anns.append(
                {"id": 10 * i + 1, "image_id": i, "category_id": 2, "bbox": [4, 4, 2, 2], "area": 4, "iscrowd": 0}
            )
    anns.append({"id": 999, "image_id": 3, "category_id": 1, "bbox": [9, 9, 9, 9], "area": 81, "iscrowd": 1})
    cats = [{"id": 1, "name": "car"}, {"id": 2, "name": "traffic cone", "raw_name": "movable_object.trafficcone"}]
    return {"images": images, "annotations": anns, "categories": cats}


def mutate(fn):
    data = small_coco()
    fn(data)
    return orjson.dumps(data)


BAD_FILES = [
    ("not-json", b"{images: [", 4, "malformed JSON"),
    ("list", b"[1, 2]", 4, "expected a COCO object with images, annotations and categories, got list"),
    ("no-annotations", mutate(lambda d: d.pop("annotations")), 4, "no 'annotations' list"),
    (
        "bbox-short",
        mutate(lambda d: d["annotations"][2].update(bbox=[1, 2, 3])),
        4,
        "annotations[2].bbox: 3 values, expected 4 [x, y, w, h]",
    ),
    ("bbox-negative", mutate(lambda d: d["annotations"][0].update(bbox=[1, 2, -3, 4])), 4, "annotations[0].bbox"),
    ("bbox-nan-string", mutate(lambda d: d["annotations"][1].update(bbox=[1, 2, "w", 4])), 4, "annotations[1].bbox"),
    (
        "unknown-image",
        mutate(lambda d: d["annotations"][0].update(image_id=77)),
        4,
        "annotations[0].image_id: 77 is not the id of any entry in 'images'",
    ),
    (
        "unknown-category",
        mutate(lambda d: d["annotations"][4].update(category_id=5)),
        4,
        "annotations[4].category_id: 5 is not the id of any entry in 'categories'",
    ),
    (
        "duplicate-image",
        mutate(lambda d: d["images"][5].update(id=2)),
        4,
        "images[5].id: duplicate id 2 (also images[1])",
    ),
    ("string-id", mutate(lambda d: d["images"][0].update(id="a")), 4, "images[0].id: 'a' is a string, not a number"),
    (
        "bad-crowd",
        mutate(lambda d: d["annotations"][0].update(iscrowd=2)),
        4,
        "annotations[0].iscrowd: 2 is not 0 or 1",
    ),
    ("unnamed-category", mutate(lambda d: d["categories"][1].update(name="")), 4, "categories[1].name"),
]


@pytest.mark.parametrize("label,content,code,message", BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_bad_coco_file_is_one_line_error_and_writes_nothing(cli, tmp_path, label, content, code, message):
    src = tmp_path / "coco.json"
    src.write_bytes(content)
    out = tmp_path / "splits"
    r = cli("fewshot", src, "--out", out)
    assert r.code == code, r.err
    lines = r.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {src}: ") and message in lines[0], r.err
    assert "Traceback" not in r.err
    assert not out.exists()


BAD_ARGS = [
    (["--shots", "0"], 2, "K must be a positive integer, got 0"),
    (["--shots", "3,-1"], 2, "K must be a positive integer, got -1"),
    (["--shots", "three"], 2, "--shots: 'three' is not an integer"),
    (["--percent", "0"], 2, "--percent: 0 is outside (0, 100]"),
    (["--percent", "1,150"], 2, "--percent: 150 is outside (0, 100]"),
    (["--percent", "abc"], 2, "--percent: 'abc' is not a number"),
    (["--classes", "car,plane"], 2, "--classes: unknown class 'plane' in coco.json (known: car, traffic cone)"),
    (["--count", "images", "--percent", "5"], 2, "--count and --percent are two protocols"),
    (["--count", "boxes"], 2, "--count must be 'instances' or 'images'"),
    (["--seeds", "5-2"], 2, "--seeds: range '5-2' runs backwards"),
    (
        ["--seeds", "0-99999999"],
        2,
        "--seeds: '0-99999999' expands to 100,000,000 values; one run takes at most 1,000 (each is a split file)",
    ),
    (["--seeds", "0-600,700-1200"], 2, "--seeds: '700-1200' expands to 501 values; one run takes at most 1,000"),
    (["--val-images", "8"], 2, "coco.json has only 8 images, none would be left to train on"),
    (["--val-images", "2", "--val-split", "x.json"], 2, "--val-images and --val-split exclude each other"),
    (["--multi-class", "both"], 2, "unknown --multi-class 'both'"),
    (["--stratify"], 2, "--stratify applies to --percent splits only"),
    (["--count", "images", "--multi-class", "target-only"], 2, "--multi-class applies to --count instances only"),
    (
        ["--shots", "5", "--strict"],
        2,
        "instances_5shot_seed0: 1 class(es) short of K=5 instances: traffic cone 4/5; drop --strict",
    ),
    (["--group-by", "sample_token"], 4, "coco.json: image id 1 has no field 'sample_token'"),  # names the path
]


@pytest.mark.parametrize("args,code,message", BAD_ARGS, ids=[" ".join(a[0]) for a in BAD_ARGS])
def test_bad_arguments_are_one_line_errors_and_write_nothing(cli, tmp_path, write_coco, args, code, message):
    src = write_coco(small_coco(), "coco.json")
    out = tmp_path / "splits"
    r = cli("fewshot", src, "--out", out, *args)
    assert r.code == code, r.err
    lines = [ln for ln in r.err.strip().splitlines() if not ln.startswith("warning:")]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], r.err
    assert not out.exists()


def test_empty_category_is_refused_or_skipped(cli, tmp_path, write_coco):
    data = small_coco()
    data["categories"].append({"id": 3, "name": "bicycle"})
    src = write_coco(data, "coco.json")
    r = cli("fewshot", src, "--out", tmp_path / "a")
    assert r.code == 2
    assert r.err.strip() == (
        f"error: {src}: category 'bicycle' (id 3) has no non-crowd boxes; "
        "leave it out with --classes or pass --skip-empty-classes"
    )
    assert not (tmp_path / "a").exists()
    r = cli("fewshot", src, "--out", tmp_path / "b", "--skip-empty-classes", "--shots", "1", "--quiet")
    assert r.code == 0, r.err
    assert "warning: skipping 1 empty category: 'bicycle' (id 3)" in r.err
    r = cli("fewshot", src, "--out", tmp_path / "c", "--classes", "car,2", "--shots", "1", "--quiet")
    assert r.code == 0, r.err
    # An empty category is no problem for plain percentage splits, which sample no class.
    assert cli("fewshot", src, "--out", tmp_path / "d", "--percent", "50", "--quiet").code == 0


def test_missing_source_file(cli, tmp_path):
    r = cli("fewshot", tmp_path / "nope.json", "--out", tmp_path / "o")
    assert r.code == 4 and r.err.strip() == f"error: {tmp_path / 'nope.json'}: COCO file not found"


def test_outputs_names_schemas_and_table(cli, tmp_path, write_coco):
    src = write_coco(small_coco(), "coco.json")
    out = tmp_path / "splits"
    r = cli("fewshot", src, "--shots", "1,3", "--seeds", "0-1", "--out", out)
    assert r.code == 0, r.err
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(
        [f"instances_{k}shot_seed{s}.json" for k in (1, 3) for s in (0, 1)] + ["splits_manifest.json"]
    )
    manifest = orjson.loads((out / "splits_manifest.json").read_bytes())
    validate(manifest, "splits_manifest")
    assert manifest["source"]["sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    for entry in manifest["splits"]:
        data = (out / entry["file"]).read_bytes()
        assert entry["sha256"] == hashlib.sha256(data).hexdigest()
        split = orjson.loads(data)
        validate(split, "fewshot_coco")
        assert split["info"]["k"] == entry["k"] and split["info"]["seed"] == entry["seed"]
        assert split["categories"] == small_coco()["categories"]  # extra fields carried over
    for name in ("instances_1shot_seed0", "instances_3shot_seed1", "traffic cone", "unlabeled"):
        assert name in r.out
    assert "splits_manifest.json" in r.out


def test_json_and_quiet(cli, tmp_path, write_coco):
    src = write_coco(small_coco(), "coco.json")
    r = cli("fewshot", src, "--count", "images", "--shots", "2", "--out", tmp_path / "j", "--json")
    assert r.code == 0, r.err
    printed = orjson.loads(r.out)
    assert printed == orjson.loads((tmp_path / "j" / "splits_manifest.json").read_bytes())
    assert printed["splits"][0]["name"] == "images_2shot_seed0" and printed["splits"][0]["overshoot"] is not None
    r = cli("fewshot", src, "--percent", "25,50", "--out", tmp_path / "q", "--quiet")
    assert r.code == 0 and r.out == "" and r.err == ""
    assert (tmp_path / "q" / "percent_25_seed0.json").is_file() and (tmp_path / "q" / "percent_50_seed0.json").is_file()


def test_refuses_to_overwrite_then_overwrites_and_drops_stale_splits(cli, tmp_path, write_coco):
    src = write_coco(small_coco(), "coco.json")
    out = tmp_path / "splits"
    assert cli("fewshot", src, "--shots", "1,2", "--out", out, "--quiet").code == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    r = cli("fewshot", src, "--shots", "1,2", "--seeds", "1", "--out", out)
    assert r.code == 5  # other split names, but the folder's manifest would be replaced
    assert "1 output file(s) already exist (first: splits_manifest.json); pass --overwrite" in r.err
    r = cli("fewshot", src, "--shots", "1,2", "--out", out)
    assert r.code == 5
    assert "3 output file(s) already exist (first: instances_1shot_seed0.json); pass --overwrite" in r.err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    (out / "notes.txt").write_text("mine")
    r = cli("fewshot", src, "--shots", "1,3", "--seeds", "4", "--out", out, "--overwrite", "--quiet")
    assert r.code == 0, r.err
    # The old manifest's splits that this run does not make are removed; files it never listed stay.
    assert {p.name for p in out.iterdir()} == {
        "instances_1shot_seed4.json",
        "instances_3shot_seed4.json",
        "splits_manifest.json",
        "notes.txt",
    }


def test_same_arguments_give_byte_identical_files(cli, tmp_path, write_coco):
    src = write_coco(small_coco(), "coco.json")
    for out in ("a", "b"):
        assert (
            cli(
                "fewshot",
                src,
                "--shots",
                "1,3",
                "--seeds",
                "0-2",
                "--val-images",
                "2",
                "--out",
                tmp_path / out,
                "--quiet",
            ).code
            == 0
        )
    a = {p.name: p.read_bytes() for p in (tmp_path / "a").iterdir()}
    b = {p.name: p.read_bytes() for p in (tmp_path / "b").iterdir()}
    assert a == b and "val.json" in a


def test_short_class_warns_on_one_line(cli, tmp_path, write_coco):
    src = write_coco(small_coco(), "coco.json")
    r = cli("fewshot", src, "--shots", "5", "--out", tmp_path / "w", "--quiet")
    assert r.code == 0
    assert r.err.strip() == "warning: instances_5shot_seed0: 1 class(es) short of K=5 instances: traffic cone 4/5"
