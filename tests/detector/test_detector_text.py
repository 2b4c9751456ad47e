"""Prompts, captions, the positive map from the real MiniLM tokenizer, GLIP's span-mean class score."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from pointglip_data.detector.model import scores_per_class  # noqa: E402
from pointglip_data.detector.prompt import build_caption, normalize_name, parse_prompt  # noqa: E402
from pointglip_data.detector.text import ClassEmbeddingText, MiniLMText, positive_map_from_offsets  # noqa: E402
from pointglip_data.errors import ModelError, UsageError  # noqa: E402


@pytest.fixture(scope="module")
def minilm():
    return MiniLMText()


def test_parse_prompt_accepts_both_separators():
    assert parse_prompt("car. truck. traffic cone") == ["car", "truck", "traffic cone"]
    assert parse_prompt("Car, Traffic  Cone,") == ["car", "traffic cone"]
    assert normalize_name("movable_object.trafficcone") == "movable object.trafficcone"


@pytest.mark.parametrize("prompt", ["", "  ", ". , ."])
def test_empty_prompt_is_a_usage_error(prompt):
    with pytest.raises(UsageError, match="names no class"):
        parse_prompt(prompt)


def test_duplicate_name_is_a_usage_error():
    with pytest.raises(UsageError, match="twice"):
        parse_prompt("car. truck. car")


@pytest.mark.parametrize("sep", [". ", ", "])
def test_caption_spans_point_at_the_names(sep):
    cap = build_caption(["car", "traffic cone", "bendy bus"], sep)
    assert cap.text == sep.join(["car", "traffic cone", "bendy bus"]) + sep.strip()
    assert [cap.text[a:b] for a, b in cap.spans] == ["car", "traffic cone", "bendy bus"]


def test_unknown_separator():
    with pytest.raises(UsageError, match="separator"):
        build_caption(["car"], "; ")


def test_positive_map_marks_each_names_tokens(minilm):
    cap = build_caption(["car", "traffic cone", "bendy bus"])
    enc = minilm.encode(cap)
    tokens = minilm.tokenizer.convert_ids_to_tokens(minilm.tokenizer(cap.text)["input_ids"])
    assert enc.features.shape == (len(tokens), 384)
    rows = [[tokens[t] for t in torch.nonzero(row)[:, 0].tolist()] for row in enc.positive_map]
    assert rows == [["car"], ["traffic", "cone"], ["bend", "##y", "bus"]]
    # [CLS], separators and [SEP] belong to no class.
    assert enc.positive_map.sum(0)[0] == 0 and enc.positive_map.sum(0)[-1] == 0


def test_frozen_minilm_is_cached_and_deterministic(minilm):
    cap = build_caption(["car", "truck"])
    a = minilm.encode(cap)
    minilm._cache.clear()
    b = minilm.encode(cap)
    assert torch.equal(a.features, b.features)
    assert not any(p.requires_grad for p in minilm.parameters())


def test_positive_map_from_offsets_ignores_special_tokens():
    offsets = torch.tensor([[0, 0], [0, 3], [3, 4], [5, 12], [13, 17], [17, 18], [0, 0]])
    pmap = positive_map_from_offsets(offsets, ((0, 3), (5, 17)))
    assert pmap.tolist() == [[0, 1, 0, 0, 0, 0, 0], [0, 0, 0, 1, 1, 0, 0]]


def test_class_score_is_the_mean_token_probability_of_its_span():
    logits = torch.tensor([[0.0, 2.0, -2.0, 1.0]])
    pmap = torch.tensor([[0.0, 1, 0, 0], [0, 0, 1, 1]])
    got = scores_per_class(logits, pmap)
    p = logits.sigmoid()[0]
    assert torch.allclose(got[0], torch.stack((p[1], (p[2] + p[3]) / 2)))


def test_closed_set_text_knows_only_its_classes():
    text = ClassEmbeddingText(["car", "traffic cone"])
    assert text.known_names(["Traffic Cone", "bus"]) == ["Traffic Cone"]
    enc = text.encode(build_caption(["traffic cone", "car"]))
    assert enc.features.shape == (2, 384) and torch.equal(enc.positive_map, torch.eye(2))
    with pytest.raises(ModelError, match="not trained on"):
        text.encode(build_caption(["bus"]))
