"""Property tests over random COCO files: exact K when possible and never more, nesting, no overlap with the
validation set, crowd never counts, same seed -> same bytes, different seeds -> different splits.

Every check re-counts from the split COCO dicts themselves, not from the sampler's own statistics.
"""

from __future__ import annotations

import warnings
from collections import Counter, defaultdict

from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from pointglip_data.errors import UsageError
from pointglip_data.fewshot import FewshotConfig, make_splits
from pointglip_data.io.jsonio import dumps_json

PROPS = settings(max_examples=60, deadline=None, derandomize=True)


@st.composite
def coco_files(draw, max_images: int = 16, max_classes: int = 4):
    """A random, valid COCO detection dict: unordered non-contiguous ids, crowd boxes, a grouping field; every
    category has at least one non-crowd box."""
    n_cat = draw(st.integers(1, max_classes))
    n_img = draw(st.integers(2, max_images))
    cat_ids = draw(st.lists(st.integers(1, 90), min_size=n_cat, max_size=n_cat, unique=True))
    img_ids = draw(st.lists(st.integers(1, 10_000), min_size=n_img, max_size=n_img, unique=True))
    n_groups = draw(st.integers(1, n_img))
    images = [
        {
            "id": i,
            "file_name": f"img{i}.png",
            "width": 64,
            "height": 48,
            "sample_token": f"s{draw(st.integers(0, n_groups - 1))}",
        }
        for i in img_ids
    ]
    anns = []
    for i in img_ids:
        for cat, crowd in draw(
            st.lists(st.tuples(st.sampled_from(cat_ids), st.sampled_from([0, 0, 0, 0, 1])), max_size=5)
        ):
            anns.append((i, cat, crowd))
    for cat in cat_ids:  # no empty category
        anns.append((draw(st.sampled_from(img_ids)), cat, 0))
    order = draw(st.permutations(range(len(anns))))
    ann_ids = draw(st.lists(st.integers(1, 100_000), min_size=len(anns), max_size=len(anns), unique=True))
    annotations = [
        {
            "id": ann_ids[j],
            "image_id": anns[j][0],
            "category_id": anns[j][1],
            "bbox": [1.0, 2.0, 3.5, 4.0],
            "area": 14.0,
            "iscrowd": anns[j][2],
        }
        for j in order
    ]
    categories = [{"id": c, "name": f"class{c}"} for c in cat_ids]
    return {"images": images, "annotations": annotations, "categories": categories}


def run(coco, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return make_splits(coco, FewshotConfig(**kw))


# What a hold-out may leave behind in a tiny random file: the run refuses cleanly, and the example is discarded.
HOLDOUT_REFUSALS = (
    "leaves no",
    "none would be left",
    "every image",
    "every sampled category is empty",
    "has no non-crowd boxes",
)


def run_with_holdout(coco, **kw):
    try:
        return run(coco, skip_empty_classes=True, **kw)
    except UsageError as exc:
        if not any(r in str(exc) for r in HOLDOUT_REFUSALS):
            raise
        assume(False)


def source_index(coco):
    """image id -> {category id: non-crowd box count}, and image id -> group."""
    counts: dict[int, Counter] = defaultdict(Counter)
    for a in coco["annotations"]:
        if not a["iscrowd"]:
            counts[a["image_id"]][a["category_id"]] += 1
    return counts, {im["id"]: im["sample_token"] for im in coco["images"]}


def taken_for_class(split_coco, cat):
    """Source images the split carries class `cat`'s boxes for, and the number of those boxes (crowd excluded)."""
    src_of = {im["id"]: im.get("source_image_id", im["id"]) for im in split_coco["images"]}
    boxes = [a for a in split_coco["annotations"] if a["category_id"] == cat and not a["iscrowd"]]
    return {src_of[a["image_id"]] for a in boxes}, len(boxes)


def subset_sums(values):
    sums = {0}
    for v in values:
        sums |= {s + v for s in sums}
    return sums


@PROPS
@given(
    coco=coco_files(),
    nested=st.booleans(),
    mode=st.sampled_from(["union", "target-only"]),
    val=st.sampled_from([None, 2]),
    seed=st.integers(0, 50),
)
def test_instances_exactly_k_when_possible_never_more(coco, nested, mode, val, seed):
    shots = (1, 2, 3, 5)
    res = run_with_holdout(
        coco, protocol="instances", shots=shots, seeds=(seed,), nested=nested, multi_class=mode, val_images=val
    )
    counts, _ = source_index(coco)
    held = {im["id"] for im in res.validation["images"]} if res.validation else set()
    for cat in (c["id"] for c in coco["categories"]):
        pool = {i: n[cat] for i, n in counts.items() if n[cat] and i not in held}
        prev_images: set[int] = set()
        for k in shots:
            split = res[f"instances_{k}shot_seed{seed}"]
            images, boxes = taken_for_class(split.coco, cat)
            assert boxes <= k
            # All of the class's boxes in a taken image are taken (TFA takes an image's boxes of the class together).
            assert boxes == sum(pool[i] for i in images)
            base = prev_images if nested else set()
            have = sum(pool[i] for i in base)
            best = max(have + s for s in subset_sums(n for i, n in pool.items() if i not in base) if have + s <= k)
            assert boxes == best, (cat, k, boxes, best)
            if nested:
                assert prev_images <= images
            stats = next(c for c in split.stats["classes"] if c["id"] == cat)
            assert stats["boxes"] == boxes
            # A class the hold-out emptied is skipped (not sampled); every sampled class reports its shortfall.
            assert stats["short"] == (k - boxes if stats["sampled"] else None)
            assert stats["sampled"] or not pool
            prev_images = images


@PROPS
@given(
    coco=coco_files(),
    protocol=st.sampled_from(["instances", "images", "percent"]),
    grouped=st.booleans(),
    seed=st.integers(0, 50),
)
def test_nested_splits_lie_inside_larger_ones(coco, protocol, grouped, seed):
    res = run(
        coco,
        protocol=protocol,
        shots=(1, 2, 4),
        percents=(10, 30, 60),
        seeds=(seed, seed + 1),
        nested=True,
        group_by="sample_token" if grouped else None,
    )
    for s in (seed, seed + 1):
        chain = [sp for sp in res.splits if sp.seed == s]
        assert [sp.value for sp in chain] == sorted(sp.value for sp in chain)
        for small, large in zip(chain, chain[1:]):
            assert {im["id"] for im in small.coco["images"]} <= {im["id"] for im in large.coco["images"]}
            assert {a["id"] for a in small.coco["annotations"]} <= {a["id"] for a in large.coco["annotations"]}


@PROPS
@given(
    coco=coco_files(),
    protocol=st.sampled_from(["instances", "images", "percent"]),
    grouping=st.sampled_from(["none", "both", "hold-out only"]),
    data=st.data(),
)
def test_no_split_touches_the_validation_set(coco, protocol, grouping, data):
    n_val = data.draw(st.integers(1, len(coco["images"]) - 1))
    grouped = grouping != "none"
    kw = dict(
        protocol=protocol,
        shots=(1, 3),
        percents=(50, 100),
        seeds=(0, 1),
        val_images=n_val,
        val_seed=data.draw(st.integers(0, 9)),
        group_by="sample_token" if grouping == "both" else None,
        val_group_by="sample_token" if grouping == "hold-out only" else None,
    )
    res = run_with_holdout(coco, **kw)
    _, group_of = source_index(coco)
    val_ids = {im["id"] for im in res.validation["images"]}
    val_groups = {group_of[i] for i in val_ids}
    assert len(val_ids) >= n_val
    for split in res.splits:
        ids = {im["id"] for im in split.coco["images"]}
        assert not ids & val_ids
        if grouped:
            assert not {group_of[i] for i in ids} & val_groups
        assert split.stats["validation_overlap"] == {"images": 0, "groups": 0 if grouped else None}


@PROPS
@given(coco=coco_files(), protocol=st.sampled_from(["instances", "images", "percent"]), seed=st.integers(0, 50))
def test_crowd_boxes_never_count_and_stay_in_kept_images(coco, protocol, seed):
    kw = dict(protocol=protocol, shots=(1, 3), percents=(40,), seeds=(seed,), stratify=protocol == "percent")
    with_crowd = run(coco, **kw)
    no_crowd = dict(coco, annotations=[a for a in coco["annotations"] if not a["iscrowd"]])
    without = run(no_crowd, **kw)
    for a, b in zip(with_crowd.splits, without.splits):
        boxes_a = sorted(x["id"] for x in a.coco["annotations"] if not x["iscrowd"])
        boxes_b = sorted(x["id"] for x in b.coco["annotations"])
        assert boxes_a == boxes_b  # the selection ignores crowd boxes entirely
        if protocol != "percent":  # percent splits may keep images without boxes; shots never pick crowd-only images
            assert {i["id"] for i in a.coco["images"]} == {i["id"] for i in b.coco["images"]}
        kept = {i["id"] for i in a.coco["images"]}
        crowd_in_kept = sorted(x["id"] for x in coco["annotations"] if x["iscrowd"] and x["image_id"] in kept)
        assert sorted(x["id"] for x in a.coco["annotations"] if x["iscrowd"]) == crowd_in_kept
        assert a.stats["crowd"] == len(crowd_in_kept)


@PROPS
@given(
    coco=coco_files(),
    protocol=st.sampled_from(["instances", "images", "percent"]),
    seed=st.integers(0, 1000),
    data=st.data(),
)
def test_same_seed_same_bytes_whatever_the_record_order(coco, protocol, seed, data):
    kw = dict(protocol=protocol, shots=(1, 3), percents=(25,), seeds=(seed,), val_images=1)
    first = run_with_holdout(coco, **kw)
    again = run_with_holdout(coco, **kw)
    for a, b in zip(first.splits, again.splits):
        assert dumps_json(a.coco) == dumps_json(b.coco)
    assert dumps_json(first.manifest()) == dumps_json(again.manifest())
    shuffled = dict(
        coco,
        images=data.draw(st.permutations(coco["images"])),
        annotations=data.draw(st.permutations(coco["annotations"])),
    )
    other = run_with_holdout(shuffled, **kw)
    for a, b in zip(first.splits, other.splits):  # sorted before sampling: record order does not matter
        assert dumps_json({**a.coco, "info": None}) == dumps_json({**b.coco, "info": None})


def _box(ann_id: int, image_id: int, category_id: int) -> dict:
    return {
        "id": ann_id,
        "image_id": image_id,
        "category_id": category_id,
        "bbox": [1.0, 2.0, 3.5, 4.0],
        "area": 14.0,
        "iscrowd": 0,
    }


# Class 1 is in both images, but class 2 is only in image 1 and class 3 only in image 2: every 1-shot split is both
# images, whatever the seed. Counting "images that hold class 1" (2 > 1) took it for a choice.
FORCED_BY_OTHER_CLASSES = {
    "images": [{"id": i, "file_name": f"img{i}.png", "width": 64, "height": 48, "sample_token": "s0"} for i in (1, 2)],
    "annotations": [_box(1, 2, 1), _box(2, 2, 1), _box(3, 1, 1), _box(4, 1, 2), _box(5, 2, 3)],
    "categories": [{"id": c, "name": f"class{c}"} for c in (1, 2, 3)],
}


def free_choices(coco, protocol: str) -> int:
    """How many different splits the seed can pick between, as a lower bound that no other class can take away.

    percent: 1 image of n, n choices. instances / images (K = 1): the most images any class could be picked from
    that hold no other class (a pick another class forces may also satisfy this one, so impure images do not count).
    """
    if protocol == "percent":
        return len(coco["images"])
    counts, _ = source_index(coco)

    def can_pick(n: int) -> bool:  # single-box images (instances), any image holding the class (images)
        return n == 1 if protocol == "instances" else n >= 1

    has_crowd = {a["image_id"] for a in coco["annotations"] if a["iscrowd"]}
    pure = {i: next(iter(n)) for i, n in counts.items() if len(+n) == 1 and i not in has_crowd}
    return max(
        (sum(1 for i, c in pure.items() if c == cat["id"] and can_pick(counts[i][c])) for cat in coco["categories"]),
        default=0,
    )


@PROPS
@given(coco=coco_files(max_images=14), protocol=st.sampled_from(["instances", "images", "percent"]))
@example(coco=FORCED_BY_OTHER_CLASSES, protocol="images")
def test_different_seeds_give_different_splits(coco, protocol):
    if free_choices(coco, protocol) < 2:
        return
    n = len(coco["images"])
    pct = 100.0 / n if protocol == "percent" else 1
    res = run(coco, protocol=protocol, shots=(1,), percents=(pct,), seeds=tuple(range(24)), classes=None)
    distinct = {dumps_json({**s.coco, "info": None}) for s in res.splits}
    assert len(distinct) >= 2
