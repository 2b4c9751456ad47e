"""An interrupt at the moment lift, track or import puts its output in place leaves the output absent (or the old
one whole), exits 130 with one line, and leaves no temporary; what a SIGKILL leaves (temporaries of a dead
process) is removed by the rerun. The interrupt is injected at the write, not raced against the clock."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from pointglip_data.cli.main import main
from pointglip_data.importers import writer as import_writer
from pointglip_data.io import atomic

pytestmark = pytest.mark.slow
SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "fixtures"


def _interrupt_replace_onto(monkeypatch, name: str) -> None:
    """KeyboardInterrupt when a temporary is renamed onto a file called `name` (the last step of its write)."""
    real = atomic.os.replace

    def replace(src, dst, *a, **kw):
        if Path(dst).name == name:
            raise KeyboardInterrupt
        return real(src, dst, *a, **kw)

    monkeypatch.setattr(atomic.os, "replace", replace)


def _dead_pid() -> int:
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


@pytest.fixture(scope="module")
def lifted(tmp_path_factory) -> tuple[Path, Path, Path]:
    """(dataroot, convert folder, oracle detections) of a small synthetic dataset."""
    root = tmp_path_factory.mktemp("interrupt")
    data, conv = root / "data", root / "conv"
    flags = ("--scenes", "2", "--samples-per-scene", "3", "--no-sweeps", "--no-camera-images", "-q")
    assert main(["synth", "--out", str(data), *flags]) == 0
    assert main(["convert", str(data), "--out", str(conv), "--scale", "0.25", "--classes", "detection", "-q"]) == 0
    coco = json.loads((conv / "coco_val.json").read_text())
    dets = [{**{k: a[k] for k in ("image_id", "category_id", "bbox")}, "score": 1.0} for a in coco["annotations"]]
    (root / "dets.json").write_text(json.dumps(dets))
    return data, conv, root / "dets.json"


def test_lift_then_track_interrupted_at_the_write(lifted, tmp_path, monkeypatch, capfd):
    data, conv, dets = lifted
    out = tmp_path / "boxes3d.json"
    lift = ["lift", str(data), "--convert", str(conv), "--detections", str(dets), "--out", str(out), "-q"]
    with monkeypatch.context() as m:
        _interrupt_replace_onto(m, out.name)
        assert main(lift) == 130
    assert capfd.readouterr().err.strip().splitlines()[-1] == "error: interrupted"
    assert list(tmp_path.iterdir()) == []  # absent, and no temporary beside it
    stale = tmp_path / f".tmp-{out.name}.{_dead_pid()}-0.json"  # what a SIGKILL mid-write leaves
    stale.write_text("{")
    assert main(lift) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]

    tracks, refined = tmp_path / "tracks.json", tmp_path / "refined.json"
    track = ["track", str(data), "--detections", str(out), "--out", str(tracks), "--write-detections", str(refined)]
    for name in (refined.name, tracks.name):  # the refined file is written first, the tracks last
        with monkeypatch.context() as m:
            _interrupt_replace_onto(m, name)
            assert main([*track, "-q"]) == 130
        assert sorted(p.name for p in tmp_path.iterdir()) in ([out.name], [out.name, refined.name])
        assert not tracks.exists() and not list(tmp_path.glob(".tmp-*"))
    (tmp_path / f".tmp-{tracks.name}.{_dead_pid()}-0.json").write_text("{")
    assert main([*track, "--overwrite", "-q"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([out.name, tracks.name, refined.name])
    assert json.loads(tracks.read_text())["results"]


@pytest.mark.skipif(not (SHARED / "kitti-real").is_dir(), reason=f"KITTI fixture not found at {SHARED / 'kitti-real'}")
def test_import_interrupted_at_the_rename_and_leftovers_of_a_killed_one(tmp_path, monkeypatch):
    out = tmp_path / "kitti"
    args = ["import", "kitti", str(SHARED / "kitti-real"), "--out", str(out), "-q"]

    def interrupted(tmp: Path, target: Path) -> None:
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        m.setattr(import_writer, "_replace", interrupted)
        assert main(args) == 130
    assert list(tmp_path.iterdir()) == []
    assert main(args) == 0
    before = sorted(str(p.relative_to(out)) for p in out.rglob("*"))
    with monkeypatch.context() as m:  # a replacement interrupted: the old import stays whole
        m.setattr(import_writer, "_replace", interrupted)
        assert main([*args, "--overwrite"]) == 130
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*")) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kitti"]
    pid = _dead_pid()  # what a SIGKILL leaves: the temporary folder, an older import moved aside
    for kind in ("importing", "replaced"):
        shutil.copytree(out, tmp_path / f".kitti.{kind}-{pid}")
    assert main([*args, "--overwrite"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kitti"]
