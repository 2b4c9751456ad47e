"""The synthetic dataset: determinism, realism checks, side files, CLI."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from helpers import assert_one_line_error

from pointglip_data.nuscenes import open_dataset
from pointglip_data.synth import SynthConfig, generate
from pointglip_data.synth.categories import CATEGORIES


def tree_digest(root):
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def test_same_arguments_give_identical_bytes(tmp_path):
    cfg = SynthConfig(scenes=2, samples_per_scene=2, sweeps=False, objects_per_scene=25)
    generate(cfg, tmp_path / "a")
    generate(cfg, tmp_path / "b", workers=2)
    assert tree_digest(tmp_path / "a") == tree_digest(tmp_path / "b")
    generate(SynthConfig(scenes=2, samples_per_scene=2, sweeps=False, objects_per_scene=25, seed=1), tmp_path / "c")
    assert tree_digest(tmp_path / "a") != tree_digest(tmp_path / "c")


def test_default_dataset_covers_every_category(tmp_path):
    # the default size (2 scenes x 10 keyframes) shows every one of the 23 categories, rare ones rarely
    summary = generate(SynthConfig(sweeps=False, camera_images=False), tmp_path)
    assert set(summary["categories"]) == {c.name for c in CATEGORIES}
    counts = summary["categories"]
    assert counts["vehicle.car"] > 5 * counts["vehicle.emergency.ambulance"]


def test_lidar_looks_like_hdl32(tiny_synth):
    reader = open_dataset(tiny_synth, "v1.0-synth")
    kf = reader.keyframe(reader.sample_tokens[0])
    pts = reader.load_lidar(kf.lidar)
    r = np.linalg.norm(pts[:, :3], axis=1)
    returns = r > 0
    assert 0.6 < returns.mean() < 1.0
    el = np.degrees(np.arcsin(pts[returns, 2] / r[returns]))
    assert -31.5 < el.min() and el.max() < 11.5
    assert r.max() <= 100.5
    # the lowest rings hit the ego's roof, as in real sweeps
    assert np.median(r[(pts[:, 4] == 0) & returns]) < 2.0


def test_annotations_and_visibility_side_file(tiny_synth):
    reader = open_dataset(tiny_synth, "v1.0-synth")
    vis = pq.read_table(tiny_synth / "synthetic" / "visibility.parquet").to_pydict()
    ann_tokens = set(reader.tables["sample_annotation"]["token"].astype(str))
    assert set(vis["sample_annotation_token"]) == ann_tokens
    assert len(vis["camera"]) == 6 * len(ann_tokens)
    frac = np.array(vis["visible_fraction"])
    assert ((frac >= 0) & (frac <= 1)).all() and (frac > 0.9).any() and ((frac > 0) & (frac < 0.5)).any()
    splits = json.loads((tiny_synth / "synthetic" / "splits.json").read_text())
    assert splits == {"train": ["synth-0001"], "val": []}
    # instances persist: prev/next chains link an instance's annotations across keyframes
    ann = reader.tables["sample_annotation"]
    linked = (ann["next"] != b"").sum()
    assert linked > 0


def test_cli_synth_and_errors(cli, tmp_path):
    out = tmp_path / "d"
    r = cli(
        "synth", "--out", out, "--scenes", 1, "--samples-per-scene", 1, "--no-sweeps", "--no-camera-images", "--json"
    )
    assert r.code == 0, r.err
    assert json.loads(r.out)["keyframes"] == 1
    r = cli("synth", "--out", out, "--scenes", 1, "--samples-per-scene", 1)
    assert r.code == 5 and "--overwrite" in r.err and "Traceback" not in r.err
    r = cli("synth", "--out", tmp_path / "e", "--scenes", 0)
    assert r.code == 2 and "--scenes must be >= 1" in r.err


@pytest.mark.parametrize("cmd", [["--help"], ["synth", "--help"], ["info", "--help"]])
def test_help(cli, cmd):
    r = cli(*cmd)
    assert r.code == 0 and "Usage" in r.out


def test_every_class_is_in_train_and_val(tmp_path):
    from pointglip_data.synth.generate import coverage_categories

    for scenes in (2, 5, 10, 11):
        cfg = SynthConfig(scenes=scenes)
        names = [{c.name for c in coverage_categories(cfg, i)} for i in range(scenes)]
        n_val = cfg.num_val_scenes
        all_names = {c.name for c in CATEGORIES}
        assert set().union(*names[: scenes - n_val]) == all_names
        assert set().union(*names[scenes - n_val :]) == all_names


@pytest.mark.parametrize(
    "args, message",
    [
        (("--samples-per-scene", 100000), "--samples-per-scene 100000 is more than the 400 allowed"),
        (("--scenes", 100000), "--scenes 100000 is more than the 1000 allowed"),
        (("--objects", 1000000), "--objects 1000000 is more than the 2000 allowed"),
        (("--scenes", 1000, "--samples-per-scene", 400), "400000 keyframes, more than the 50000 allowed"),
        (("--version", "../escape"), "--version '../escape': the table folder's name must be one plain name"),
        (("--version", "a/b"), "--version 'a/b'"),
        (("--version", ".."), "--version '..'"),
        (("--version", ""), "--version ''"),
    ],
)
def test_cli_synth_refuses_what_cannot_finish_or_escapes_out(cli, tmp_path, args, message):
    # checked before anything is written: the run would take days, or write tables outside --out
    out = tmp_path / "sub" / "d"
    r = cli("synth", "--out", out, *args)
    assert_one_line_error(r, 2, message)
    assert not (tmp_path / "sub").exists() and not (tmp_path / "escape").exists()
