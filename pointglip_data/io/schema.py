"""JSON Schema lookup and validation for the files the toolkit writes (schemas live in the top-level `schemas/`)."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import orjson

SCHEMA_DIR = Path(__file__).resolve().parents[2] / "schemas"


@functools.cache
def load_schema(name: str) -> dict[str, Any]:
    """Return the schema `schemas/<name>.schema.json` as a dict."""
    path = SCHEMA_DIR / f"{name}.schema.json"
    return orjson.loads(path.read_bytes())


def validate(instance: Any, name: str) -> None:
    """Raise jsonschema.ValidationError if `instance` does not follow schema `name`."""
    import jsonschema

    schema = load_schema(name)
    jsonschema.validators.validator_for(schema)(schema).validate(instance)
