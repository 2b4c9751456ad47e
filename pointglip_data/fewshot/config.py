"""The settings of one `fewshot` run: a frozen dataclass validated at construction, recorded in every output.

`parse_int_list("0-9,30")` and `parse_percent_list("1,2,5")` turn the CLI's list syntax into tuples.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from pointglip_data.errors import UsageError

PROTOCOLS = ("instances", "images", "percent")
MULTI_CLASS_MODES = ("union", "target-only")

# Bump when a sampler would choose differently for the same input, arguments and seed.
SAMPLER_VERSION = "1"


@dataclass(frozen=True)
class FewshotConfig:
    """How to make the splits.

    protocol: "instances" (TFA/DeFRCN: exactly K boxes per class), "images" (GLIP/ODinW: K images per class, all
        their boxes) or "percent" (p% of the images, all their boxes).
    shots: the K values (instances, images); percents: the p values in (0, 100] (percent).
    seeds: one split per (K or p, seed). nested: for one seed, smaller splits lie inside larger ones (as TFA).
    multi_class: for "instances", whether an image taken for several classes is one entry with the union of the taken
        boxes ("union", DeFRCN) or one entry per class carrying only that class's boxes ("target-only", TFA).
    classes: names or ids of the classes to sample (None: all categories). stratify: percent splits keep at least one
        image of every sampled class. strict: fail instead of warning when a class cannot get K.
    group_by: an image field (e.g. "sample_token"); images sharing its value are sampled as one unit.
    val_images / val_split: a held-out validation set (N sampled images, or a COCO file) no training split touches;
        val_key: the image field that identifies an image across files (val_split); val_seed: seeds the hold-out;
        val_group_by: the hold-out keeps images sharing this field's value together (default: group_by).
    skip_empty_classes: drop sampled classes that have no non-crowd box (with a warning) instead of failing.
    """

    protocol: str = "instances"
    shots: tuple[int, ...] = (1, 3, 5, 10)
    percents: tuple[float, ...] = ()
    seeds: tuple[int, ...] = (0,)
    nested: bool = True
    multi_class: str = "union"
    classes: tuple[str, ...] | None = None
    stratify: bool = False
    strict: bool = False
    group_by: str | None = None
    val_images: int | None = None
    val_split: Path | None = None
    val_key: str = "file_name"
    val_seed: int = 0
    val_group_by: str | None = None
    skip_empty_classes: bool = False

    def __post_init__(self) -> None:
        if self.protocol not in PROTOCOLS:
            raise UsageError(f"unknown protocol '{self.protocol}' (choose from {', '.join(PROTOCOLS)})")
        if self.multi_class not in MULTI_CLASS_MODES:
            raise UsageError(f"unknown --multi-class '{self.multi_class}' (choose from {', '.join(MULTI_CLASS_MODES)})")
        object.__setattr__(self, "shots", _sorted_unique(self.shots))
        object.__setattr__(self, "percents", _sorted_unique(self.percents))
        object.__setattr__(self, "seeds", tuple(dict.fromkeys(int(s) for s in self.seeds)))
        if self.protocol == "percent":
            if not self.percents:
                raise UsageError("--percent needs at least one value in (0, 100]")
            for p in self.percents:
                if not (isinstance(p, (int, float)) and math.isfinite(p) and 0 < p <= 100):
                    raise UsageError(f"percent {p} is outside (0, 100]")
        else:
            if not self.shots:
                raise UsageError("--shots needs at least one K > 0")
            for k in self.shots:
                if isinstance(k, bool) or not isinstance(k, int) or k <= 0:
                    raise UsageError(f"K must be a positive integer, got {k!r} (--shots)")
        if not self.seeds:
            raise UsageError("--seeds needs at least one seed")
        for s in self.seeds:
            if s < 0:
                raise UsageError(f"seeds must be >= 0, got {s} (--seeds)")
        if self.val_images is not None and self.val_split is not None:
            raise UsageError("--val-images and --val-split exclude each other; pass one")
        if self.val_images is not None and (isinstance(self.val_images, bool) or self.val_images <= 0):
            raise UsageError(f"--val-images must be a positive integer, got {self.val_images}")
        if self.val_seed < 0:
            raise UsageError(f"--val-seed must be >= 0, got {self.val_seed}")
        if self.classes is not None:
            names = tuple(str(c).strip() for c in self.classes)
            if not names or any(not n for n in names):
                raise UsageError("--classes needs a comma-separated list of class names or ids")
            object.__setattr__(self, "classes", tuple(dict.fromkeys(names)))
        for flag, value in (("--group-by", self.group_by), ("--val-group-by", self.val_group_by)):
            if value is not None and not str(value).strip():
                raise UsageError(f"{flag} needs an image field name")
        if self.val_group_by is not None and self.val_images is None and self.val_split is None:
            raise UsageError("--val-group-by needs --val-images or --val-split")
        if self.val_split is not None:
            object.__setattr__(self, "val_split", Path(self.val_split))

    @property
    def values(self) -> tuple[float, ...] | tuple[int, ...]:
        """The K values or the percents, in ascending order."""
        return self.percents if self.protocol == "percent" else self.shots

    def to_record(self) -> dict[str, Any]:
        """The settings as written into outputs (paths reduced to their file name, so outputs do not depend on
        where the input sits)."""
        rec = asdict(self)
        rec["shots"] = list(self.shots) if self.protocol != "percent" else []
        rec["percents"] = list(self.percents) if self.protocol == "percent" else []
        rec["seeds"] = list(self.seeds)
        rec["classes"] = list(self.classes) if self.classes is not None else None
        rec["val_split"] = self.val_split.name if self.val_split is not None else None
        if self.protocol != "instances":
            rec["multi_class"] = None
        return rec


def _sorted_unique(values) -> tuple:
    return tuple(sorted(set(values)))


MAX_LIST_VALUES = 1000  # each value of --shots / --seeds is at least one split file: "0-99999999" is a typo


def parse_int_list(text: str, what: str, *, limit: int = MAX_LIST_VALUES) -> tuple[int, ...]:
    """Parse "1,3,10", "0-9" or a mix ("0-2,10") into a tuple of ints, in the given order, duplicates dropped.

    More than `limit` values (ranges are sized before they are expanded) is a UsageError naming `what`.
    """
    out: list[int] = []
    for part in (p.strip() for p in str(text).split(",")):
        if not part:
            raise UsageError(f"{what}: empty item in '{text}'")
        lo, sep, hi = part.partition("-")
        try:
            if sep and lo:
                a, b = int(lo), int(hi)
                if b < a:
                    raise UsageError(f"{what}: range '{part}' runs backwards")
                if len(out) + (b - a + 1) > limit:
                    raise UsageError(
                        f"{what}: '{part}' expands to {b - a + 1:,} values; one run takes at most {limit:,} "
                        "(each is a split file)"
                    )
                out.extend(range(a, b + 1))
            else:
                out.append(int(part))
                if len(out) > limit:
                    raise UsageError(f"{what}: more than {limit:,} values; one run takes at most {limit:,}")
        except UsageError:
            raise  # a UsageError is a ValueError too: keep its own message
        except ValueError:
            raise UsageError(f"{what}: '{part}' is not an integer or a range like 0-9") from None
    return tuple(dict.fromkeys(out))


def parse_percent_list(text: str) -> tuple[float, ...]:
    """Parse "1,2,5" or "0.5,1" into floats; each must lie in (0, 100]."""
    out: list[float] = []
    for part in (p.strip() for p in str(text).split(",")):
        try:
            value = float(part)
        except ValueError:
            raise UsageError(f"--percent: '{part}' is not a number") from None
        if not (math.isfinite(value) and 0 < value <= 100):
            raise UsageError(f"--percent: {part} is outside (0, 100]")
        out.append(int(value) if value.is_integer() else value)
    return tuple(dict.fromkeys(out))


def format_percent(p: float) -> str:
    """The percent as it appears in file names: 5 -> "5", 0.5 -> "0.5"."""
    return str(int(p)) if float(p).is_integer() else repr(float(p))
