"""The Hugging Face adapters with tiny random models saved to disk and reloaded with the network blocked."""

from __future__ import annotations

import json
import socket

import numpy as np
import pytest

torch = pytest.importorskip("torch")
transformers = pytest.importorskip("transformers")

from pointglip_data.detector.data import load_coco  # noqa: E402
from pointglip_data.io.schema import validate  # noqa: E402

WORDS = ["car", "truck", "traffic", "cone", "pedestrian", "barrier", "bendy", "bus"]


@pytest.fixture
def no_network(monkeypatch):
    """Every attempt to open a connection or resolve a name fails, as on a machine with no network."""

    def refuse(*args, **kwargs):
        raise OSError("network access is blocked in this test")

    monkeypatch.setattr(socket, "create_connection", refuse)
    monkeypatch.setattr(socket, "getaddrinfo", refuse)
    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


@pytest.fixture(scope="module")
def grounding_dino_dir(tmp_path_factory):
    from pointglip_data.detector.finetune.tiny import save_tiny_grounding_dino

    return save_tiny_grounding_dino(tmp_path_factory.mktemp("grounding_dino"))


@pytest.fixture(scope="module")
def owlv2_dir(tmp_path_factory):
    from transformers import CLIPTokenizer, Owlv2Config, Owlv2ForObjectDetection, Owlv2Processor
    from transformers.models.owlv2.image_processing_pil_owlv2 import Owlv2ImageProcessorPil

    torch.manual_seed(0)
    # As in CLIP's vocabulary, id 0 is a plain symbol: OWL treats a query whose first id is 0 as padding.
    vocab = {"!": 0}
    for c in "abcdefghijklmnopqrstuvwxyz":
        vocab[c] = len(vocab)
        vocab[c + "</w>"] = len(vocab)
    merges = []
    for word in WORDS:  # byte-pair merges that spell each word as one token
        parts = list(word[:-1]) + [word[-1] + "</w>"]
        while len(parts) > 1:
            if (parts[0], parts[1]) not in merges:
                merges.append((parts[0], parts[1]))
            vocab.setdefault(parts[0] + parts[1], len(vocab))
            parts = [parts[0] + parts[1]] + parts[2:]
    bos, eos = vocab.setdefault("<|startoftext|>", len(vocab)), vocab.setdefault("<|endoftext|>", len(vocab))
    tokenizer = CLIPTokenizer(vocab=vocab, merges=merges)
    cfg = Owlv2Config(
        text_config=dict(
            vocab_size=len(vocab),
            hidden_size=32,
            intermediate_size=37,
            num_hidden_layers=1,
            num_attention_heads=2,
            max_position_embeddings=16,
            bos_token_id=bos,
            eos_token_id=eos,
            pad_token_id=eos,
        ),
        vision_config=dict(
            hidden_size=32,
            intermediate_size=37,
            num_hidden_layers=1,
            num_attention_heads=2,
            image_size=64,
            patch_size=16,
        ),
        projection_dim=32,
    )
    folder = tmp_path_factory.mktemp("owlv2")
    Owlv2ForObjectDetection(cfg).save_pretrained(folder)
    Owlv2Processor(
        image_processor=Owlv2ImageProcessorPil(size={"height": 64, "width": 64}), tokenizer=tokenizer
    ).save_pretrained(folder)
    return folder


@pytest.mark.parametrize("backend,fixture", [("hf-grounding-dino", "grounding_dino_dir"), ("hf-owlv2", "owlv2_dir")])
def test_detect_end_to_end_offline(cli, toy_data, tmp_path, no_network, request, backend, fixture):
    weights = request.getfixturevalue(fixture)
    out = tmp_path / "dets.json"
    res = cli(
        "detect",
        "--backend",
        backend,
        "--weights",
        weights,
        "--images",
        toy_data.val,
        "--out",
        out,
        "--prompt",
        "car. traffic cone. bendy bus",
        "--score-thr",
        "0",
        "--max-dets",
        "30",
        "--json",
        "--threads",
        "1",
    )
    assert res.code == 0, res.err
    results = json.loads(out.read_text())
    validate(results, "detections")
    coco = json.loads(toy_data.val.read_text())
    sizes = {im["id"]: (im["width"], im["height"]) for im in coco["images"]}
    assert {r["image_id"] for r in results} == set(sizes)
    for r in results:
        x, y, w, h = r["bbox"]
        W, H = sizes[r["image_id"]]
        assert 0 <= x and 0 <= y and x + w <= W + 1e-3 and y + h <= H + 1e-3 and 0 <= r["score"] <= 1
    assert max(r["score"] for r in results) > 0.01
    # "bendy bus" is not a category of the file: it gets a new id, named in the results.
    assert {r["category_name"] for r in results if r["category_id"] == 6} <= {"bendy bus"}
    res = cli(
        "evaluate",
        "--gt",
        toy_data.val,
        "--results",
        out,
        "--categories",
        "car,traffic cone",
        "--json",
        "--skip-invalid",
    )
    assert res.code == 0, res.err


def test_grounding_dino_boxes_match_transformers_post_processing(toy_data, grounding_dino_dir, no_network):
    from pointglip_data.detector.backends.hf_grounding_dino import GroundingDinoBackend
    from pointglip_data.detector.data import read_image_rgb

    backend = GroundingDinoBackend(grounding_dino_dir, "cpu")
    image = load_coco(toy_data.val).images[0]
    det = backend.predict([image], ["car", "traffic cone"])[0]
    rgb = read_image_rgb(image.path)
    inputs = backend.processor(images=rgb, text="car. traffic cone.", return_tensors="pt")
    with torch.no_grad():
        out = backend.model(**inputs)
    ref = backend.processor.post_process_grounded_object_detection(
        out, inputs["input_ids"], threshold=0.0, text_threshold=0.0, target_sizes=[rgb.shape[:2]]
    )[0]
    ours = det.boxes_xyxy[det.labels == 0]  # one row per query for class 0
    np.testing.assert_allclose(ours, ref["boxes"].double().numpy(), atol=1e-3)
    # The class score is the mean probability over the class's tokens (GLIP's rule).
    probs = out.logits[0].sigmoid()
    tok = backend.processor.tokenizer("car. traffic cone.")["input_ids"]
    cone = [i for i, t in enumerate(tok) if t in backend.processor.tokenizer.convert_tokens_to_ids(["traffic", "cone"])]
    np.testing.assert_allclose(det.scores[det.labels == 1], probs[:, cone].mean(1).double().numpy(), atol=1e-6)


def test_owlv2_boxes_match_transformers_post_processing(toy_data, owlv2_dir, no_network):
    from pointglip_data.detector.backends.hf_owlv2 import Owlv2Backend
    from pointglip_data.detector.data import read_image_rgb

    backend = Owlv2Backend(owlv2_dir, "cpu")
    image = load_coco(toy_data.val).images[0]
    det = backend.predict([image], ["car", "barrier"])[0]
    rgb = read_image_rgb(image.path)
    inputs = backend.processor(
        text=[["car", "barrier"]], images=rgb, return_tensors="pt", padding="max_length", max_length=16
    )
    with torch.no_grad():
        out = backend.model(**inputs)
    side = max(rgb.shape[:2])
    ref = backend.processor.image_processor.post_process_object_detection(
        out, threshold=0.0, target_sizes=[(side, side)]
    )[0]
    ours = det.boxes_xyxy[det.labels == 0]
    np.testing.assert_allclose(ours, ref["boxes"].double().numpy(), atol=1e-3)


def test_weights_folder_of_another_model(cli, toy_data, tmp_path, owlv2_dir, no_network):
    res = cli(
        "detect",
        "--backend",
        "hf-grounding-dino",
        "--weights",
        owlv2_dir,
        "--images",
        toy_data.val,
        "--out",
        tmp_path / "d.json",
    )
    assert res.code == 6 and "holds a 'owlv2' model, but this backend needs 'grounding-dino'" in res.err
    res = cli(
        "detect", "--backend", "builtin", "--weights", owlv2_dir, "--images", toy_data.val, "--out", tmp_path / "d.json"
    )
    assert res.code == 2 and "--weights is for the hf-* backends" in res.err
