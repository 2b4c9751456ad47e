"""JSON Schema lookup and validation for the files the toolkit writes.

The schemas ship inside the package, in `pointglip_data/schemas/<name>.schema.json` (the one source of truth; the
repository's top-level `schemas/` is a symlink to that folder for readers). They are read with `importlib.resources`,
so validation works the same from a wheel, a zip or an editable install.
"""

from __future__ import annotations

import functools
from importlib import resources
from typing import Any

import orjson

SCHEMA_PACKAGE = "pointglip_data"
SCHEMA_FOLDER = "schemas"


def schema_names() -> list[str]:
    """Names of every packaged schema (`report`, `pose`, ...), sorted."""
    folder = resources.files(SCHEMA_PACKAGE).joinpath(SCHEMA_FOLDER)
    suffix = ".schema.json"
    return sorted(p.name[: -len(suffix)] for p in folder.iterdir() if p.name.endswith(suffix))


@functools.cache
def load_schema(name: str) -> dict[str, Any]:
    """Return the packaged schema `pointglip_data/schemas/<name>.schema.json` as a dict."""
    resource = resources.files(SCHEMA_PACKAGE).joinpath(SCHEMA_FOLDER).joinpath(f"{name}.schema.json")
    try:
        data = resource.read_bytes()
    except FileNotFoundError:
        raise LookupError(f"no packaged JSON Schema named {name!r} (known: {', '.join(schema_names())})") from None
    return orjson.loads(data)


def validate(instance: Any, name: str) -> None:
    """Raise jsonschema.ValidationError if `instance` does not follow schema `name`."""
    import jsonschema

    schema = load_schema(name)
    jsonschema.validators.validator_for(schema)(schema).validate(instance)
