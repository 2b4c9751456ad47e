"""Shared fixtures: run the CLI in-process, locate the real nuScenes fixture, make small synthetic datasets."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REAL_FIXTURE = ROOT.parent / "shared" / "fixtures" / "nuscenes-real"


@dataclass
class CliResult:
    code: int
    out: str
    err: str


@pytest.fixture
def cli(capsys):
    """`cli("info", path)` runs `pointglip info path` in-process and returns its exit code, stdout and stderr."""
    from pointglip_data.cli.main import main

    def run(*args: object) -> CliResult:
        capsys.readouterr()
        code = main([str(a) for a in args])
        captured = capsys.readouterr()
        return CliResult(code, captured.out, captured.err)

    return run


REPORTS = pytest.StashKey[list]()


def pytest_configure(config):
    config.stash[REPORTS] = []


def pytest_terminal_summary(terminalreporter, config):
    """Print what tests handed to `ci_report` (the tiny demo's evaluation table), so CI's log shows it."""
    for title, text in config.stash.get(REPORTS, []):
        terminalreporter.write_sep("=", title)
        terminalreporter.write_line(text.rstrip())


@pytest.fixture
def ci_report(request):
    """`ci_report(title, text)` prints `text` in pytest's terminal summary at the end of the run."""
    return lambda title, text: request.config.stash[REPORTS].append((title, text))


@pytest.fixture(scope="session")
def real_fixture() -> Path:
    if not (REAL_FIXTURE / "v1.0-mini").is_dir():
        pytest.skip(f"real nuScenes fixture not found at {REAL_FIXTURE} (see shared/README.md)")
    return REAL_FIXTURE


@pytest.fixture(scope="session")
def tiny_synth(tmp_path_factory) -> Path:
    """A small synthetic dataroot (1 scene x 2 keyframes, no sweeps, no camera images); treat it as read-only."""
    from pointglip_data.synth import SynthConfig, generate

    root = tmp_path_factory.mktemp("tiny-synth")
    generate(SynthConfig(scenes=1, samples_per_scene=2, sweeps=False, camera_images=False, objects_per_scene=30), root)
    return root


@pytest.fixture
def synth_copy(tiny_synth, tmp_path) -> Path:
    """A private, writable copy of `tiny_synth` for tests that break it."""
    import shutil

    dst = tmp_path / "data"
    shutil.copytree(tiny_synth, dst)
    return dst
