"""Prompts: class names joined into one caption, and each name's character span in it (no torch needed).

GLIP joins names with ". " ("car. truck. traffic cone"); the PointGLIP paper with ", ". A user prompt may use
either separator; names are matched to classes case-insensitively with runs of spaces collapsed.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from pointglip_data.errors import UsageError

SEPARATORS = (". ", ", ")
_SPLIT = re.compile(r"[.,;\n]")


def normalize_name(name: str) -> str:
    """The form names are compared in: lower case, single spaces, no surrounding punctuation."""
    return " ".join(name.lower().replace("_", " ").split()).strip(" .,;")


def parse_prompt(prompt: str) -> list[str]:
    """Split a user prompt ("car. truck, traffic cone") into names; an empty prompt or duplicate name is an error."""
    names = [normalize_name(part) for part in _SPLIT.split(prompt)]
    names = [n for n in names if n]
    if not names:
        raise UsageError(f"prompt {prompt!r} names no class: give class names separated by '. ' or ', '")
    seen: set[str] = set()
    for n in names:
        if n in seen:
            raise UsageError(f"prompt {prompt!r} names {n!r} twice")
        seen.add(n)
    return names


@dataclass(frozen=True)
class Caption:
    """A caption built from class names: `text`, and `spans[i] = (start, end)` character offsets of `names[i]`."""

    names: tuple[str, ...]
    text: str
    spans: tuple[tuple[int, int], ...]


def build_caption(names: list[str] | tuple[str, ...], separator: str = ". ") -> Caption:
    """Join names with `separator` (GLIP's ". " or the paper's ", ") and record each name's character span."""
    if separator not in SEPARATORS:
        raise UsageError(f"prompt separator {separator!r} is not one of {list(SEPARATORS)}")
    if not names:
        raise UsageError("a caption needs at least one class name")
    parts: list[str] = []
    spans: list[tuple[int, int]] = []
    pos = 0
    for i, name in enumerate(names):
        if i:
            parts.append(separator)
            pos += len(separator)
        spans.append((pos, pos + len(name)))
        parts.append(name)
        pos += len(name)
    # GLIP ends the caption with the separator's full stop too, so every name is followed by punctuation.
    text = "".join(parts) + separator.strip()
    return Caption(tuple(names), text, tuple(spans))
