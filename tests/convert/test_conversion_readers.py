"""A conversion's own files, broken: the same missing, truncated, random or camera-less sparse file, depth PNG or
rendering gives one line naming that file, exit 2 and nothing written, in every command that reads it (preview,
detect with the depth-blob and built-in backends, train) and in the library readers."""

from __future__ import annotations

import importlib.util
import json
import shutil

import numpy as np
import pytest
from helpers import assert_one_line_error

from pointglip_data.convert.sparse import encode_sparse, load_sparse, read_meta, render_sparse, sparse_view
from pointglip_data.errors import UsageError

HAS_DETECTOR = all(importlib.util.find_spec(m) is not None for m in ("torch", "cv2"))
CAMERA = "CAM_FRONT"
NOISE = np.random.default_rng(5).bytes(6000)


def _npz(**arrays) -> bytes:
    import io

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _without_camera(good: bytes, tmp) -> bytes:
    path = tmp / "whole.npz"
    path.write_bytes(good)
    meta = read_meta(path)
    views = [v for c, v in load_sparse(path).items() if c != CAMERA]
    return encode_sparse(views, meta["size_x"], meta["size_y"], meta["splat"], meta.get("rendering"))


def _damaged(good: bytes, tmp) -> bytes:
    """Bytes of a camera's member flipped: the zip directory and meta still read, the member does not."""
    at = int(len(good) * 0.6)
    return good[:at] + bytes(b ^ 0x5A for b in good[at : at + 16]) + good[at + 16 :]


# name -> (new bytes of the keyframe's sparse file from the good ones (None: delete it), message after "<file>: ")
SPARSE_CASES = {
    "missing": (lambda good, tmp: None, "sparse depth file not found"),  # detect, train: among the missing images
    "empty": (lambda good, tmp: b"", "not a sparse depth file (not an .npz archive"),
    "truncated": (lambda good, tmp: good[: len(good) // 2], "not a readable sparse depth file (damaged or truncated"),
    "a damaged member": (_damaged, "not a readable sparse depth file (damaged: BadZipFile: Bad CRC-32"),
    "random bytes": (lambda good, tmp: NOISE, "not a sparse depth file (not an .npz archive"),
    "without the camera": (_without_camera, f"no camera {CAMERA} in this sparse depth file (it holds CAM_BACK"),
    "an npz without meta": (lambda good, tmp: _npz(x=np.arange(3)), "not a sparse depth file (no 'meta' member)"),
    "pickled meta": (
        lambda good, tmp: _npz(meta=np.array([{"format": 1}], dtype=object)),
        "meta: not a JSON record (Object arrays cannot be loaded",
    ),
    "meta of another format": (
        lambda good, tmp: _npz(meta=np.frombuffer(json.dumps({"format": "other/1"}).encode(), np.uint8)),
        "meta.format: 'other/1' is not 'pointglip-sparse-depth/2'",
    ),
}

# a rendering (file_name) or 16-bit depth PNG (depth_file), broken
PNG_CASES = {
    "missing": lambda good: None,
    "empty": lambda good: b"",
    "truncated": lambda good: good[: len(good) // 2],
    "random bytes": lambda good: NOISE,
}


@pytest.fixture(scope="module")
def conversions(converted, tmp_path_factory):
    """The shared conversion (PNG and sparse) read three ways: through its renderings (as written), through its
    depth PNGs (COCO images without file_name, as --renderings none writes) and through its sparse files (without
    file_name and depth_file, as --format sparse writes)."""
    out, manifest = converted
    base = tmp_path_factory.mktemp("readers")
    made = {}
    for kind, drop in (("png", ()), ("depth", ("file_name",)), ("sparse", ("file_name", "depth_file"))):
        dst = base / kind
        shutil.copytree(out, dst)
        coco = json.loads((dst / "coco_all.json").read_text())
        coco["images"] = [{k: v for k, v in im.items() if k not in drop} for im in coco["images"]]
        (dst / "coco_all.json").write_text(json.dumps(coco))
        made[kind] = dst
    token = next(iter(manifest["keyframes"]))
    return made, token


@pytest.fixture(scope="module")
def checkpoint(conversions, tmp_path_factory):
    """A built-in run trained for one short epoch on the intact sparse conversion (for detect --checkpoint)."""
    from pointglip_data.cli.main import main

    made, _ = conversions
    run = tmp_path_factory.mktemp("run") / "run"
    coco = made["sparse"] / "coco_all.json"
    args = ["train", "--train", coco, "--val", coco, "--out", run, *TINY_TRAIN, "-q"]
    assert main([str(a) for a in args]) == 0
    return run / "best.pt"


TINY_TRAIN = ("--epochs", "1", "--threads", "1", "--image-size", "64", "--batch", "4", "--val-max-images", "0")


def _commands(folder, token, out, checkpoint=None):
    coco = folder / "coco_all.json"
    yield "preview", ("preview", folder, "--sample", token, "--out", out / "p.png", "--no-camera")
    if HAS_DETECTOR:
        yield "detect depth-blob", ("detect", "--images", coco, "--backend", "depth-blob", "--out", out / "d.json")
        if checkpoint is not None:
            yield (
                "detect builtin",
                ("detect", "--images", coco, "--checkpoint", checkpoint, "--threads", "1", "--out", out / "d.json"),
            )
            yield "train", ("train", "--train", coco, "--val", coco, "--out", out / "run", *TINY_TRAIN)


def _break(path, content) -> None:
    if content is None:
        path.unlink()
    else:
        path.write_bytes(content)


def _check_all(cli, folder, token, broken, message, tmp_path, checkpoint=None, skip=()) -> list[str]:
    ran = []
    for label, args in _commands(folder, token, tmp_path / "out", checkpoint):
        if label in skip:
            continue
        r = cli(*args)
        if label == "train":  # a member that fails to decode is met during the run, after the plan line
            r.err = "".join(ln for ln in r.err.splitlines(keepends=True) if not ln.startswith("plan: "))
        line = assert_one_line_error(r, UsageError.exit_code, str(broken), warnings_allowed=True)
        if message is not None and (label == "preview" or "missing" not in line):
            assert f"{broken}: {message}" in line, (label, line)
        assert not (tmp_path / "out").exists(), label
        ran.append(label)
    return ran


@pytest.mark.parametrize("case", list(SPARSE_CASES))
def test_a_broken_sparse_file_gives_one_line_in_every_reader(cli, conversions, tmp_path, case):
    made, token = conversions
    make, message = SPARSE_CASES[case]
    npz = made["sparse"] / "sparse" / f"{token}.npz"
    good = npz.read_bytes()
    try:
        _break(npz, make(good, tmp_path))
        ran = _check_all(cli, made["sparse"], token, npz, message, tmp_path)
        assert len(ran) == (2 if HAS_DETECTOR else 1)
        readers = [lambda p: sparse_view(p, CAMERA), lambda p: render_sparse(p, CAMERA)]
        if case != "without the camera":
            readers.append(load_sparse)
        if case not in ("without the camera", "a damaged member"):
            readers.append(read_meta)
        for read in readers:  # the library readers say the same
            with pytest.raises(UsageError) as exc:
                read(npz)
            assert str(exc.value).startswith(f"{npz}: {message}")
    finally:
        npz.write_bytes(good)


@pytest.mark.slow
@pytest.mark.skipif(not HAS_DETECTOR, reason="needs the detector extra")
@pytest.mark.parametrize("case", ["missing", "truncated", "without the camera", "pickled meta", "a damaged member"])
def test_a_broken_sparse_file_in_training_and_the_builtin_detector(cli, conversions, checkpoint, tmp_path, case):
    made, token = conversions
    make, message = SPARSE_CASES[case]
    npz = made["sparse"] / "sparse" / f"{token}.npz"
    good = npz.read_bytes()
    try:
        _break(npz, make(good, tmp_path))
        ran = _check_all(cli, made["sparse"], token, npz, message, tmp_path, checkpoint)
        assert ran == ["preview", "detect depth-blob", "detect builtin", "train"]
    finally:
        npz.write_bytes(good)


@pytest.mark.parametrize("kind", ["png", "depth"])
@pytest.mark.parametrize("case", list(PNG_CASES))
def test_a_broken_rendering_or_depth_png_gives_one_line(cli, conversions, tmp_path, kind, case):
    made, token = conversions
    folder = made[kind]
    coco = json.loads((folder / "coco_all.json").read_text())
    image = next(im for im in coco["images"] if im["sample_token"] == token and im["camera"] == CAMERA)
    png = folder / image["file_name" if kind == "png" else "depth_file"]
    good = png.read_bytes()
    try:
        _break(png, PNG_CASES[case](good))
        # depth-blob reads the depth PNG where there is one, not the rendering
        skip = ("detect depth-blob",) if kind == "png" else ()
        ran = _check_all(cli, folder, token, png, None, tmp_path, skip=skip)
        assert len(ran) == (2 if HAS_DETECTOR and not skip else 1)
    finally:
        png.write_bytes(good)


def test_preview_of_a_folder_that_is_not_a_conversion(cli, conversions, tmp_path):
    # the same exit code as lift's --convert: a bad argument (2); a malformed COCO file of the conversion: 4
    made, token = conversions
    r = cli("preview", tmp_path, "--sample", token, "--out", tmp_path / "p.png")
    assert_one_line_error(r, 2, f"{tmp_path / 'manifest.json'}: conversion manifest")
    (tmp_path / "manifest.json").write_text(json.dumps({"files": {}}))
    assert_one_line_error(cli("preview", tmp_path, "--out", tmp_path / "p.png"), 2, "not a convert manifest")
    folder = tmp_path / "conv"
    shutil.copytree(made["png"], folder)
    coco = json.loads((folder / "coco_all.json").read_text())
    coco["annotations"][0]["category_id"] = True
    (folder / "coco_all.json").write_text(json.dumps(coco))
    r = cli("preview", folder, "--sample", token, "--out", tmp_path / "p.png")
    assert_one_line_error(r, 4, "annotations[0].category_id: True is a boolean, not a number")
    assert not (tmp_path / "p.png").exists()


def test_no_opencv_warning_line_on_the_real_stderr(conversions, tmp_path):
    # OpenCV writes its own warnings to file descriptor 2, past capsys: run the CLI as a user does
    import subprocess
    import sys

    made, token = conversions
    folder = tmp_path / "conv"
    shutil.copytree(made["png"], folder)
    png = next((folder / "images" / CAMERA).glob("*.png"))
    png.write_bytes(png.read_bytes()[:300])
    token = png.stem
    cmd = [sys.executable, "-m", "pointglip_data", "preview", folder, "--sample", token, "--out", tmp_path / "p.png"]
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr == f"error: {png}: not a readable image (a rendering convert writes)\n"
