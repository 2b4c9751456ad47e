"""The JSON Schemas ship inside the package (one source of truth) and load through importlib.resources."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from pointglip_data.io.schema import load_schema, schema_names

ROOT = Path(__file__).resolve().parents[2]
PACKAGED = ROOT / "pointglip_data" / "schemas"


def test_top_level_schemas_is_a_link_to_the_packaged_folder():
    top = ROOT / "schemas"
    assert top.is_symlink(), "schemas/ must stay a symlink to pointglip_data/schemas (one source of truth)"
    assert os.readlink(top) == "pointglip_data/schemas"
    assert top.resolve() == PACKAGED.resolve()


def test_every_schema_file_is_found_and_is_a_json_schema():
    files = sorted(p.name[: -len(".schema.json")] for p in PACKAGED.glob("*.schema.json"))
    assert files and schema_names() == files
    for name in files:
        schema = load_schema(name)
        assert schema == json.loads((PACKAGED / f"{name}.schema.json").read_text())
        assert "$schema" in schema or "type" in schema, name


def test_unknown_schema_names_the_known_ones():
    with pytest.raises(LookupError, match="report"):
        load_schema("no_such_schema")


def test_pyproject_ships_the_schema_folder():
    text = (ROOT / "pyproject.toml").read_text()
    assert '"schemas/*.schema.json"' in text


def test_encode_image_checks_the_encoder():
    import numpy as np

    from pointglip_data.errors import OutputError
    from pointglip_data.io.images import encode_image

    png = encode_image(".png", np.zeros((4, 5), np.uint8))
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(OutputError, match=r"frame\.jpg: cannot encode"):
        encode_image(".jpg", np.zeros((0, 5), np.uint8), where="frame.jpg")
