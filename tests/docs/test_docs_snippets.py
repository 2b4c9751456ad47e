"""Every ```python block of docs/*.md runs, as written, in a folder laid out as the docs assume.

The folder (built once, copied per block so blocks cannot see each other's files) holds a tiny synthetic dataroot
`data/` (v1.0-synth), its conversion `conv/` (alias `out/`; --classes detection, --format both, quarter scale), a
10-shot split `splits/instances_10shot_seed0.json`, `dets.json` (detections made from the validation ground truth,
jittered boxes) and `boxes3d.json` (those lifted to 3D); a doc whose examples write one of these gets a copy without
it (WRITES). A few blocks name things a test cannot have (a real dataroot, a training run of minutes): the
replacements below say exactly what is swapped, and nothing else is.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest

DOCS = Path(__file__).resolve().parents[2] / "docs"
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)

# (doc, block index) -> [(text in the doc, text run instead)]
REPLACE: dict[tuple[str, int], list[tuple[str, str]]] = {
    ("reader.md", 0): [('"/data/nuscenes", "v1.0-trainval"', '"data", "v1.0-synth"')],
    ("detector.md", 0): [
        (
            "TrainConfig(epochs=40)",
            "TrainConfig(epochs=1, batch_size=4, min_steps_per_epoch=2, warmup_iters=2, val_max_images=4, threads=1,"
            " model=ModelConfig(image_max_side=96))",
        )
    ],
}
NEEDS = {"detector.md": "torch", "pose.md": "open3d"}  # the extra a doc's examples need
WRITES = {"fewshot.md": ("splits",), "lift.md": ("boxes3d.json",)}  # what a doc's examples write themselves
SKIP = {  # docs whose examples another test runs, on inputs it builds
    "pose.md": "runs in tests/pose/test_pose_docs.py, on a rendered RGB-D frame and its template",
}


def snippets() -> list:
    out = []
    for doc in sorted(DOCS.glob("*.md")):
        for i, code in enumerate(BLOCK.findall(doc.read_text())):
            out.append(pytest.param(doc.name, i, code, id=f"{doc.name}#{i}"))
    return out


@pytest.fixture(scope="session")
def doc_folder(tmp_path_factory) -> Path:
    import json

    from pointglip_data.convert import ConvertConfig, convert_dataset
    from pointglip_data.fewshot import FewshotConfig, make_splits, write_splits
    from pointglip_data.synth import SynthConfig, generate

    root = tmp_path_factory.mktemp("docs")
    generate(
        SynthConfig(scenes=2, samples_per_scene=2, sweeps=False, camera_images=False, objects_per_scene=30),
        root / "data",
    )
    convert_dataset(
        root / "data", "v1.0-synth", root / "conv", ConvertConfig(scale=0.25, classes="detection", format="both")
    )
    (root / "out").symlink_to("conv")
    fewshot = FewshotConfig(protocol="instances", shots=(10,), seeds=(0,), skip_empty_classes=True)
    write_splits(make_splits(root / "conv" / "coco_train.json", fewshot), root / "splits")
    val = json.loads((root / "conv" / "coco_val.json").read_text())
    rng = np.random.default_rng(0)
    dets = []
    for a in val["annotations"]:
        x, y, w, h = a["bbox"]
        jitter = rng.normal(0, 0.05, 4) * [w, h, w, h]
        box = [x + jitter[0], y + jitter[1], max(w + jitter[2], 1.0), max(h + jitter[3], 1.0)]
        dets.append({"image_id": a["image_id"], "category_id": a["category_id"], "bbox": box, "score": 0.5})
    (root / "dets.json").write_text(json.dumps(dets))
    from pointglip_data.lift import lift_dataset  # boxes3d.json: those detections lifted, for evaluate3d's example

    lift_dataset(root / "data", "v1.0-synth", root / "conv", root / "dets.json", root / "boxes3d.json", split="val")
    return root


def test_the_docs_have_python_examples():
    assert len(snippets()) >= 6
    for (doc, i), pairs in REPLACE.items():  # a replacement whose text left the docs is stale
        code = BLOCK.findall((DOCS / doc).read_text())[i]
        assert all(old in code for old, _ in pairs), f"{doc}#{i}: update REPLACE"


@pytest.mark.parametrize(("doc", "index", "code"), snippets())
def test_doc_snippet_runs(doc, index, code, doc_folder, tmp_path, monkeypatch):
    if doc in SKIP:
        pytest.skip(SKIP[doc])
    if doc in NEEDS:
        pytest.importorskip(NEEDS[doc], reason=f"docs/{doc} needs the {NEEDS[doc]} extra")
    for old, new in REPLACE.get((doc, index), []):
        code = code.replace(old, new)
    work = tmp_path / "work"
    shutil.copytree(doc_folder, work, symlinks=True, ignore=shutil.ignore_patterns(*WRITES.get(doc, ())))
    monkeypatch.chdir(work)
    exec(compile(code, f"docs/{doc}#{index}", "exec"), {"__name__": f"docs_{doc[:-3]}_{index}"})


def test_results_print_short_in_a_repl(doc_folder):
    from pointglip_data.fewshot import FewshotConfig, make_splits

    with pytest.warns(UserWarning):  # the tiny dataset is short of K for some classes
        result = make_splits(
            doc_folder / "conv" / "coco_train.json",
            FewshotConfig(protocol="instances", shots=(5, 10), seeds=(0,), skip_empty_classes=True),
        )
    text = repr(result)
    assert len(text) < 200 and "2 splits" in text and "instances_10shot_seed0" in text
    split = repr(result["instances_10shot_seed0"])
    assert len(split) < 120 and "images" in split and "annotations" in split
