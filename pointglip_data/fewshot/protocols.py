"""The sampling protocols as pure functions over arrays of sampling units (images, or groups of images).

- `take_instances`: the TFA rule for one class: visit units in a seeded order and take a unit (all of its boxes of
  the class) only while the total stays at most K, until exactly K; a subset-sum look-ahead skips units that would
  make exactly K unreachable, so the walk never dead-ends (TFA's own loop can spin forever there) and stops at the
  closest total below K only when K cannot be reached at all.
- `first_k_per_class`: GLIP's in-code sampler: walking the seeded order, a unit is taken while any class in it still
  has fewer than K units; this equals "the first K units holding each class", computed here with one cumsum.
- `take_percent`: a seeded p% prefix of the order, optionally stratified so every class keeps one unit.
- `hold_out`: a seeded validation prefix of at least N images.

Every random choice comes from `unit_order(seed, stream, candidates)`, a permutation drawn by an explicit numpy
Generator over candidates that are sorted first.
"""

from __future__ import annotations

import numpy as np

# Stream tags keep the protocols' random draws independent of each other for one seed.
STREAM_INSTANCES = 1
STREAM_IMAGES = 2
STREAM_PERCENT = 3
STREAM_VALIDATION = 4


def unit_order(seed: int, stream: tuple[int, ...], candidates: np.ndarray) -> np.ndarray:
    """A seeded permutation of `candidates` ((P,) int64 unit indices), sorted before shuffling so the result depends
    only on the set of candidates, the seed and the stream."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), *map(int, stream)]))
    return rng.permutation(np.sort(np.asarray(candidates, dtype=np.int64)))


def take_instances(
    counts_per_unit: np.ndarray, order: np.ndarray, k: int, already: np.ndarray | None = None
) -> tuple[np.ndarray, int]:
    """Units to take so that the class has exactly `k` boxes (or the most reachable below `k`).

    counts_per_unit: (U,) int64, non-crowd boxes of the class per unit. order: (P,) int64, the visiting order.
    already: (U,) bool units taken by a smaller nested split (kept). Returns (taken (U,) bool, total boxes).
    A unit is visited in order and taken when its boxes fit in what is still needed and the rest can still be made
    exactly from the units after it.
    """
    taken = np.zeros(len(counts_per_unit), dtype=bool) if already is None else already.copy()
    have = int(counts_per_unit[taken].sum())
    need = k - have
    if need <= 0:
        return taken, have
    sizes_in_order = counts_per_unit[order]
    fits = ~taken[order] & (sizes_in_order >= 1) & (sizes_in_order <= need)
    units = order[fits]
    sizes = sizes_in_order[fits]
    reach = _SuffixSubsetSums(sizes, need)
    target = need if (reach[0] >> need) & 1 else reach[0].bit_length() - 1
    remaining = target
    i = 0
    while remaining and i < len(sizes):
        size = int(sizes[i])
        if size <= remaining and (reach[i + 1] >> (remaining - size)) & 1:
            taken[units[i]] = True
            remaining -= size
        i += 1
    return taken, have + target


class _SuffixSubsetSums:
    """reach[i]: bitset (a Python int) of the totals <= limit that some subset of sizes[i:] makes; reach[n] = {0}.

    Built from the end; once every total 0..limit is reachable, all earlier suffixes are too, so it stops there and
    stores only the suffixes after that point (the walk rarely needs more than the first few entries)."""

    def __init__(self, sizes: np.ndarray, limit: int) -> None:
        n = len(sizes)
        self.full = (1 << (limit + 1)) - 1
        tail = [1]  # reach[n], then reach[n - 1], ... built backwards
        bits = 1
        i = n
        while i > 0 and bits != self.full:
            i -= 1
            bits = (bits | (bits << int(sizes[i]))) & self.full
            tail.append(bits)
        self.tail = tail[::-1]  # reach[first .. n]
        self.first = n + 1 - len(self.tail)

    def __getitem__(self, i: int) -> int:
        return self.full if i < self.first else self.tail[i - self.first]


def first_k_per_class(presence_in_order: np.ndarray, k: int) -> np.ndarray:
    """GLIP's few-shot walk: (P,) bool, which of the ordered units are taken.

    presence_in_order: (P, C) bool, unit p (in visiting order) holds class c. A unit is taken when it is among the
    first `k` units holding at least one of its classes; every class in a taken unit is counted.
    """
    rank = np.cumsum(presence_in_order, axis=0, dtype=np.int64)
    return np.asarray((presence_in_order & (rank <= k)).any(axis=1))


def percent_count(num_units: int, percent: float) -> int:
    """How many of `num_units` units make `percent` %: rounded half up, at least one."""
    return max(1, int(np.floor(num_units * float(percent) / 100.0 + 0.5)))


def take_percent(order: np.ndarray, n: int, presence_in_order: np.ndarray | None = None) -> np.ndarray:
    """(P,) bool over the ordered units: the first `n`; with `presence_in_order` ((P, C) bool), stratified: the first
    unit holding each class that occurs is always in, topped up with the earliest other units to `n` in all (more
    than `n` only when the classes alone need more units). The same order gives nested sets for growing `n`."""
    chosen = np.zeros(len(order), dtype=bool)
    if presence_in_order is None:
        chosen[:n] = True
        return chosen
    occurs = presence_in_order.any(axis=0)
    first = presence_in_order.argmax(axis=0)[occurs]
    chosen[first] = True
    others_needed = n - int(chosen.sum())
    if others_needed > 0:
        rank_among_others = np.cumsum(~chosen)
        chosen |= ~chosen & (rank_among_others <= others_needed)
    return chosen


def hold_out(order: np.ndarray, images_per_unit: np.ndarray, num_images: int) -> np.ndarray:
    """(P,) bool over the ordered units: the shortest prefix holding at least `num_images` images.

    images_per_unit: (U,) int64 images in each unit (1 without grouping)."""
    held_images = np.cumsum(images_per_unit[order])
    stop = int(np.searchsorted(held_images, num_images)) + 1
    chosen = np.zeros(len(order), dtype=bool)
    chosen[:stop] = True
    return chosen
