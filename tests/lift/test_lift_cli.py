"""`pointglip lift` from the command line: the summary, --json, and bad input (one line, exit code, nothing written)."""

from __future__ import annotations

import json
import shutil

import pytest


def lift_args(data, out, *extra, dets=None, convert=None, root=None):
    return [
        "lift",
        root or data.root,
        "--version",
        data.version,
        "--convert",
        convert or data.convert,
        "--detections",
        dets or data.oracle,
        "--out",
        out,
        *extra,
    ]


def copy_convert_json(data, dst):
    """The JSON files of the convert folder (all lift reads), for tests that break them."""
    dst.mkdir()
    for p in data.convert.glob("*.json"):
        shutil.copy(p, dst / p.name)
    return dst


def test_cli_writes_results_and_prints_summary(cli, lift_data, tmp_path):
    out = tmp_path / "boxes3d.json"
    r = cli(*lift_args(lift_data, out, "--json"))
    assert r.code == 0, r.err
    summary = json.loads(r.out)
    assert summary["boxes"] == sum(len(v) for v in json.loads(out.read_text())["results"].values())
    r = cli(*lift_args(lift_data, out))
    assert r.code == 5 and "--overwrite" in r.err
    r = cli(*lift_args(lift_data, out, "--overwrite", "--no-ground", "--no-cluster", "--workers", "2"))
    assert r.code == 0, r.err
    assert "boxes per class" in r.out and "size priors" in r.out


def one_line_error(r, code, *needles):
    assert r.code == code, (r.code, r.err)
    lines = r.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.err
    assert "Traceback" not in r.err
    for n in needles:
        assert n in lines[0], lines[0]


def test_unknown_image_id(cli, lift_data, tmp_path):
    dets = json.loads(lift_data.oracle.read_text())
    dets[7]["image_id"] = 987654
    path = tmp_path / "dets.json"
    path.write_text(json.dumps(dets))
    out = tmp_path / "boxes3d.json"
    one_line_error(cli(*lift_args(lift_data, out, dets=path)), 4, f"{path}[7].image_id", "987654")
    assert not out.exists()


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda d: d.pop(3)["bbox"] and d[2].pop("bbox"), "[2].bbox: missing"),
        (lambda d: d[0].update(score="high"), "[0].score"),
        (lambda d: d[1].update(bbox=[0, 0, -3, 4]), "[1].bbox"),
        (lambda d: d[4].update(category_id=77), "[4].category_id"),
    ],
    ids=["missing-bbox", "string-score", "negative-size", "unknown-category"],
)
def test_malformed_detections(cli, lift_data, tmp_path, edit, needle):
    dets = json.loads(lift_data.oracle.read_text())
    edit(dets)
    path = tmp_path / "dets.json"
    path.write_text(json.dumps(dets))
    out = tmp_path / "boxes3d.json"
    one_line_error(cli(*lift_args(lift_data, out, dets=path)), 4, needle)
    assert not out.exists()


def test_convert_folder_of_another_dataroot(cli, lift_data, tiny_synth, tmp_path):
    out = tmp_path / "boxes3d.json"
    r = cli(*lift_args(lift_data, out, root=tiny_synth))
    one_line_error(r, 3, "manifest.json", "is not in")
    assert not out.exists()


def test_convert_folder_of_another_version(cli, lift_data, tmp_path):
    conv = copy_convert_json(lift_data, tmp_path / "conv")
    m = json.loads((conv / "manifest.json").read_text())
    m["input"]["version"] = "v1.0-trainval"
    (conv / "manifest.json").write_text(json.dumps(m))
    out = tmp_path / "boxes3d.json"
    one_line_error(cli(*lift_args(lift_data, out, convert=conv)), 3, "manifest.json", "input.version", "v1.0-trainval")
    assert not out.exists()


def test_convert_folder_with_other_settings(cli, lift_data, tmp_path):
    conv = copy_convert_json(lift_data, tmp_path / "conv")
    m = json.loads((conv / "manifest.json").read_text())
    m["settings"]["scale"] = 0.5  # the COCO images were made at 0.25
    (conv / "manifest.json").write_text(json.dumps(m))
    out = tmp_path / "boxes3d.json"
    one_line_error(cli(*lift_args(lift_data, out, convert=conv)), 3, "coco_", "settings differ")
    assert not out.exists()


def test_bad_options(cli, lift_data, tmp_path):
    out = tmp_path / "boxes3d.json"
    one_line_error(cli(*lift_args(lift_data, out, "--split", "nope")), 2, "--split nope")
    one_line_error(cli(*lift_args(lift_data, out, "--split", "train")), 2, "not --split train")
    one_line_error(cli(*lift_args(lift_data, out, "--method", "magic")), 2, "--method")
    bad = tmp_path / "p.json"
    bad.write_text(json.dumps({"car": [1, -2, 3]}))
    one_line_error(cli(*lift_args(lift_data, out, "--size-priors", bad)), 2, str(bad), "'car'")
    assert not out.exists()
    one_line_error(cli(*lift_args(lift_data, out, convert=tmp_path)), 2, "manifest.json")


def test_no_detection_gives_a_valid_file_without_boxes(cli, lift_data, tmp_path):
    # a detector that found nothing (an empty results list): every sample of the split, each with no box
    path = tmp_path / "dets.json"
    path.write_text("[]")
    out = tmp_path / "boxes3d.json"
    r = cli(*lift_args(lift_data, out, "--json", "--split", "val", dets=path))
    assert r.code == 0, r.err
    written = json.loads(out.read_text())["results"]
    assert written and all(v == [] for v in written.values())
    assert json.loads(r.out)["boxes"] == 0


# the same malformed detections file gives the same line in lift --detections and evaluate --results (one COCO
# layer); (edit of the oracle list, message after the file name)
RESULT_CASES = {
    "boolean category_id": (
        lambda d: d[1].update(category_id=True),
        "[1].category_id: True is a boolean, not a number",
    ),
    "boolean image_id": (lambda d: d[0].update(image_id=False), "[0].image_id: False is a boolean, not a number"),
    "NaN score": (lambda d: d[3].update(score=float("nan")), "[3].score: NaN is not a finite number"),
    "infinite box": (lambda d: d[2].update(bbox=[1, float("inf"), 3, 4]), "[2].bbox: y = inf is not a finite number"),
    "fractional image_id": (lambda d: d[4].update(image_id=2.5), "[4].image_id: 2.5 is not an integer"),
    "string score": (lambda d: d[0].update(score="0.5"), "[0].score: '0.5' is a string, not a number"),
    "negative height": (lambda d: d[1].update(bbox=[1, 1, 3, -4]), "[1].bbox: negative width or height (w=3, h=-4)"),
    "entry not an object": (lambda d: d.__setitem__(2, [1, 2]), "[2]: the entry is a list, not an object"),
}


@pytest.mark.parametrize("case", list(RESULT_CASES))
def test_lift_and_evaluate_give_the_same_line_for_malformed_detections(cli, lift_data, tmp_path, case):
    edit, message = RESULT_CASES[case]
    dets = json.loads(lift_data.oracle.read_text())
    edit(dets)
    path = tmp_path / "dets.json"
    path.write_text(json.dumps(dets))  # Python's json writes NaN and Infinity, as users' tools do
    out = tmp_path / "out"
    commands = {
        "lift": lift_args(lift_data, out / "boxes3d.json", dets=path),
        "evaluate": ["evaluate", "--gt", lift_data.convert / "coco_val.json", "--results", path, "--out", out],
    }
    for label, args in commands.items():
        r = cli(*args)
        assert r.code == 4 and r.err == f"error: {path}{message}\n", (label, r.code, r.err)
        assert not out.exists(), label


def test_integral_float_ids_are_accepted_as_in_evaluate(cli, lift_data, tmp_path):
    # format.md: results ids are integers, integral floats such as 3.0 accepted
    dets = json.loads(lift_data.oracle.read_text())
    for d in dets:
        d["image_id"] = float(d["image_id"])
        d["category_id"] = float(d["category_id"])
    path = tmp_path / "dets.json"
    path.write_text(json.dumps(dets))
    ref = tmp_path / "ref.json"
    assert cli(*lift_args(lift_data, ref, "--json")).code == 0
    r = cli(*lift_args(lift_data, tmp_path / "boxes3d.json", "--json", dets=path))
    assert r.code == 0, r.err
    assert json.loads((tmp_path / "boxes3d.json").read_text()) == json.loads(ref.read_text())


def test_a_category_without_a_name(cli, lift_data, tmp_path):
    conv = copy_convert_json(lift_data, tmp_path / "conv")
    coco = json.loads((conv / "coco_val.json").read_text())
    del coco["categories"][1]["name"]
    (conv / "coco_val.json").write_text(json.dumps(coco))
    out = tmp_path / "boxes3d.json"
    r = cli(*lift_args(lift_data, out, convert=conv))
    one_line_error(r, 4, f"{conv / 'coco_val.json'}: categories[1].name: missing")
    # the same file as a size-priors source
    r = cli(*lift_args(lift_data, out, "--size-priors", conv / "coco_val.json"))
    one_line_error(r, 4, f"{conv / 'coco_val.json'}: categories[1].name: missing")
    assert not out.exists()


def test_a_rerun_removes_what_a_killed_lift_left(cli, lift_data, tmp_path):
    out = tmp_path / "res" / "boxes3d.json"
    out.parent.mkdir()
    stale = out.parent / ".tmp-boxes3d.json.999-0.json"  # the name atomic writes use, from a SIGKILLed run
    stale.write_text('{"meta": ')
    other = out.parent / ".tmp-other.json.999-0.json"  # another output's: not lift's to remove
    other.write_text("{}")
    r = cli(*lift_args(lift_data, out, "-q"))
    assert r.code == 0, r.err
    assert not stale.exists() and other.exists() and out.is_file()


def test_nothing_is_created_before_the_inputs_are_checked(cli, lift_data, tmp_path):
    path = tmp_path / "dets.json"
    path.write_text("[1,")
    out = tmp_path / "new" / "deeper" / "boxes3d.json"
    one_line_error(cli(*lift_args(lift_data, out, dets=path)), 4, str(path), "malformed JSON")
    assert not (tmp_path / "new").exists()


def _scaled_detections(data, tmp_path, factor):
    dets = json.loads(data.oracle.read_text())
    for d in dets:
        d["bbox"] = [v * factor for v in d["bbox"]]
    path = tmp_path / "dets.json"
    path.write_text(json.dumps(dets))
    return path


def test_detections_made_at_another_image_size_are_refused(cli, lift_data, tmp_path):
    # boxes of the full-size images (4x) against the --scale 0.25 conversion: most would come from the prior alone
    path = _scaled_detections(lift_data, tmp_path, 4.0)
    out = tmp_path / "boxes3d.json"
    r = cli(*lift_args(lift_data, out, dets=path))
    one_line_error(r, 2, f"{path}: ", "boxes reach past their image", "at the conversion's --scale 0.25",
                   "made on images of another size")  # fmt: skip
    assert not out.exists()
    # boxes a little past the edge (rounding, a detector that does not clip) are fine
    assert cli(*lift_args(lift_data, out, "-q", dets=_scaled_detections(lift_data, tmp_path, 1.02))).code == 0


def test_boxes_wholly_outside_their_image_are_named(cli, lift_data, tmp_path):
    dets = json.loads(lift_data.oracle.read_text())
    image = next(im for im in lift_data.coco_val["images"] if im["id"] == dets[3]["image_id"])
    dets[3]["bbox"] = [image["width"] + 10, 5, 20, 20]
    path = tmp_path / "dets.json"
    path.write_text(json.dumps(dets))
    r = cli(*lift_args(lift_data, tmp_path / "boxes3d.json", "-q", dets=path))
    assert r.code == 0
    assert r.err == (
        f"warning: {path}: 1 of {len(dets)} boxes lie wholly outside their image (first: [3] on image "
        f"{image['id']}, {image['width']}x{image['height']} px); no lidar point can fall in them, so they are lifted "
        "from the size prior alone\n"
    )


def test_size_priors_matching_no_detected_class(cli, lift_data, tmp_path):
    priors = tmp_path / "priors.json"
    priors.write_text(json.dumps({"Car": [1.9, 4.6, 1.7], "Pedestrian": [0.7, 0.7, 1.8]}))
    out = tmp_path / "boxes3d.json"
    r = cli(*lift_args(lift_data, out, "--size-priors", priors))
    one_line_error(r, 2, f"{priors}: none of its classes ('Car', 'Pedestrian') is a detected class",
                   "names must match exactly ('Car' for 'car', 'Pedestrian' for 'pedestrian')")  # fmt: skip
    assert not out.exists()


def test_a_convert_folder_of_another_dataroot_with_the_same_tokens(cli, lift_data, tmp_path):
    # the same synthetic seed and layout of scenes, other objects: the same sample tokens, other boxes
    from pointglip_data.synth import SynthConfig, generate

    other = tmp_path / "other"
    generate(SynthConfig(scenes=2, samples_per_scene=3, camera_images=False, objects_per_scene=20, seed=3), other)
    out = tmp_path / "boxes3d.json"
    r = cli(*lift_args(lift_data, out, root=other))
    one_line_error(r, 3, "coco_", "sample_annotation_token", f"is not in {other}",
                   "the convert folder was made from another dataroot")  # fmt: skip
    assert not out.exists()
    # a copy of the dataroot it was made from: lifted, with a warning naming both places
    copy = tmp_path / "copy"
    shutil.copytree(lift_data.root, copy)
    r = cli(*lift_args(lift_data, out, "-q", root=copy))
    assert r.code == 0, r.err
    assert r.err.startswith(f"warning: {lift_data.convert / 'manifest.json'}: input.dataroot: the convert folder")


def test_the_same_problem_gets_the_same_exit_code_in_every_command(cli, lift_data, tmp_path):
    # a folder that is not a conversion: a bad argument (2) wherever a conversion folder is given
    token = lift_data.coco_val["images"][0]["sample_token"]
    not_conv = tmp_path / "not_a_conversion"
    not_conv.mkdir()
    out = tmp_path / "out"
    for label, args in {
        "lift": lift_args(lift_data, out / "b.json", convert=not_conv),
        "preview": ("preview", not_conv, "--sample", token, "--out", out / "p.png"),
    }.items():
        r = cli(*args)
        assert r.code == 2 and r.err.startswith(f"error: {not_conv / 'manifest.json'}: "), (label, r.err)
    # a malformed coco_train.json of a conversion: a malformed COCO file (4) in every command that reads it
    conv = tmp_path / "conv"
    shutil.copytree(lift_data.convert, conv)
    bad = conv / "coco_train.json"
    coco = json.loads(bad.read_text())
    coco["annotations"][0]["bbox"] = [1, 2, 3]
    bad.write_text(json.dumps(coco))
    message = f"error: {bad}: annotations[0].bbox: 3 values, expected 4 [x, y, w, h]\n"
    train_token = coco["images"][0]["sample_token"]
    for label, args in {
        "lift": lift_args(lift_data, out / "b.json", convert=conv),
        "preview": ("preview", conv, "--sample", train_token, "--out", out / "p.png"),
        "fewshot": ("fewshot", bad, "--out", out / "splits", "--shots", "1"),
        "evaluate": ("evaluate", "--gt", bad, "--results", lift_data.oracle, "--out", out / "report"),
    }.items():
        r = cli(*args)
        assert (r.code, r.err) == (4, message), label
    assert not out.exists()


def test_an_empty_detections_file_without_split_names_the_file(cli, lift_data, tmp_path):
    path = tmp_path / "dets.json"
    path.write_text("[]")
    r = cli(*lift_args(lift_data, tmp_path / "boxes3d.json", dets=path))
    one_line_error(r, 2, f"{path}: the detections file is empty; give --split")
