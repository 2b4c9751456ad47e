from __future__ import annotations

import pytest

from pointglip_data.convert import ConvertConfig, convert_dataset


@pytest.fixture(scope="session")
def converted(tiny_synth, tmp_path_factory):
    """tiny_synth converted at quarter resolution with the defaults; treat as read-only."""
    out = tmp_path_factory.mktemp("cli-converted")
    manifest = convert_dataset(tiny_synth, "v1.0-synth", out, ConvertConfig(scale=0.25), splits=["all"])
    return out, manifest
