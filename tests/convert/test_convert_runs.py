"""convert as a tool: resume after kill -9 with identical bytes, overwrite, workers, bad input, preview, CLI."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import CONVERT_PAUSED, assert_one_line_error, wait_for

from pointglip_data.convert import ConvertConfig, convert_dataset
from pointglip_data.synth import SynthConfig, generate

ARGS = ["-v", "v1.0-synth", "--split", "all", "--scale", "0.25", "--format", "both"]


def digest_tree(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def eight_keyframes(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("eight")
    generate(SynthConfig(scenes=1, samples_per_scene=8, sweeps=False, camera_images=False, objects_per_scene=30), root)
    return root


def test_kill_9_then_rerun_gives_identical_bytes(eight_keyframes, tmp_path):
    clean, killed = tmp_path / "clean", tmp_path / "killed"
    cmd = [sys.executable, "-m", "pointglip_data", "convert", str(eight_keyframes), *ARGS, "--quiet"]
    subprocess.run([*cmd, "--out", str(clean)], check=True, timeout=600)
    hold, records = tmp_path / "hold", killed / ".work" / "records"
    hold.mkdir()
    # every writer holds after its first record, so the kill lands midway for certain
    paused = [sys.executable, "-c", CONVERT_PAUSED, str(hold), *cmd[3:], "--out", str(killed)]
    proc = subprocess.Popen(paused, start_new_session=True)
    wait_for(hold / "paused", proc)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (killed / "manifest.json").exists()
    done_before = len(list(records.iterdir()))
    assert 1 <= done_before < 8
    subprocess.run([*cmd, "--out", str(killed)], check=True, timeout=600)
    assert digest_tree(clean) == digest_tree(killed)


def test_rerun_skips_finished_keyframes_and_settings_must_match(eight_keyframes, tmp_path, cli):
    out = tmp_path / "o"
    cfg = ConvertConfig(scale=0.25, format="sparse")
    convert_dataset(eight_keyframes, "v1.0-synth", out, cfg, splits=["all"])
    before = digest_tree(out)
    seen = []
    convert_dataset(
        eight_keyframes, "v1.0-synth", out, cfg, splits=["all"], on_start=lambda total, done: seen.append((total, done))
    )
    assert seen == [(8, 8)] and digest_tree(out) == before
    r = cli(
        "convert",
        eight_keyframes,
        "-v",
        "v1.0-synth",
        "--split",
        "all",
        "--scale",
        "0.5",
        "--format",
        "sparse",
        "--out",
        out,
    )
    assert r.code == 5 and "other settings (scale)" in r.err and "--overwrite" in r.err
    r = cli(
        "convert",
        eight_keyframes,
        "-v",
        "v1.0-synth",
        "--split",
        "all",
        "--scale",
        "0.5",
        "--format",
        "sparse",
        "--out",
        out,
        "--overwrite",
        "--quiet",
    )
    assert r.code == 0, r.err


def test_workers_give_the_same_bytes(tiny_synth, tmp_path):
    cfg = ConvertConfig(scale=0.25)
    convert_dataset(tiny_synth, "v1.0-synth", tmp_path / "a", cfg, splits=["all"])
    convert_dataset(tiny_synth, "v1.0-synth", tmp_path / "b", cfg, splits=["all"], workers=2)
    a, b = digest_tree(tmp_path / "a"), digest_tree(tmp_path / "b")
    a.pop(".work/settings.json"), b.pop(".work/settings.json")
    assert a == b


def test_one_process_writing_while_it_computes_gives_the_same_bytes_in_order(eight_keyframes, tmp_path):
    """A one-process run with a write thread writes keyframe i while it computes i + 1: the same files as one
    keyframe at a time, keyframes finished in order, and a keyframe that fails in between reported in its place."""
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(eight_keyframes, broken)
    lidar = sorted((broken / "samples" / "LIDAR_TOP").glob("*.pcd.bin"))[3]
    lidar.unlink()
    cfg = ConvertConfig(scale=0.25, format="both")
    trees, orders = {}, {}
    for root in (eight_keyframes, broken):
        for thread in (False, True):
            seen: list[tuple[str, str]] = []
            out = tmp_path / f"{root.name}-{thread}"
            convert_dataset(
                root, "v1.0-synth", out, cfg, splits=["all"], keep_going=True, write_thread=thread,
                on_keyframe=lambda token, status, seen=seen: seen.append((token, status)),
            )  # fmt: skip
            trees[root.name, thread] = digest_tree(out)
            orders[root.name, thread] = seen
    for root in (eight_keyframes, broken):
        assert trees[root.name, False] == trees[root.name, True]
        assert orders[root.name, False] == orders[root.name, True]
    statuses = [status for _, status in orders["broken", True]]
    assert statuses == ["done"] * 3 + ["failed"] + ["done"] * 4
    assert [t for t, _ in orders["broken", True]] == [t for t, _ in orders[eight_keyframes.name, True]]


def test_a_keyframe_with_incomplete_tables_fails_alone_in_every_run_mode(eight_keyframes, tmp_path):
    """A sample with no keyframe sample_data for a camera fails in its place under --keep-going, however the run
    is scheduled (one keyframe at a time, the write thread, worker processes), and stops a run without it."""
    import shutil

    from pointglip_data.errors import DatasetFormatError

    root = tmp_path / "data"
    shutil.copytree(eight_keyframes, root)
    tables = root / "v1.0-synth"
    victim = sorted(json.loads((tables / "sample.json").read_text()), key=lambda r: r["timestamp"])[2]["token"]
    rows = json.loads((tables / "sample_data.json").read_text())
    for r in rows:
        if r["sample_token"] == victim and r["is_key_frame"] and "/CAM_FRONT/" in r["filename"]:
            r["is_key_frame"] = False
    (tables / "sample_data.json").write_text(json.dumps(rows))
    cfg = ConvertConfig(scale=0.25)
    modes = {"sequential": {"write_thread": False}, "thread": {"write_thread": True}, "workers": {"workers": 2}}
    failures = {}
    for name, kw in modes.items():
        m = convert_dataset(root, "v1.0-synth", tmp_path / name, cfg, splits=["all"], keep_going=True, **kw)
        statuses = {t: k["status"] for t, k in m["keyframes"].items()}
        assert [t for t, st in statuses.items() if st != "done"] == [victim], name
        failures[name] = m["keyframes"][victim]
        with pytest.raises(DatasetFormatError, match="no keyframe sample_data for CAM_FRONT"):
            convert_dataset(root, "v1.0-synth", tmp_path / f"{name}-stop", cfg, splits=["all"], **kw)
    assert failures["thread"] == failures["sequential"] == failures["workers"]


def one_line(r, code, *needles):
    """The README's one-line error (tests/helpers.py), holding every one of `needles`."""
    line = assert_one_line_error(r, code)
    for n in needles:
        assert n in line, (n, line)


def test_missing_lidar_file_names_keyframe_and_file(synth_copy, tmp_path, cli):
    lidar = sorted((synth_copy / "samples" / "LIDAR_TOP").glob("*.pcd.bin"))[0]
    lidar.unlink()
    out = tmp_path / "o"
    r = cli("convert", synth_copy, *ARGS, "--out", out)
    one_line(r, 3, lidar.name, "lidar file is missing", "sample ")
    assert not (out / "manifest.json").exists() and not list(out.glob("coco_*.json"))
    r = cli("convert", synth_copy, *ARGS, "--out", out, "--keep-going", "--quiet")
    assert r.code == 1
    manifest = json.loads((out / "manifest.json").read_text())
    failed = [k for k in manifest["keyframes"].values() if k["status"] == "failed"]
    assert len(failed) == 1 and "lidar file is missing" in failed[0]["error"]
    assert manifest["counts"]["all"]["keyframes"] == 1


def test_empty_sweep(synth_copy, tmp_path, cli):
    lidar = sorted((synth_copy / "samples" / "LIDAR_TOP").glob("*.pcd.bin"))[0]
    lidar.write_bytes(b"")
    one_line(cli("convert", synth_copy, *ARGS, "--out", tmp_path / "o"), 3, lidar.name, "empty lidar sweep")


def test_missing_camera_image_with_camera_images(synth_copy, tmp_path, cli):
    one_line(
        cli("convert", synth_copy, *ARGS, "--camera-images", "--out", tmp_path / "o"),
        3,
        "camera image is missing",
        "sample ",
    )


def test_box_with_nan_and_camera_without_calibration(synth_copy, tmp_path, cli):
    path = synth_copy / "v1.0-synth" / "sample_annotation.json"
    recs = json.loads(path.read_text())
    recs[0]["size"][0] = float("nan")
    path.write_text(json.dumps(recs))
    one_line(cli("convert", synth_copy, *ARGS, "--out", tmp_path / "o"), 3, recs[0]["token"], "non-finite")
    recs[0]["size"][0] = 1.0
    path.write_text(json.dumps(recs))
    path = synth_copy / "v1.0-synth" / "calibrated_sensor.json"
    cs = json.loads(path.read_text())
    cam = next(c for c in cs if c["camera_intrinsic"])
    cam["camera_intrinsic"] = []
    path.write_text(json.dumps(cs))
    one_line(
        cli("convert", synth_copy, *ARGS, "--out", tmp_path / "o2"), 3, cam["token"], "camera with no camera_intrinsic"
    )


def test_unwritable_output(tiny_synth, tmp_path, cli):
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    one_line(cli("convert", tiny_synth, *ARGS, "--out", blocked / "sub"), 5, "cannot create output folder")
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "x.txt").write_text("mine")
    one_line(cli("convert", tiny_synth, *ARGS, "--out", busy), 5, "not empty")


def test_class_mapping_file(tiny_synth, tmp_path, cli):
    good = tmp_path / "map.json"
    good.write_text(
        json.dumps(
            {"vehicle.car": "vehicle", "vehicle.truck": "vehicle", "human.pedestrian.adult": "person", "animal": None}
        )
    )
    r = cli("convert", tiny_synth, *ARGS, "--classes", good, "--out", tmp_path / "o", "--quiet")
    assert r.code == 0, r.err
    coco = json.loads((tmp_path / "o" / "coco_all.json").read_text())
    assert [c["name"] for c in coco["categories"]] == ["vehicle", "person"]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"vehicle.spaceship": "ufo"}))
    one_line(
        cli("convert", tiny_synth, *ARGS, "--classes", bad, "--out", tmp_path / "o2"),
        2,
        "bad.json",
        "vehicle.spaceship",
    )
    assert not (tmp_path / "o2").exists()


def test_bad_options(tiny_synth, tmp_path, cli):
    one_line(cli("convert", tiny_synth, "-v", "v1.0-synth", "--scale", "2", "--out", tmp_path / "o"), 2, "--scale")
    one_line(
        cli("convert", tiny_synth, "-v", "v1.0-synth", "--split", "nope", "--out", tmp_path / "o"),
        2,
        "unknown split 'nope'",
    )


def test_preview_and_help(converted, tmp_path, cli):
    out, manifest = converted
    token = next(iter(manifest["keyframes"]))
    r = cli("preview", out, "--sample", token, "--out", tmp_path / "p.png")
    assert r.code == 0, r.err
    import cv2

    img = cv2.imread(str(tmp_path / "p.png"))
    assert img.shape[0] > 200 and img.shape[1] > 1000
    one_line(cli("preview", out, "--sample", "f" * 32, "--out", tmp_path / "q.png"), 2, "no converted keyframe")
    for cmd in (["convert", "--help"], ["preview", "--help"]):
        r = cli(*cmd)
        assert r.code == 0 and "Usage" in r.out


def test_real_fixture_converts(real_fixture, tmp_path):
    manifest = convert_dataset(real_fixture, "v1.0-mini", tmp_path / "o", ConvertConfig(scale=0.5))
    assert set(manifest["counts"]) == {"mini_train", "mini_val"}
    assert manifest["counts"]["mini_train"]["annotations"] > 20
    assert manifest["culling"]["score"] is None
