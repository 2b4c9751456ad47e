"""Fixtures of the detector tests: small depth-rendering datasets and a briefly trained checkpoint (session-wide)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest
from detector_scenes import make_depth_dataset, tiny_config

pytest.importorskip("torch")


@dataclass(frozen=True)
class ToyData:
    root: Path
    train: Path
    val: Path


@pytest.fixture(scope="session")
def toy_data(tmp_path_factory) -> ToyData:
    root = tmp_path_factory.mktemp("toy")
    train, val = make_depth_dataset(root, n_train=12, n_val=6, width=256, height=144, seed=3)
    return ToyData(root, train, val)


@pytest.fixture(scope="session")
def toy_run(toy_data, tmp_path_factory) -> Path:
    """A run folder trained for two epochs on the toy data (best.pt, last.pt, metrics.json)."""
    from pointglip_data.detector.train import train

    out = tmp_path_factory.mktemp("run")
    train(tiny_config(), toy_data.train, toy_data.val, toy_data.root, out)
    return out
