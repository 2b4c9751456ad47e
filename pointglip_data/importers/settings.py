"""Settings of `pointglip import` and the category mapping rule both importers share."""

from __future__ import annotations

from dataclasses import dataclass

from pointglip_data.errors import DatasetFormatError, UsageError


@dataclass(frozen=True)
class ImportSettings:
    """Settings of `pointglip import` (both datasets)."""

    unknown_category: str | None = None  # map source classes outside the category map to this name (else an error)
    overwrite: bool = False  # replace an existing output dataroot

    def __post_init__(self) -> None:
        if self.unknown_category is not None and not self.unknown_category.strip():
            raise UsageError("--unknown-category must name a category (e.g. movable_object.debris)")


def map_category(name: str, mapping: dict[str, str], settings: ImportSettings, where: str) -> str:
    """The nuScenes category of source class `name`; DatasetFormatError for an unmapped one without a fallback."""
    got = mapping.get(name)
    if got is not None:
        return got
    if settings.unknown_category is not None:
        return settings.unknown_category
    raise DatasetFormatError(
        f"{where}: unknown category '{name}' (not in the category map; map it with --unknown-category NAME)"
    )
