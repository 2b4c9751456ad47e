"""The nuScenes detection results file (`boxes3d.json`): load it, validate it, hold it as arrays.

Format (the official one, which the devkit's `load_prediction` reads unchanged)::

    {"meta": {"use_camera": bool, "use_lidar": bool, "use_radar": bool, "use_map": bool, "use_external": bool},
     "results": {sample_token: [{"sample_token", "translation" [x, y, z] global m, "size" [w, l, h] m,
                                 "rotation" [w, x, y, z] global, "velocity" [vx, vy] global m/s,
                                 "detection_name" (one of the 10 classes), "detection_score",
                                 "attribute_name" (one of the 8 attributes or "")}, ...]},
     "open_vocabulary_results": {sample_token: [same box entries, any other detection_name]}}   # optional

Extensions (the devkit reads only `meta` and `results`, and only the fields above of each box, so it ignores them):

* ``open_vocabulary_results`` (top level, optional): boxes of classes outside the 10 nuScenes detection classes (an
  open-vocabulary prompt such as "stroller"), keyed by sample token like `results`; their `detection_name` is the
  free-text class name and `attribute_name` is "". They are validated but not scored.
* ``pointglip`` (per box, optional): an object with toolkit-specific values, e.g. `pointglip lift`'s
  ``{"score_2d": ..., "quality": ...}``. Free-form.

`load_results(path, sample_tokens=...)` / `validate_results(obj, source, sample_tokens=...)` raise ResultsFormatError
with one line naming the file and the entry (`results['<token>'][3].rotation`) on the first problem: a missing or
malformed field, NaN or infinity, a non-unit quaternion, a size <= 0, an unknown detection or attribute name, a box
whose sample_token differs from its key, more than 500 boxes in a sample, a sample token outside the split, or
samples of the split missing from the file (all samples of the split must be present, possibly with an empty list:
the devkit's rule). The schema is `pointglip_data/schemas/nuscenes_detection_results.schema.json`.
"""

from __future__ import annotations

import itertools
import json
import math
import operator
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import orjson

from pointglip_data.errors import ResultsFormatError
from pointglip_data.evaluate3d.config import ATTRIBUTE_NAMES, CVPR_2019, DETECTION_NAMES, TRACKING_NAMES
from pointglip_data.evaluate3d.jsonsplit import split_object_entries
from pointglip_data.io.jsonio import parse_json, read_bytes

EXTENSION_RESULTS = "open_vocabulary_results"
EXTENSION_BOX = "pointglip"
META_FIELDS: tuple[str, ...] = ("use_camera", "use_lidar", "use_radar", "use_map", "use_external")
BOX_FIELDS: tuple[str, ...] = (
    "sample_token",
    "translation",
    "size",
    "rotation",
    "velocity",
    "detection_name",
    "detection_score",
    "attribute_name",
)
TRACK_BOX_FIELDS: tuple[str, ...] = (
    "sample_token",
    "translation",
    "size",
    "rotation",
    "velocity",
    "tracking_id",
    "tracking_name",
    "tracking_score",
)
UNIT_TOLERANCE = 1e-6  # |norm(q) - 1| allowed for a rotation quaternion
_VECTORS = (("translation", 3), ("size", 3), ("rotation", 4), ("velocity", 2))


@dataclass(frozen=True, eq=False)
class DetectionResults:
    """A validated results file as arrays; boxes are grouped by sample, in file order (N boxes, S samples)."""

    source: str
    meta: dict[str, Any]
    sample_tokens: tuple[str, ...]  # (S,) the keys of `results`, in file order
    box_sample: np.ndarray  # (N,) int64, index into sample_tokens
    translation: np.ndarray  # (N, 3) float64, global frame, box centre, metres
    size: np.ndarray  # (N, 3) float64, (width, length, height), metres, > 0
    rotation: np.ndarray  # (N, 4) float64, (w, x, y, z), global frame, unit
    velocity: np.ndarray  # (N, 2) float64, global frame, m/s
    score: np.ndarray  # (N,) float64
    label: np.ndarray  # (N,) int64, index into DETECTION_NAMES
    attribute: np.ndarray  # (N,) int64, index into ATTRIBUTE_NAMES, -1 for ""
    num_pts: np.ndarray  # (N,) int64, -1 unless an entry carries `num_pts` (the devkit reads it, and drops 0)
    open_vocabulary: dict[str, int]  # class name -> number of boxes under `open_vocabulary_results`
    # tracking results only (`tracking=True`): (N,) int64 index into track_ids, and the distinct ids in file order
    track: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    track_ids: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.score)

    @property
    def boxes_per_sample(self) -> np.ndarray:
        """(S,) int64 number of boxes of each sample."""
        return np.bincount(self.box_sample, minlength=len(self.sample_tokens))


def load_results(
    path: str | os.PathLike[str],
    *,
    sample_tokens: Sequence[str] | None = None,
    max_boxes_per_sample: int = CVPR_2019.max_boxes_per_sample,
    tracking: bool = False,
) -> DetectionResults:
    """Read and validate a results file; `sample_tokens` (the split's samples) enables the split checks.

    `tracking=True` reads a tracking results file instead (boxes with tracking_id, tracking_name, tracking_score)."""
    p = Path(path)
    raw = read_bytes(p, error=ResultsFormatError, what="results file")
    counts: list[int] = []
    split = split_object_entries(raw, entry_counts=counts)
    if split is not None:
        # parse and convert a few thousand samples at a time: the whole file as Python objects is ~7x its size
        top_text, spans = split
        try:
            top = _parse_top(top_text, str(p))
            if isinstance(top, dict) and top.get("results") == {}:
                pieces = ((b"{" + raw[a:b] + b"}", k) for (a, b), k in zip(spans, counts))  # decoded one by one
                return _validate(top, pieces, str(p), sample_tokens, max_boxes_per_sample, tracking)
        except _Unparsable:
            pass
    try:
        obj = _parse_checking_keys(raw, str(p))
    except _Unparsable:
        parse_json(raw, p, error=ResultsFormatError)  # raises with the parser's one-line message
        raise  # pragma: no cover - parse_json raised
    return validate_results(
        obj, str(p), sample_tokens=sample_tokens, max_boxes_per_sample=max_boxes_per_sample, tracking=tracking
    )


def _parse_top(raw: bytes, source: str) -> Any:
    """The document without `results`' entries, parsed fast (orjson); parsed again by `_parse_checking_keys` only
    when `open_vocabulary_results` may hold a key twice (fewer keys than the entries the bracket scan counts)."""
    try:
        top = orjson.loads(raw)
    except orjson.JSONDecodeError:
        return _parse_checking_keys(raw, source)  # NaN / Infinity, or not JSON
    extension = top.get(EXTENSION_RESULTS) if isinstance(top, dict) else None
    if isinstance(extension, dict):
        counts: list[int] = []
        if split_object_entries(raw, EXTENSION_RESULTS.encode(), entry_counts=counts) is None or sum(counts) != len(
            extension
        ):
            return _parse_checking_keys(raw, source)
    return top


def _parse_checking_keys(raw: bytes, source: str, *, piece: bool = False) -> Any:
    """Parse a document, refusing a key that appears twice in the top-level object, in `results` or in
    `open_vocabulary_results` (a parser keeps the last value of a repeated key, so a repeated sample token would
    lose the boxes listed first). `piece`: `raw` is an object of some of `results`' entries."""
    repeated: list[tuple[dict, str]] = []

    def pairs(items: list[tuple[str, Any]]) -> dict:
        d = dict(items)
        if len(d) != len(items):
            seen: set[str] = set()
            for k, _ in items:
                if k in seen:
                    repeated.append((d, k))
                    break
                seen.add(k)
        return d

    try:
        obj = json.loads(raw, object_pairs_hook=pairs)
    except ValueError:
        raise _Unparsable from None
    for d, key in repeated:
        if d is obj and piece:
            raise ResultsFormatError(f"{source}: results[{key!r}]: the sample token appears twice")
        if d is obj:
            raise ResultsFormatError(f"{source}: the field {key!r} appears twice")
        if isinstance(obj, dict):
            for name in ("results", EXTENSION_RESULTS):
                if d is obj.get(name):
                    raise ResultsFormatError(f"{source}: {name}[{key!r}]: the sample token appears twice")
    return obj


class _Unparsable(Exception):
    pass


def validate_results(
    obj: Any,
    source: str = "results",
    *,
    sample_tokens: Sequence[str] | None = None,
    max_boxes_per_sample: int = CVPR_2019.max_boxes_per_sample,
    tracking: bool = False,
) -> DetectionResults:
    """Validate a parsed results object (what `json.load` gives); `source` names it in messages (a path)."""
    pieces = [obj["results"]] if isinstance(obj, dict) and "results" in obj else []
    return _validate(obj, pieces, source, sample_tokens, max_boxes_per_sample, tracking)


def _validate(
    obj: Any,
    pieces,
    source: str,
    sample_tokens: Sequence[str] | None,
    max_boxes_per_sample: int,
    tracking: bool = False,
) -> DetectionResults:
    """`obj` the document (its `results` may be emptied), `pieces` an iterable of dicts holding `results`' entries."""

    def fail(msg: str) -> None:
        raise ResultsFormatError(f"{source}: {msg}")

    if not isinstance(obj, dict):
        fail(f"expected an object with 'meta' and 'results', found {_kind(obj)}")
    for key in ("meta", "results"):
        if key not in obj:
            fail(f"missing field '{key}'")
    meta = obj["meta"]
    if not isinstance(meta, dict):
        fail(f"meta: expected an object, found {_kind(meta)}")
    for key in META_FIELDS:
        if key not in meta:
            fail(f"meta: missing field '{key}'")
        if not isinstance(meta[key], bool):
            fail(f"meta.{key}: expected true or false, found {_kind(meta[key])}")
    tokens: list[str] = []
    counts_parts: list[np.ndarray] = []
    column_parts: list[dict[str, np.ndarray]] = []
    for piece in pieces:
        entries = -1
        if isinstance(piece, tuple):  # (JSON text of some entries of `results`, how many entries it holds)
            piece, entries = piece
        typed = _typed_columns(piece, max_boxes_per_sample, tracking) if isinstance(piece, bytes) else None
        if typed is not None and entries >= 0 and len(typed[0]) != entries:
            typed = None  # fewer keys than entries: a sample token appears twice (named below)
        if typed is None:
            if isinstance(piece, bytes):
                piece = _parse_checking_keys(piece, source, piece=True)
            typed = _parse_boxes(piece, "results", fail, max_boxes_per_sample, open_vocabulary=False, tracking=tracking)
        t, c, cols = typed
        tokens += t
        counts_parts.append(c)
        column_parts.append(cols)
    if len(set(tokens)) != len(tokens):
        seen: set[str] = set()
        dup = next(t for t in tokens if t in seen or seen.add(t))
        fail(f"results[{dup!r}]: the sample token appears twice")
    if not column_parts:
        _, _, empty = _parse_boxes({}, "results", fail, None, open_vocabulary=False, tracking=tracking)
        column_parts, counts_parts = [empty], [np.zeros(0, np.int64)]
    columns = {k: np.concatenate([cp[k] for cp in column_parts]) for k in column_parts[0]}
    counts = np.concatenate(counts_parts)
    open_vocab: dict[str, int] = {}
    if EXTENSION_RESULTS in obj and not tracking:
        ext_tokens, _, ext = _parse_boxes(obj[EXTENSION_RESULTS], EXTENSION_RESULTS, fail, None, open_vocabulary=True)
        names, n = np.unique(np.asarray(ext["detection_name"], dtype=object).astype(str), return_counts=True)
        open_vocab = {str(a): int(b) for a, b in zip(names, n)}
        if sample_tokens is not None:
            outside = set(ext_tokens) - set(sample_tokens)
            if outside:
                fail(f"{EXTENSION_RESULTS}[{sorted(outside)[0]!r}]: sample token is not in the split")
    if sample_tokens is not None:
        _check_split(tokens, sample_tokens, fail)
    box_sample = np.repeat(np.arange(len(tokens), dtype=np.int64), counts)
    track, track_ids = np.zeros(0, dtype=np.int64), ()
    if tracking:
        track, track_ids = _check_tracks(columns["tracking_id"], box_sample, columns["label"], tokens, counts, fail)
    return DetectionResults(
        source=source,
        meta=dict(meta),
        sample_tokens=tuple(tokens),
        box_sample=box_sample,
        translation=columns["translation"],
        size=columns["size"],
        rotation=columns["rotation"],
        velocity=columns["velocity"],
        score=columns["score"],
        label=columns["label"],
        attribute=columns["attribute"],
        num_pts=columns["num_pts"],
        open_vocabulary=open_vocab,
        track=track,
        track_ids=track_ids,
    )


def _check_tracks(ids: np.ndarray, box_sample: np.ndarray, label: np.ndarray, tokens, counts, fail):
    """(N,) track index of each box and the distinct tracking ids; fails on an id twice in one sample or in two
    classes (the devkit would silently mix them: it averages a track's scores and interpolates it by id)."""
    track_ids, track = np.unique(ids, return_inverse=True) if len(ids) else (np.zeros(0, dtype=object), ids)
    track = np.asarray(track, dtype=np.int64).reshape(-1)
    starts = np.concatenate([[0], np.cumsum(counts)])

    def entry(flat: int) -> str:
        k = int(box_sample[flat])
        return f"results[{tokens[k]!r}][{flat - starts[k]}]"

    if len(track):
        key = box_sample * len(track_ids) + track
        order = np.argsort(key, kind="stable")
        dup = np.flatnonzero(key[order][1:] == key[order][:-1])
        if len(dup):
            i = int(order[dup[0] + 1])
            fail(f"{entry(i)}.tracking_id: {ids[i]!r} appears twice in this sample")
        first_label = np.full(len(track_ids), -1, dtype=np.int64)
        first_label[track[::-1]] = label[::-1]  # the label of each track's first box
        bad = np.flatnonzero(first_label[track] != label)
        if len(bad):
            i = int(bad[0])
            first = DETECTION_NAMES[int(first_label[track[i]])]
            fail(
                f"{entry(i)}.tracking_name: track {ids[i]!r} is {DETECTION_NAMES[int(label[i])]!r} here but "
                f"{first!r} elsewhere; a track has one class"
            )
    # ids in order of first appearance
    first_box = np.full(len(track_ids), len(track), dtype=np.int64)
    np.minimum.at(first_box, track, np.arange(len(track)))
    order = np.argsort(first_box, kind="stable")
    remap = np.empty(len(order), dtype=np.int64)
    remap[order] = np.arange(len(order))
    return remap[track] if len(track) else track, tuple(str(t) for t in np.asarray(track_ids, dtype=object)[order])


def _check_split(tokens: list[str], split: Sequence[str], fail) -> None:
    have, want = set(tokens), set(split)
    outside = [t for t in tokens if t not in want]
    if outside:
        more = f" (and {len(outside) - 1} more)" if len(outside) > 1 else ""
        fail(f"results[{outside[0]!r}]: sample token is not in the split being evaluated{more}")
    missing = [t for t in split if t not in have]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        fail(
            f"results: sample {missing[0]!r} of the split is missing{more}; every sample of the split must be present "
            "(an empty list where there are no boxes), as the devkit requires"
        )


class _Box(msgspec.Struct, gc=False):
    """One well-formed box entry, as msgspec decodes it (unknown fields ignored, as the devkit does)."""

    sample_token: str
    translation: tuple[float, float, float]
    size: tuple[float, float, float]
    rotation: tuple[float, float, float, float]
    velocity: tuple[float, float]
    detection_name: str
    detection_score: float
    attribute_name: str
    num_pts: int = -1
    pointglip: dict[str, Any] | None = None


class _TrackBox(msgspec.Struct, gc=False):
    """One well-formed tracking box entry (the devkit's TrackingBox fields; others ignored)."""

    sample_token: str
    translation: tuple[float, float, float]
    size: tuple[float, float, float]
    rotation: tuple[float, float, float, float]
    velocity: tuple[float, float]
    tracking_id: str
    tracking_name: str
    tracking_score: float
    num_pts: int = -1


_TYPED = msgspec.json.Decoder(dict[str, list[_Box]])
_TYPED_TRACK = msgspec.json.Decoder(dict[str, list[_TrackBox]])
_TRACK_LABEL = {name: DETECTION_NAMES.index(name) for name in TRACKING_NAMES}
_LABEL = {name: k for k, name in enumerate(DETECTION_NAMES)}
_ATTRIBUTE = {name: k - 1 for k, name in enumerate(("", *ATTRIBUTE_NAMES))}


def _typed_columns(
    text: bytes, max_boxes: int | None, tracking: bool = False
) -> tuple[list[str], np.ndarray, dict[str, np.ndarray]] | None:
    """The fast path of `_parse_boxes` for a piece of `results` as JSON text: typed decoding straight into small
    structs (msgspec), then arrays. Returns None at the first thing that is not a valid entry; `_parse_boxes` then
    re-reads the piece and names the problem."""
    try:
        results = (_TYPED_TRACK if tracking else _TYPED).decode(text)
    except (msgspec.ValidationError, msgspec.DecodeError):
        return None
    tokens = list(results)
    lists = list(results.values())
    counts = np.fromiter(map(len, lists), dtype=np.int64, count=len(lists))
    if max_boxes is not None and len(counts) and counts.max() > max_boxes:
        return None
    boxes = list(itertools.chain.from_iterable(lists))
    n = len(boxes)
    expected = list(itertools.chain.from_iterable(itertools.repeat(t, int(c)) for t, c in zip(tokens, counts)))
    if list(map(operator.attrgetter("sample_token"), boxes)) != expected:
        return None
    columns: dict[str, np.ndarray] = {}
    for name, width in _VECTORS:
        flat = itertools.chain.from_iterable(map(operator.attrgetter(name), boxes))
        columns[name] = np.fromiter(flat, dtype=np.float64, count=n * width).reshape(n, width)
    score_field = "tracking_score" if tracking else "detection_score"
    columns["score"] = np.fromiter(map(operator.attrgetter(score_field), boxes), np.float64, count=n)
    finite = all(np.isfinite(columns[k]).all() for k in ("translation", "size", "rotation", "velocity"))
    if not (finite and np.isfinite(columns["score"]).all() and (columns["size"] > 0).all()):
        return None
    if (np.abs(np.linalg.norm(columns["rotation"], axis=1) - 1.0) > UNIT_TOLERANCE).any():
        return None
    try:
        if tracking:
            columns["label"] = np.fromiter(
                map(_TRACK_LABEL.__getitem__, map(operator.attrgetter("tracking_name"), boxes)), np.int64, count=n
            )
            columns["attribute"] = np.full(n, -1, dtype=np.int64)
            columns["tracking_id"] = np.asarray(list(map(operator.attrgetter("tracking_id"), boxes)), dtype=object)
            columns["num_pts"] = np.fromiter(map(operator.attrgetter("num_pts"), boxes), np.int64, count=n)
            return tokens, counts, columns
        columns["label"] = np.fromiter(
            map(_LABEL.__getitem__, map(operator.attrgetter("detection_name"), boxes)), np.int64, count=n
        )
        columns["attribute"] = np.fromiter(
            map(_ATTRIBUTE.__getitem__, map(operator.attrgetter("attribute_name"), boxes)), np.int64, count=n
        )
    except KeyError:
        return None
    columns["num_pts"] = np.fromiter(map(operator.attrgetter("num_pts"), boxes), np.int64, count=n)
    return tokens, counts, columns


def _parse_boxes(
    results: Any, where: str, fail, max_boxes: int | None, *, open_vocabulary: bool, tracking: bool = False
) -> tuple[list[str], np.ndarray, dict[str, np.ndarray]]:
    """Turn `{token: [box, ...]}` into column arrays, checking every rule; `fail(msg)` raises.

    Checks run as C-level passes (map, itemgetter, sets of types) over all boxes at once; only when one finds a
    problem does a Python loop look for the first offending entry, to name it.
    """
    if not isinstance(results, dict):
        fail(f"{where}: expected an object keyed by sample token, found {_kind(results)}")
    tokens = list(results)
    lists = list(results.values())
    if set(map(type, lists)) - {list}:
        k = next(i for i, lst in enumerate(lists) if type(lst) is not list)
        fail(f"{where}[{tokens[k]!r}]: expected a list of boxes, found {_kind(lists[k])}")
    counts = np.fromiter(map(len, lists), dtype=np.int64, count=len(lists))
    if max_boxes is not None and len(counts) and counts.max() > max_boxes:
        k = int(np.argmax(counts > max_boxes))
        fail(f"{where}[{tokens[k]!r}]: {counts[k]} boxes, more than the {max_boxes} allowed per sample")
    boxes = list(itertools.chain.from_iterable(lists))
    n = len(boxes)
    starts = np.concatenate([[0], np.cumsum(counts)])

    def entry(flat: int) -> str:
        k = int(np.searchsorted(starts, flat, side="right") - 1)
        return f"{where}[{tokens[k]!r}][{flat - starts[k]}]"

    if set(map(type, boxes)) - {dict}:
        flat = next(i for i, b in enumerate(boxes) if type(b) is not dict)
        fail(f"{entry(flat)}: expected an object, found {_kind(boxes[flat])}")
    values: dict[str, list] = {}
    for name in TRACK_BOX_FIELDS if tracking else BOX_FIELDS:
        try:
            values[name] = list(map(operator.itemgetter(name), boxes))
        except KeyError:
            flat = next(i for i, b in enumerate(boxes) if name not in b)
            if tracking and "detection_name" in boxes[flat]:
                fail(
                    f"{entry(flat)}: missing field '{name}'; this is a detection results file (detection_name, "
                    "detection_score), not tracks: make tracks with `pointglip track` first"
                )
            fail(f"{entry(flat)}: missing field '{name}'")
    # sample_token equals its key (the devkit matches a box against the GT of its own sample_token field)
    expected = list(itertools.chain.from_iterable(itertools.repeat(t, int(c)) for t, c in zip(tokens, counts)))
    if values["sample_token"] != expected:
        i = next(i for i, (a, b) in enumerate(zip(values["sample_token"], expected)) if a != b)
        fail(f"{entry(i)}.sample_token: {values['sample_token'][i]!r} differs from the sample it is listed under")
    columns: dict[str, np.ndarray] = {}
    for name, width in _VECTORS:
        columns[name] = _vectors(values[name], width, lambda i, msg, f=name: fail(f"{entry(i)}.{f}: {msg}"))
    score_field = "tracking_score" if tracking else "detection_score"
    columns["score"] = _vectors(values[score_field], 0, lambda i, msg: fail(f"{entry(i)}.{score_field}: {msg}"))
    size = columns["size"]
    bad_size = np.flatnonzero(~(size > 0).all(axis=1))
    if len(bad_size):
        i = int(bad_size[0])
        fail(f"{entry(i)}.size: sizes must be > 0, found {size[i].tolist()}")
    norm = np.linalg.norm(columns["rotation"], axis=1)
    bad_q = np.flatnonzero(np.abs(norm - 1.0) > UNIT_TOLERANCE)
    if len(bad_q):
        i = int(bad_q[0])
        fail(f"{entry(i)}.rotation: not a unit quaternion (norm {norm[i]:.9g}, tolerance {UNIT_TOLERANCE:g})")
    if tracking:
        names, ids = values["tracking_name"], values["tracking_id"]
        for field_name, vals in (("tracking_name", names), ("tracking_id", ids)):
            if set(map(type, vals)) - {str}:
                i = next(i for i, v in enumerate(vals) if type(v) is not str)
                fail(f"{entry(i)}.{field_name}: expected a string, found {_kind(vals[i])}")
        columns["label"] = _lookup(names, TRACKING_NAMES, lambda i, v: fail(_unknown(entry(i), "tracking_name", v)))
        columns["label"] = np.asarray([DETECTION_NAMES.index(t) for t in TRACKING_NAMES], dtype=np.int64)[
            columns["label"]
        ]
        columns["attribute"] = np.full(n, -1, dtype=np.int64)
        columns["tracking_id"] = np.asarray(ids, dtype=object)
    names, attrs = values.get("detection_name", []), values.get("attribute_name", [])
    for field_name, vals in (("detection_name", names), ("attribute_name", attrs)):
        if set(map(type, vals)) - {str}:
            i = next(i for i, v in enumerate(vals) if type(v) is not str)
            fail(f"{entry(i)}.{field_name}: expected a string, found {_kind(vals[i])}")
    if open_vocabulary:
        known = set(DETECTION_NAMES)
        for i, v in enumerate(names):
            if v in known or not v.strip():
                why = "a nuScenes detection class belongs in 'results'" if v else "an empty class name"
                fail(f"{entry(i)}.detection_name: {v!r} is {why}")
        for i, v in enumerate(attrs):
            if v:
                fail(f"{entry(i)}.attribute_name: {v!r}; open-vocabulary boxes have no attribute (use '')")
        columns["label"] = np.full(n, -1, dtype=np.int64)
        columns["attribute"] = np.full(n, -1, dtype=np.int64)
        columns["detection_name"] = np.asarray(names, dtype=object)
    elif not tracking:
        columns["label"] = _lookup(names, DETECTION_NAMES, lambda i, v: fail(_unknown(entry(i), "detection_name", v)))
        columns["attribute"] = (
            _lookup(attrs, ("", *ATTRIBUTE_NAMES), lambda i, v: fail(_unknown(entry(i), "attribute_name", v))) - 1
        )
    num_pts = list(map(dict.get, boxes, itertools.repeat("num_pts"), itertools.repeat(-1)))
    if set(map(type, num_pts)) - {int}:
        i = next(i for i, v in enumerate(num_pts) if type(v) is not int)
        fail(f"{entry(i)}.num_pts: expected an integer, found {_kind(num_pts[i])}")
    columns["num_pts"] = np.fromiter(num_pts, dtype=np.int64, count=n)
    ext = list(map(dict.get, boxes, itertools.repeat(EXTENSION_BOX)))
    if set(map(type, ext)) - {dict, type(None)}:
        i = next(i for i, v in enumerate(ext) if v is not None and type(v) is not dict)
        fail(f"{entry(i)}.{EXTENSION_BOX}: expected an object, found {_kind(ext[i])}")
    return tokens, counts, columns


def _vectors(values: list, width: int, fail) -> np.ndarray:
    """(N, width) float64 from a list of number lists (width 0: (N,) from numbers); finite, right length."""
    n = len(values)
    if width:
        ok = not (set(map(type, values)) - {list}) and set(map(len, values)) <= {width}
        ok = ok and not (set(map(type, itertools.chain.from_iterable(values))) - {int, float})
    else:
        ok = not (set(map(type, values)) - {int, float})
    if not ok:
        for i, v in enumerate(values):
            if width and (type(v) is not list or len(v) != width):
                fail(i, f"expected a list of {width} numbers, found {_kind(v)}")
            for x in v if width else [v]:
                if type(x) not in (int, float):
                    fail(i, f"expected {'numbers' if width else 'a number'}, found {_kind(x)}")
    if width:
        out = np.fromiter(itertools.chain.from_iterable(values), dtype=np.float64, count=n * width).reshape(n, width)
    else:
        out = np.fromiter(values, dtype=np.float64, count=n)
    bad = np.flatnonzero(~np.isfinite(out).reshape(n, max(width, 1)).all(axis=1))  # n may be 0
    if len(bad):
        i = int(bad[0])
        fail(i, f"NaN or infinity in {values[i]}")
    return out


def _lookup(values: list[str], names: Sequence[str], fail) -> np.ndarray:
    """Index of each value in `names`; `fail(i, value)` for the first unknown one."""
    index = {name: k for k, name in enumerate(names)}
    try:
        return np.fromiter(map(index.__getitem__, values), dtype=np.int64, count=len(values))
    except KeyError:
        i = next(i for i, v in enumerate(values) if v not in index)
        fail(i, values[i])
        raise  # pragma: no cover - fail raises


def _unknown(where: str, field_name: str, value: str) -> str:
    allowed = {"detection_name": DETECTION_NAMES, "tracking_name": TRACKING_NAMES}.get(
        field_name, ("", *ATTRIBUTE_NAMES)
    )
    return f"{where}.{field_name}: unknown name {value!r} (expected one of {', '.join(map(repr, allowed))})"


def _kind(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, (int, float)):
        return f"the number {v}" if not (isinstance(v, float) and math.isnan(v)) else "NaN"
    if isinstance(v, str):
        return f"the string {v[:40]!r}"
    if isinstance(v, list):
        return f"a list of {len(v)}"
    if isinstance(v, dict):
        return "an object"
    return type(v).__name__
