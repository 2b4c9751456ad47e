from __future__ import annotations

import pytest

from pointglip_data.convert import ConvertConfig, convert_dataset


@pytest.fixture(scope="session")
def converted(tiny_synth, tmp_path_factory):
    """tiny_synth converted with the defaults at quarter resolution, PNG and sparse; treat as read-only."""
    out = tmp_path_factory.mktemp("converted")
    manifest = convert_dataset(tiny_synth, "v1.0-synth", out, ConvertConfig(scale=0.25, format="both"), splits=["all"])
    return out, manifest
