"""The real Argoverse 2 and KITTI fixtures (../shared/fixtures/av2-real, kitti-real) and their imports."""

from __future__ import annotations

from pathlib import Path

import pytest

from pointglip_data.importers import import_av2, import_kitti

FIXTURES = Path(__file__).resolve().parents[2].parent / "shared" / "fixtures"
AV2_FIXTURE = FIXTURES / "av2-real"
KITTI_FIXTURE = FIXTURES / "kitti-real"
AV2_LOG = AV2_FIXTURE / "sensor" / "val" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"


@pytest.fixture(scope="session")
def av2_source() -> Path:
    if not (AV2_LOG / "annotations.feather").is_file():
        pytest.skip(f"real Argoverse 2 fixture not found at {AV2_FIXTURE} (see shared/fixtures/av2-real/README.md)")
    return AV2_FIXTURE


@pytest.fixture(scope="session")
def kitti_source() -> Path:
    if not (KITTI_FIXTURE / "training" / "velodyne").is_dir():
        pytest.skip(f"real KITTI fixture not found at {KITTI_FIXTURE} (see shared/fixtures/kitti-real/README.md)")
    return KITTI_FIXTURE


@pytest.fixture(scope="session")
def av2_root(av2_source, tmp_path_factory) -> Path:
    """The AV2 fixture imported (read-only: copy it to break it)."""
    out = tmp_path_factory.mktemp("av2-import") / "data"
    import_av2(av2_source, out)
    return out


@pytest.fixture(scope="session")
def kitti_root(kitti_source, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("kitti-import") / "data"
    import_kitti(kitti_source, out)
    return out
