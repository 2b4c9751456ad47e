"""Fine-tuning a Hugging Face Grounding DINO: labels, the model's own loss, schedule, determinism, resume, freezing,
prompt tuning, the run folder and bad input, with tiny random models built from configs (nothing is downloaded)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from pointglip_data.detector.data import load_coco  # noqa: E402
from pointglip_data.detector.finetune import inputs as fin  # noqa: E402
from pointglip_data.detector.finetune.config import FinetuneConfig  # noqa: E402
from pointglip_data.detector.finetune.loop import TrainModule, finetune, lr_factor  # noqa: E402
from pointglip_data.detector.finetune.tiny import save_tiny_grounding_dino  # noqa: E402
from pointglip_data.errors import ModelError, OutputError, UsageError  # noqa: E402
from pointglip_data.io.schema import validate  # noqa: E402


@pytest.fixture(scope="module")
def gd_dir(tmp_path_factory):
    return save_tiny_grounding_dino(tmp_path_factory.mktemp("gd") / "weights")


def tiny(weights, **kw) -> FinetuneConfig:
    base = dict(
        weights=str(weights),
        epochs=2,
        min_steps_per_epoch=3,
        batch_size=4,
        lr=1e-3,
        warmup_iters=2,
        threads=1,
        val_max_images=6,
        val_score_thr=0.0,
    )
    return FinetuneConfig(**{**base, **kw})


def run(cfg, toy, out, **kw):
    return finetune(cfg, toy.train, toy.val, toy.root, out, **kw)


def tensors(folder):
    from safetensors.torch import load_file

    return load_file(str(folder / "model.safetensors"))


@pytest.fixture(scope="module")
def base_run(gd_dir, toy_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("ft") / "run"
    run(tiny(gd_dir), toy_data, out)
    return out


def load(folder):
    from pointglip_data.detector.backends.hf_common import load_hf_folder

    return load_hf_folder(folder, "grounding-dino", "GroundingDinoForObjectDetection", "cpu")[:2]


def test_labels_are_the_spans_detect_reads_back(gd_dir):
    _, processor = load(gd_dir)
    enc = fin.encode_caption(processor.tokenizer, ["car", "Traffic_Cone", "truck"], 32)
    assert enc.caption.text == "car. traffic cone. truck."
    fin.check_caption(enc, 32)  # transformers' phrase groups == our spans
    tok = processor.tokenizer.convert_ids_to_tokens(enc.input_ids[0])
    assert [[t for t, on in zip(tok, row) if on] for row in enc.positive_map.tolist()] == [
        ["car"],
        ["traffic", "cone"],
        ["truck"],
    ]
    bad = fin.encode_caption(processor.tokenizer, ["car", "u.s. truck"], 32)
    with pytest.raises(ModelError, match="splits it into 4 phrases, not the 2 class names"):
        fin.check_caption(bad, 32)


def test_image_labels_flip_and_normalise():
    from pointglip_data.detector.data import ImageBoxes

    boxes = ImageBoxes(
        np.array([[10.0, 20, 30, 40], [0, 0, 5, 5], [50, 50, 10, 10]]), np.array([7, 9, 8]), np.array([0, 0, 1], bool)
    )
    rank = np.array([1, 0])  # class 0 sits second in the caption
    cls, cxcywh = fin.image_labels(boxes, {7: 0, 8: 1}, rank, 100, 80, flip=False)
    np.testing.assert_array_equal(cls, [1])  # unknown category 9 and the crowd box are dropped
    np.testing.assert_allclose(cxcywh, [[0.25, 0.5, 0.3, 0.5]], atol=1e-7)
    _, flipped = fin.image_labels(boxes, {7: 0, 8: 1}, rank, 100, 80, flip=True)
    np.testing.assert_allclose(flipped, [[0.75, 0.5, 0.3, 0.5]], atol=1e-7)


def test_our_batch_gives_the_loss_of_calling_the_model_directly(gd_dir, toy_data):
    model, processor = load(gd_dir)
    model.eval()  # no dropout: both calls see the same network
    coco = load_coco(toy_data.train)
    images = list(coco.images[:2])
    names = ["car", "truck", "pedestrian", "traffic cone", "barrier"]
    label_of = {cid: names.index(n) for cid, n in coco.categories.items() if n in names}
    aug = fin.Augment(np.array([False, True]), 1.0, np.array([2, 0, 1, 4, 3]))
    enc = fin.encode_caption(processor.tokenizer, [names[i] for i in aug.class_order], 32)
    cache = fin.InputCache("rendering")
    inputs, labels = fin.make_batch(
        processor, enc, images, [coco.boxes[im.id] for im in images], cache, label_of, aug, aug.flips
    )
    ours, _ = TrainModule(model, None)(inputs, labels)
    # Directly: the processor on the (flipped) images and caption, labels written out from the COCO annotations.
    rgbs = [cache.get(images[0]), cache.get(images[1])[:, ::-1].copy()]
    direct = processor(images=rgbs, text=[enc.caption.text] * 2, return_tensors="pt")
    order = [names[i] for i in aug.class_order]
    ref_labels = []
    for im, flip in zip(images, aug.flips):
        cls, box = [], []
        for ann in coco.raw["annotations"]:
            if ann["image_id"] != im.id or ann.get("iscrowd"):
                continue
            x, y, w, h = ann["bbox"]
            x = im.width - x - w if flip else x
            cls.append(order.index(coco.categories[ann["category_id"]]))
            box.append([(x + w / 2) / im.width, (y + h / 2) / im.height, w / im.width, h / im.height])
        ref_labels.append({"class_labels": torch.tensor(cls), "boxes": torch.tensor(box, dtype=torch.float32)})
    ref = model(**direct, labels=ref_labels).loss
    assert torch.allclose(ours, ref, rtol=1e-5), (float(ours), float(ref))


def test_schedule_warms_up_then_decays():
    f = [lr_factor(s, 100, 10) for s in range(101)]
    assert f[0] == pytest.approx(0.1) and f[10] == pytest.approx(1.0) and f[100] == pytest.approx(0.05)
    assert all(a >= b for a, b in zip(f[10:], f[11:]))


def test_run_folder_metrics_and_falling_loss(base_run):
    metrics = json.loads((base_run / "metrics.json").read_text())
    validate(metrics, "train_metrics")
    assert metrics["model"] == "hf-grounding-dino" and [r["epoch"] for r in metrics["epochs"]] == [1, 2]
    assert metrics["epochs"][1]["loss"] < metrics["epochs"][0]["loss"]
    for sub in ("best", "last"):
        assert (base_run / sub / "model.safetensors").is_file() and (base_run / sub / "pointglip.json").is_file()
    record = json.loads((base_run / "best" / "pointglip.json").read_text())
    assert record["classes"] == metrics["classes"] and record["epoch"] == metrics["best_epoch"]
    assert (base_run / "last" / "training_state.pt").is_file()


def test_deterministic_given_the_seed(gd_dir, toy_data, tmp_path, base_run):
    run(tiny(gd_dir), toy_data, tmp_path / "again")
    a, b = tensors(tmp_path / "again" / "last"), tensors(base_run / "last")
    assert all(torch.equal(a[k], b[k]) for k in a)
    run(tiny(gd_dir, seed=1, epochs=1), toy_data, tmp_path / "s1")
    ref = json.loads((base_run / "metrics.json").read_text())["epochs"][0]["loss"]
    assert json.loads((tmp_path / "s1" / "metrics.json").read_text())["epochs"][0]["loss"] != ref


def test_resume_is_bit_identical(gd_dir, toy_data, tmp_path, base_run):
    def stop(record):
        if record["epoch"] == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(tiny(gd_dir), toy_data, tmp_path / "r", on_epoch=stop)
    with pytest.raises(OutputError, match="pass --resume or --overwrite"):
        run(tiny(gd_dir), toy_data, tmp_path / "r")
    with pytest.raises(OutputError, match="the run was made with lr=0.001, not 0.002"):
        run(tiny(gd_dir, lr=2e-3), toy_data, tmp_path / "r", resume=True)
    result = run(tiny(gd_dir), toy_data, tmp_path / "r", resume=True)
    assert result.epochs_run == 2
    a, b = tensors(tmp_path / "r" / "last"), tensors(base_run / "last")
    assert all(torch.equal(a[k], b[k]) for k in a)
    ours = json.loads((tmp_path / "r" / "metrics.json").read_text())["epochs"]
    ref = json.loads((base_run / "metrics.json").read_text())["epochs"]
    assert [r["loss"] for r in ours] == [r["loss"] for r in ref]


def _changed(before, folder):
    after = tensors(folder)
    return {k for k in after if not torch.equal(after[k], before[k])}


@pytest.mark.parametrize("freeze", [("backbone",), ("text",), ("backbone", "text")])
def test_freezing_keeps_those_parts_fixed(gd_dir, toy_data, tmp_path, freeze):
    before = tensors(gd_dir)
    run(tiny(gd_dir, epochs=1, min_steps_per_epoch=2, freeze=freeze), toy_data, tmp_path / "f")
    changed = _changed(before, tmp_path / "f" / "last")
    prefixes = {"backbone": "model.backbone.", "text": "model.text_backbone."}
    for part, prefix in prefixes.items():
        moved = {k for k in changed if k.startswith(prefix)}
        assert (not moved) if part in freeze else moved, part
    assert any(k.startswith("model.encoder.") for k in changed)


def test_prompt_tuning_trains_only_the_offset(gd_dir, toy_data, tmp_path):
    from safetensors.torch import load_file

    before = tensors(gd_dir)
    out = tmp_path / "p"
    run(tiny(gd_dir, epochs=1, min_steps_per_epoch=3, tune="prompt"), toy_data, out)
    assert _changed(before, out / "last") == set()
    offset = load_file(str(out / "last" / "prompt_offset.safetensors"))["offset"]
    assert offset.abs().max() > 0
    record = json.loads((out / "last" / "pointglip.json").read_text())
    assert record["prompt_tuning"]["names"] == ["car", "truck", "pedestrian", "traffic cone", "barrier"]


def test_prompt_tuned_folder_scores_in_the_tuned_order(gd_dir, toy_data, tmp_path):
    from pointglip_data.detector.finetune.model import load_prompt_offset, read_record
    from pointglip_data.detector.finetune.predict import grounding_dino_candidates

    out = tmp_path / "p"
    run(tiny(gd_dir, epochs=1, min_steps_per_epoch=2, tune="prompt", lr_prompt=0.5), toy_data, out)
    model, processor = load(out / "best")
    record = read_record(out / "best")
    assert load_prompt_offset(out / "best", model) is not None
    model.eval()
    image = load_coco(toy_data.val).images[:1]
    names = list(record.prompt_names)
    a = grounding_dino_candidates(model, processor, "cpu", image, names, tuned_names=record.prompt_names)[0]
    b = grounding_dino_candidates(model, processor, "cpu", image, names[::-1], tuned_names=record.prompt_names)[0]
    c = len(names)
    np.testing.assert_array_equal(a.scores.reshape(-1, c), b.scores.reshape(-1, c)[:, ::-1])
    with pytest.raises(ModelError, match="prompt-tuned for exactly"):
        grounding_dino_candidates(model, processor, "cpu", image, ["car"], tuned_names=record.prompt_names)


def test_bad_weights_split_and_prompt(gd_dir, toy_data, tmp_path):
    cfg_json = json.loads((gd_dir / "config.json").read_text())
    other = tmp_path / "other"
    other.mkdir()
    (other / "config.json").write_text(json.dumps({**cfg_json, "model_type": "owlv2"}))
    (other / "model.safetensors").write_bytes(b"")
    with pytest.raises(ModelError, match="holds a 'owlv2' model, but this backend needs 'grounding-dino'"):
        run(tiny(other), toy_data, tmp_path / "o")
    empty = tmp_path / "empty.json"
    coco = json.loads(toy_data.train.read_text())
    empty.write_text(json.dumps({**coco, "annotations": []}))
    with pytest.raises(UsageError, match="the training split has no annotations"):
        finetune(tiny(gd_dir), empty, toy_data.val, toy_data.root, tmp_path / "e")
    short = save_tiny_grounding_dino(tmp_path / "short", max_text_len=8)
    with pytest.raises(ModelError, match="tokens long; this Grounding DINO takes at most 8"):
        run(tiny(short), toy_data, tmp_path / "s")
    for out in ("o", "e", "s"):
        assert not (tmp_path / out).exists()  # nothing written before the inputs are known good
    with pytest.raises(UsageError, match="does not split evenly"):
        from pointglip_data.detector.finetune.distributed import Dist, shard

        shard(3, Dist(0, 2, 0))
    with pytest.raises(UsageError, match="--tune prompt freezes everything already"):
        replace(tiny(gd_dir), tune="prompt", freeze=("text",)).validate()


def test_bf16_autocast_runs_on_the_cpu_and_saves_float32(gd_dir, toy_data, tmp_path):
    result = run(tiny(gd_dir, epochs=1, min_steps_per_epoch=2, amp="bf16", device="cpu"), toy_data, tmp_path / "b")
    assert result.epochs_run == 1 and np.isfinite(result.metrics[0]["loss"])
    assert {t.dtype for t in tensors(tmp_path / "b" / "last").values()} == {torch.float32}


def test_mm_grounding_dino_fine_tunes_and_detects(toy_data, tmp_path):
    from pointglip_data.detector.backends.hf_grounding_dino import GroundingDinoBackend

    weights = save_tiny_grounding_dino(tmp_path / "mm", mm=True)
    result = run(tiny(weights, epochs=1, min_steps_per_epoch=2), toy_data, tmp_path / "r")
    assert result.epochs_run == 1
    backend = GroundingDinoBackend(tmp_path / "r" / "best", "cpu")
    assert type(backend.model).__name__ == "MMGroundingDinoForObjectDetection"
    assert backend.predict(load_coco(toy_data.val).images[:1], ["car", "truck"])[0].scores.shape == (40,)
