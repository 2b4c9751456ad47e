"""The samplers against the reference algorithms they implement (TFA's greedy walk, GLIP's image walk) and brute force."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pointglip_data.fewshot.protocols import (
    first_k_per_class,
    hold_out,
    percent_count,
    take_instances,
    take_percent,
    unit_order,
)

FAST = settings(max_examples=150, deadline=None, derandomize=True)


def tfa_greedy(counts: np.ndarray, order: np.ndarray, k: int, already=None):
    """TFA's rule (prepare_coco_few_shot.py), one pass over the order: take an image when its boxes still fit in K."""
    taken = np.zeros(len(counts), bool) if already is None else already.copy()
    total = int(counts[taken].sum())
    for u in order:
        if total == k:
            break
        if not taken[u] and counts[u] >= 1 and total + counts[u] <= k:
            taken[u] = True
            total += int(counts[u])
    return taken, total


def glip_walk(classes_per_unit: list[set[int]], order: np.ndarray, k: int, num_classes: int) -> set[int]:
    """GLIP's COCODataset few_shot loop: take an image if any of its classes is still needed; count all its classes."""
    freq = [k] * num_classes
    taken = set()
    for u in order.tolist():
        cats = classes_per_unit[u]
        if any(freq[c] > 0 for c in cats):
            taken.add(u)
            for c in cats:
                freq[c] -= 1
    return taken


def reachable_totals(sizes) -> set[int]:
    sums = {0}
    for s in sizes:
        sums |= {t + s for t in sums}
    return sums


counts_lists = st.lists(st.integers(min_value=0, max_value=6), min_size=0, max_size=9)


@FAST
@given(counts=counts_lists, k=st.integers(1, 12), seed=st.integers(0, 1000))
def test_instances_exact_when_reachable_never_more(counts, k, seed):
    counts = np.array(counts, dtype=np.int64)
    order = unit_order(seed, (1,), np.flatnonzero(counts > 0))
    taken, total = take_instances(counts, order, k)
    assert total == int(counts[taken].sum())
    assert total <= k
    best = max(t for t in reachable_totals(counts[counts > 0].tolist()) if t <= k)
    assert total == best  # exactly k when any subset makes k, else the closest total below


@FAST
@given(counts=counts_lists, k=st.integers(1, 12), seed=st.integers(0, 1000))
def test_instances_matches_tfa_whenever_tfa_reaches_k(counts, k, seed):
    counts = np.array(counts, dtype=np.int64)
    order = unit_order(seed, (1,), np.flatnonzero(counts > 0))
    tfa_taken, tfa_total = tfa_greedy(counts, order, k)
    ours, total = take_instances(counts, order, k)
    if tfa_total == k:
        assert np.array_equal(ours, tfa_taken)
    assert total >= tfa_total


@FAST
@given(
    counts=counts_lists, ks=st.lists(st.integers(1, 12), min_size=2, max_size=4, unique=True), seed=st.integers(0, 99)
)
def test_instances_nested_levels_grow_and_stay_exact(counts, ks, seed):
    counts = np.array(counts, dtype=np.int64)
    order = unit_order(seed, (1,), np.flatnonzero(counts > 0))
    prev = None
    for k in sorted(ks):
        taken, total = take_instances(counts, order, k, prev)
        if prev is not None:
            assert np.all(taken[prev])  # nesting
            rest = counts[~prev & (counts > 0)].tolist()
            have = int(counts[prev].sum())
            best = max(have + t for t in reachable_totals(rest) if have + t <= k) if have <= k else have
            assert total == best
        assert total <= k
        prev = taken


def test_instances_look_ahead_avoids_tfa_dead_end():
    # TFA visiting [2 boxes, 3 boxes] for K=3 takes the 2 and is stuck (its loop would spin forever); we take the 3.
    counts = np.array([2, 3])
    order = np.array([0, 1])
    assert tfa_greedy(counts, order, 3)[1] == 2
    taken, total = take_instances(counts, order, 3)
    assert total == 3 and taken.tolist() == [False, True]


def test_instances_unreachable_takes_closest_below():
    taken, total = take_instances(np.array([2, 2, 5]), np.array([2, 0, 1]), 3)
    assert total == 2 and int(taken.sum()) == 1
    taken, total = take_instances(np.array([4, 5]), np.array([0, 1]), 3)
    assert total == 0 and not taken.any()


def test_instances_long_tail_stays_fast_and_exact():
    # 200k candidate units (a nuScenes-sized class): the subset-sum look-ahead saturates and stops early.
    rng = np.random.default_rng(0)
    counts = rng.integers(1, 8, size=200_000)
    order = unit_order(0, (1, 1), np.arange(len(counts)))
    taken, total = take_instances(counts, order, 30)
    assert total == 30 == int(counts[taken].sum())


@FAST
@given(
    presence=st.lists(st.lists(st.booleans(), min_size=3, max_size=3), min_size=0, max_size=14),
    k=st.integers(1, 4),
    seed=st.integers(0, 1000),
)
def test_images_sampler_equals_glip_walk(presence, k, seed):
    pres = np.array(presence, dtype=bool).reshape(len(presence), 3)
    classes = [set(np.flatnonzero(row).tolist()) for row in pres]
    order = unit_order(seed, (2,), np.arange(len(pres)))
    ours = set(order[first_k_per_class(pres[order], k)].tolist())
    assert ours == glip_walk(classes, order, k, 3)


@FAST
@given(n=st.integers(1, 60), ps=st.lists(st.floats(0.5, 100), min_size=1, max_size=4), seed=st.integers(0, 50))
def test_percent_nested_sizes_and_stratified_cover(n, ps, seed):
    rng = np.random.default_rng(seed)
    presence = rng.random((n, 4)) < 0.15
    order = unit_order(seed, (3,), np.arange(n))
    prev_plain = prev_strat = None
    for p in sorted(ps):
        m = percent_count(n, p)
        plain = take_percent(order, m)
        strat = take_percent(order, m, presence[order])
        assert plain.sum() == m
        held = presence[order][strat].any(axis=0)
        assert np.array_equal(held, presence.any(axis=0))  # every class that exists keeps a unit
        needed = len(set(presence[order].argmax(axis=0)[presence.any(axis=0)].tolist()))
        assert strat.sum() == max(m, needed)
        if prev_plain is not None:
            assert np.all(plain[prev_plain]) and np.all(strat[prev_strat])
        prev_plain, prev_strat = plain, strat


def test_percent_count_rounds_half_up_and_keeps_one():
    assert percent_count(1000, 1) == 10
    assert percent_count(250, 1) == 3  # 2.5 -> 3
    assert percent_count(10, 1) == 1  # 0.1 -> at least one
    assert percent_count(7, 100) == 7


def test_hold_out_takes_whole_units_until_enough_images():
    sizes = np.array([6, 6, 6, 6])
    order = np.array([3, 1, 0, 2])
    chosen = hold_out(order, sizes, 7)
    assert chosen.tolist() == [True, True, False, False]
    assert hold_out(order, sizes, 6).tolist() == [True, False, False, False]


def test_unit_order_depends_only_on_the_candidate_set_and_seed():
    a = unit_order(5, (1, 2), np.array([9, 3, 7, 1]))
    b = unit_order(5, (1, 2), np.array([1, 7, 3, 9]))
    assert np.array_equal(a, b)
    assert sorted(a.tolist()) == [1, 3, 7, 9]
    orders = {tuple(unit_order(s, (1, 2), np.arange(8)).tolist()) for s in range(10)}
    assert len(orders) == 10


@pytest.mark.parametrize("counts,k", [([1, 1, 1, 1], 2), ([3, 1, 2, 2], 4)])
def test_instances_choice_is_uniform_enough_across_seeds(counts, k):
    counts = np.array(counts)
    picks = set()
    for seed in range(30):
        taken, total = take_instances(counts, unit_order(seed, (1,), np.arange(len(counts))), k)
        assert total == k
        picks.add(tuple(np.flatnonzero(taken).tolist()))
    exact = [c for r in range(1, 5) for c in itertools.combinations(range(4), r) if counts[list(c)].sum() == k]
    assert len(picks) >= min(3, len(exact))
