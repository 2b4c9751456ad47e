"""Shared fixtures of the pose tests: templates of the benchmark objects and rendered frames (built once)."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("open3d")


@pytest.fixture(scope="session")
def pose_bank():
    """A TemplateBank: templates, fields and FPFH features of the three objects, built on first use."""
    from pointglip_data.pose.benchmark import TemplateBank

    return TemplateBank()


@pytest.fixture(scope="session")
def pose_frames():
    """Six benchmark frames (two per object, seed 11) with detector-like boxes."""
    from pointglip_data.pose.benchmark import make_frames

    return make_frames(6, seed=11)


@pytest.fixture(scope="session")
def demo_files(tmp_path_factory):
    """A rendered frame written by `pointglip pose render` and its template, as files."""
    from pointglip_data.cli.main import main

    root = tmp_path_factory.mktemp("pose_demo")
    assert main(["pose", "render", "--object", "l_block", "--out", str(root / "frame"), "--seed", "5", "-q"]) == 0
    assert (
        main(["pose", "template", "--mesh", str(root / "frame" / "mesh.ply"), "--out", str(root / "tpl.npz"), "-q"])
        == 0
    )
    return root


PCL_REAL = Path(__file__).resolve().parents[2].parent / "shared" / "fixtures" / "pcl-real"
MUG_PCD = PCL_REAL / "table_scene_mug_stereo_textured.pcd"


@pytest.fixture(scope="session")
def mug_pcd() -> Path:
    """PCL's organized stereo frame of a mug on a table (shared/fixtures/pcl-real), or a skip."""
    if not MUG_PCD.is_file():
        pytest.skip(f"real PCD fixture not found at {MUG_PCD} (see shared/fixtures/pcl-real/README.md)")
    return MUG_PCD


@pytest.fixture(scope="session")
def mug_frame(mug_pcd):
    """The real frame as an RGBDFrame (intrinsics recovered from the cloud) and the fit."""
    from pointglip_data.pose.cloud import frame_from_organized_cloud
    from pointglip_data.pose.pcd import read_pcd

    return frame_from_organized_cloud(read_pcd(mug_pcd), None, str(mug_pcd))
