"""The results-file loader: a valid file gives arrays; each kind of bad entry gives one line naming file and entry."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from pointglip_data.errors import ResultsFormatError
from pointglip_data.evaluate3d import DETECTION_NAMES, EXTENSION_RESULTS, load_results, validate_results
from pointglip_data.io.schema import validate


def box(token: str, name: str = "car", score: float = 0.5, **kw) -> dict:
    b = {
        "sample_token": token,
        "translation": [10.0, 2.0, 1.0],
        "size": [1.9, 4.6, 1.7],
        "rotation": [math.cos(0.3), 0.0, 0.0, math.sin(0.3)],
        "velocity": [1.0, 0.0],
        "detection_name": name,
        "detection_score": score,
        "attribute_name": "vehicle.moving" if name == "car" else "",
    }
    b.update(kw)
    return b


def good() -> dict:
    return {
        "meta": {"use_camera": False, "use_lidar": True, "use_radar": False, "use_map": False, "use_external": False},
        "results": {"s1": [box("s1"), box("s1", "barrier", 0.9, pointglip={"score_2d": 0.9})], "s2": []},
        EXTENSION_RESULTS: {"s1": [box("s1", "stroller", 0.4, attribute_name="")]},
    }


def test_valid_file_gives_arrays(tmp_path) -> None:
    obj = good()
    validate(obj, "nuscenes_detection_results")
    path = tmp_path / "boxes3d.json"
    path.write_text(json.dumps(obj))
    res = load_results(path, sample_tokens=["s1", "s2"])
    assert res.sample_tokens == ("s1", "s2") and len(res) == 2
    assert res.box_sample.tolist() == [0, 0]
    assert [DETECTION_NAMES[i] for i in res.label] == ["car", "barrier"]
    assert res.attribute.tolist() == [5, -1] and res.num_pts.tolist() == [-1, -1]
    assert res.translation.shape == (2, 3) and res.rotation.shape == (2, 4) and res.velocity.shape == (2, 2)
    np.testing.assert_array_equal(res.score, [0.5, 0.9])
    assert res.open_vocabulary == {"stroller": 1}
    assert res.boxes_per_sample.tolist() == [2, 0]


def _edit(fn) -> dict:
    obj = copy.deepcopy(good())
    fn(obj)
    return obj


CASES = [
    (lambda o: o.pop("meta"), "missing field 'meta'"),
    (lambda o: o["meta"].pop("use_lidar"), "meta: missing field 'use_lidar'"),
    (lambda o: o["results"]["s1"][1].pop("velocity"), "results['s1'][1]: missing field 'velocity'"),
    (
        lambda o: o["results"]["s1"][0].__setitem__("translation", [1.0, float("nan"), 0.0]),
        "results['s1'][0].translation: NaN",
    ),
    (
        lambda o: o["results"]["s1"][0].__setitem__("detection_score", float("nan")),
        "results['s1'][0].detection_score: NaN",
    ),
    (
        lambda o: o["results"]["s1"][0].__setitem__("velocity", [float("inf"), 0.0]),
        "results['s1'][0].velocity: NaN or inf",
    ),
    (
        lambda o: o["results"]["s1"][1].__setitem__("rotation", [0.5, 0.0, 0.0, 0.5]),
        "results['s1'][1].rotation: not a unit quaternion",
    ),
    (lambda o: o["results"]["s1"][0].__setitem__("size", [1.0, -2.0, 1.0]), "results['s1'][0].size: sizes must be > 0"),
    (
        lambda o: o["results"]["s1"][0].__setitem__("size", [1.0, 2.0]),
        "results['s1'][0].size: expected a list of 3 numbers",
    ),
    (
        lambda o: o["results"]["s1"][0].__setitem__("translation", [1.0, "2", 0.0]),
        "results['s1'][0].translation: expected numbers",
    ),
    (
        lambda o: o["results"]["s1"][0].__setitem__("detection_name", "van"),
        "results['s1'][0].detection_name: unknown name 'van'",
    ),
    (
        lambda o: o["results"]["s1"][0].__setitem__("attribute_name", "moving"),
        "results['s1'][0].attribute_name: unknown name 'moving'",
    ),
    (lambda o: o["results"]["s1"][0].__setitem__("sample_token", "s2"), "results['s1'][0].sample_token: 's2' differs"),
    (lambda o: o["results"].__setitem__("s2", {}), "results['s2']: expected a list of boxes"),
    (
        lambda o: o["results"].__setitem__("s2", [box("s2")] * 501),
        "results['s2']: 501 boxes, more than the 500 allowed",
    ),
    (lambda o: o["results"].__setitem__("s9", []), "results['s9']: sample token is not in the split"),
    (lambda o: o["results"].pop("s2"), "results: sample 's2' of the split is missing"),
    (
        lambda o: o[EXTENSION_RESULTS]["s1"].append(box("s1", "car")),
        f"{EXTENSION_RESULTS}['s1'][1].detection_name: 'car'",
    ),
]


@pytest.mark.parametrize("edit, message", CASES)
def test_bad_entries_name_file_and_entry(tmp_path, edit, message) -> None:
    path = tmp_path / "boxes3d.json"
    path.write_text(json.dumps(_edit(edit)))
    with pytest.raises(ResultsFormatError) as info:
        load_results(path, sample_tokens=["s1", "s2"])
    text = str(info.value)
    assert text.startswith(f"{path}: ") and message in text and "\n" not in text
    assert ResultsFormatError.exit_code == 9


def test_schema_rejects_what_the_loader_rejects() -> None:
    import jsonschema

    # NaN (not JSON), unit norm, sample_token == key and the split are rules the schema cannot state
    for k in (0, 1, 2, 7, 8, 9, 10, 11, 13, 14, 17):
        with pytest.raises(jsonschema.ValidationError):
            validate(_edit(CASES[k][0]), "nuscenes_detection_results")


def test_unreadable_inputs(tmp_path) -> None:
    with pytest.raises(ResultsFormatError, match="results file not found"):
        load_results(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(ResultsFormatError, match="malformed JSON"):
        load_results(bad)
    with pytest.raises(ResultsFormatError, match="expected an object"):
        validate_results([], "x.json")
    # without a split, any sample set is accepted
    assert len(validate_results(good(), "x.json")) == 2


def test_large_files_are_read_in_pieces_with_the_same_result(tmp_path) -> None:
    # the piecewise reader (jsonsplit) and the whole-document parse give the same arrays, also with odd layouts
    from pointglip_data.evaluate3d.jsonsplit import split_object_entries

    obj = good()
    obj["results"] = {f"t{i}": [box(f"t{i}", score=i / 50)] * (i % 3) for i in range(40)}
    del obj[EXTENSION_RESULTS]
    obj["meta"]["note"] = "brackets ]} in a string"  # not read by the loader, but shifts a bracket count
    tokens = list(obj["results"])
    for text in (json.dumps(obj), json.dumps(obj, indent=3), json.dumps(obj).replace('"t7"', '"t\\u0037"')):
        path = tmp_path / "r.json"
        path.write_text(text)
        a = load_results(path, sample_tokens=tokens)
        b = validate_results(json.loads(text), str(path), sample_tokens=tokens)
        assert a.sample_tokens == b.sample_tokens
        for f in ("translation", "size", "rotation", "velocity", "score", "label", "attribute", "box_sample"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    del obj["meta"]["note"]
    raw = json.dumps(obj).encode()
    top, spans = split_object_entries(raw, piece_bytes=64)
    assert len(spans) > 5 and json.loads(top)["results"] == {}
    merged = {}
    for lo, hi in spans:
        merged.update(json.loads(b"{" + raw[lo:hi] + b"}"))
    assert merged == obj["results"]
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps({"meta": good()["meta"], "results": {"a": []}})[:-2] + ",}}"
    )  # a piece that does not parse: the whole file is parsed
    with pytest.raises(ResultsFormatError, match="malformed JSON"):
        load_results(bad)


def test_a_file_without_any_box_is_valid(tmp_path) -> None:
    # every validation path (typed pieces, the whole-document parse, an already parsed object) takes zero boxes
    obj = good()
    obj["results"] = {"s1": [], "s2": []}
    obj[EXTENSION_RESULTS] = {"s1": []}
    path = tmp_path / "empty.json"
    for text in (json.dumps(obj), json.dumps(obj).replace('"s1"', '"s\\u0031"'), json.dumps({**obj, "results": {}})):
        path.write_text(text)
        res = load_results(path)
        assert len(res) == 0 and res.translation.shape == (0, 3) and res.rotation.shape == (0, 4)
        assert res.boxes_per_sample.tolist() == [0] * len(res.sample_tokens)
    assert len(validate_results(obj, "x.json", sample_tokens=["s1", "s2"])) == 0
    assert len(validate_results({**obj, "results": {}}, "x.json")) == 0


def _duplicate_layouts(n: int, dup_at: int) -> list[tuple[str, str]]:
    """The same file with sample 't<dup_at>' listed twice, written in the layouts the reader takes different paths
    for: compact, indented, with a backslash (the exact bracket scan), and as the second of two `results` keys."""
    entries = [f'"t{i}": {json.dumps([box(f"t{i}", score=i / 100)] * (1 + i % 2))}' for i in range(n)]
    entries.insert(dup_at + 1 if dup_at + 1 < n else n, f'"t{dup_at}": {json.dumps([box(f"t{dup_at}")])}')
    meta = json.dumps(good()["meta"])
    body = "{" + ", ".join(entries) + "}"
    indented = body.replace(", ", ",\n    ")
    return [
        ("compact", f'{{"meta": {meta}, "results": {body}}}'),
        ("indented", f'{{\n  "meta": {meta},\n  "results": {indented}\n}}'),
        ("backslash", f'{{"meta": {meta}, "note": "a \\\\ b", "results": {body}}}'),
    ]


@pytest.mark.parametrize("dup_at", [0, 17, 39])
@pytest.mark.parametrize("piece_bytes", [64, 8 << 20])
def test_a_sample_token_listed_twice_is_refused_wherever_it_is(tmp_path, monkeypatch, dup_at, piece_bytes) -> None:
    # a parser keeps the last of two equal keys: the boxes listed first would be dropped without a word
    from pointglip_data.evaluate3d import jsonsplit, results

    split = jsonsplit.split_object_entries
    monkeypatch.setattr(results, "split_object_entries", lambda raw, **kw: split(raw, piece_bytes=piece_bytes, **kw))
    for layout, text in _duplicate_layouts(40, dup_at):
        path = tmp_path / f"{layout}.json"
        path.write_text(text)
        with pytest.raises(ResultsFormatError) as info:
            load_results(path)
        assert str(info.value) == f"{path}: results['t{dup_at}']: the sample token appears twice", layout


def test_keys_listed_twice_elsewhere(tmp_path) -> None:
    meta = json.dumps(good()["meta"])
    cases = {
        # two `results` objects: the reader cannot split the file and parses it whole
        f'{{"meta": {meta}, "results": {{"s1": []}}, "results": {{"s2": []}}}}': "the field 'results' appears twice",
        f'{{"meta": {meta}, "results": {{"s1": []}}, "{EXTENSION_RESULTS}": {{"s1": [], "s1": []}}}}': (
            f"{EXTENSION_RESULTS}['s1']: the sample token appears twice"
        ),
    }
    for text, message in cases.items():
        path = tmp_path / "r.json"
        path.write_text(text)
        with pytest.raises(ResultsFormatError) as info:
            load_results(path)
        assert str(info.value) == f"{path}: {message}"
    # equal keys inside a box are the parser's business, as in the devkit (the last one wins)
    path.write_text(
        f'{{"meta": {meta}, "results": {{"s1": [{json.dumps(box("s1"))[:-1]}, "detection_score": 0.7}}]}}}}'
    )
    assert load_results(path).score.tolist() == [0.7]
