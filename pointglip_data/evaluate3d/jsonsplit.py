"""Cut a large results file into pieces that parse on their own, without parsing it: `split_object_entries`.

A val-sized results file is ~1 GB of JSON; parsed at once it becomes ~7 GB of Python objects. Scanning the bytes for
quotes and brackets (in blocks, with numpy) finds where each sample's entry of the `results` object begins and ends,
so the file can be parsed a few thousand samples at a time and turned into arrays as it goes. Anything unexpected
(not one top-level object, no or two `results` keys, odd separators) returns None and the caller parses the whole
document, which gives the same objects and the parser's own error messages.
"""

from __future__ import annotations

import numpy as np

BLOCK = 1 << 25  # bytes scanned at once
_WS = b" \t\r\n"


def _structure(arr: np.ndarray, max_depth: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions, +1/-1 steps and depth before each bracket outside strings that has a side at depth <= max_depth."""
    pos_out, step_out, before_out = [], [], []
    depth, quotes_before = 0, 0
    for lo in range(0, len(arr), BLOCK):
        seg = arr[lo : lo + BLOCK]
        q = np.flatnonzero(seg == 34) + lo
        if q.size and (arr[np.maximum(q - 1, 0)] == 92).any():
            q = q[~_escaped(arr, q)]
        br = np.flatnonzero((seg == 91) | (seg == 93) | (seg == 123) | (seg == 125))
        bkind = seg[br]
        br += lo
        inside = ((np.searchsorted(q, br) + quotes_before) & 1) == 1
        br, bkind = br[~inside], bkind[~inside]
        step = np.where((bkind == 91) | (bkind == 123), 1, -1).astype(np.int64)
        after = depth + np.cumsum(step)
        before = after - step
        keep = np.minimum(before, after) <= max_depth
        pos_out.append(br[keep])
        step_out.append(step[keep])
        before_out.append(before[keep])
        if len(after):
            depth = int(after[-1])
        quotes_before += len(q)
    return np.concatenate(pos_out), np.concatenate(step_out), np.concatenate(before_out)


def _escaped(arr: np.ndarray, quotes: np.ndarray) -> np.ndarray:
    """Which quote positions are escaped (preceded by an odd run of backslashes)."""
    out = np.zeros(quotes.size, dtype=bool)
    for k in np.flatnonzero((quotes > 0) & (arr[np.maximum(quotes - 1, 0)] == 92)):
        i, run = int(quotes[k]) - 1, 0
        while i >= 0 and arr[i] == 92:
            run += 1
            i -= 1
        out[k] = run % 2 == 1
    return out


def _key_before(raw: bytes, pos: int) -> bytes | None:
    """The object key whose value starts at `pos` (`"key" : <pos>`), or None."""
    i = len(raw[:pos].rstrip(_WS))
    if i == 0 or raw[i - 1 : i] != b":":
        return None
    j = len(raw[: i - 1].rstrip(_WS))
    if raw[j - 1 : j] != b'"':
        return None
    k = raw.rfind(b'"', 0, j - 1)
    return raw[k + 1 : j - 1] if k >= 0 else None


def split_object_entries(
    raw: bytes, key: bytes = b"results", piece_bytes: int = 8 << 20, entry_counts: list[int] | None = None
) -> tuple[bytes, list[tuple[int, int]]] | None:
    """(the document with `key`'s object emptied, [(start, end)] byte spans of its entries) or None.

    Each span holds whole entries (`"token": [...], ...`, about `piece_bytes` long); `b"{" + raw[start:end] + b"}"`
    is a JSON object of them. `entry_counts`, when given, receives the number of entries (containers) of each span:
    a parsed piece with fewer keys holds a key twice.
    """
    arr = np.frombuffer(raw, dtype=np.uint8)
    fast = b"\\" not in raw
    pos, step, before = _brackets(raw, arr, max_depth=2) if fast else _structure(arr, max_depth=2)
    if len(pos) < 2 or before[0] != 0 or step[0] != 1 or raw[: pos[0]].strip(_WS) or raw[pos[0]] != 123:
        return None
    top_close = np.flatnonzero((step < 0) & (before == 1))
    if len(top_close) != 1 or raw[pos[top_close[0]] + 1 :].strip(_WS):
        return None
    opens = np.flatnonzero((step > 0) & (before == 1))
    found = [int(i) for i in opens if _key_before(raw, int(pos[i])) == key]
    if len(found) != 1 or raw[pos[found[0]]] != 123:
        return None
    o = found[0]
    closes = np.flatnonzero((step < 0) & (before == 2) & (np.arange(len(pos)) > o))
    if not len(closes):
        return None
    c = int(closes[0])  # the first bracket returning to depth 1 after the opening closes it
    rs, re = int(pos[o]), int(pos[c])
    inner = np.arange(o + 1, c)
    ends = pos[inner[(step[inner] < 0) & (before[inner] == 3)]]  # ends of the entries' containers
    cuts = ends[np.flatnonzero(np.diff(ends // piece_bytes) > 0)] + 1 if len(ends) > 1 else ends[:0]
    spans, start = [], rs + 1
    for i, cut in enumerate([*map(int, cuts), re]):
        a = start
        while a < cut and raw[a] in _WS:
            a += 1
        if i > 0 and a < cut:
            if raw[a] != 44:  # ","
                return None
            a += 1
            while a < cut and raw[a] in _WS:
                a += 1
            if a == cut:
                return None  # a trailing comma: let the parser say so
        if a < cut:
            spans.append((a, cut))
        start = cut
    if fast:
        # brackets were counted without knowing which lie in strings: every cut must lie outside one (an even number
        # of quotes before it; with no backslash in the file, every quote opens or closes a string). A bracket in a
        # string that shifted the depth then leaves a piece that does not parse, and the caller parses it all.
        marks = sorted({rs, re, *(x for span in spans for x in span)})
        quotes, prev = 0, 0
        for m in marks:
            quotes += raw.count(b'"', prev, m)
            prev = m
            if quotes & 1:
                return None
    if entry_counts is not None:
        entry_counts[:] = [int(np.searchsorted(ends, b) - np.searchsorted(ends, a)) for a, b in spans]
    return raw[:rs] + b"{}" + raw[re + 1 :], spans


_BRACKETS = bytes(c if c in (91, 93, 123, 125) else 0 for c in range(256))


def _brackets(raw: bytes, arr: np.ndarray, max_depth: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Like `_structure`, counting every bracket (strings not excluded): one C pass (bytes.translate) and a nonzero."""
    pos = np.flatnonzero(np.frombuffer(raw.translate(_BRACKETS), dtype=np.uint8))
    kind = arr[pos]
    step = np.where((kind == 91) | (kind == 123), 1, -1).astype(np.int64)
    after = np.cumsum(step)
    before = after - step
    keep = np.minimum(before, after) <= max_depth
    return pos[keep], step[keep], before[keep]
