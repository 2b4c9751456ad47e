"""Shared fixtures of the pose tests: templates of the benchmark objects and rendered frames (built once)."""

from __future__ import annotations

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
