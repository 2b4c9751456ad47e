"""Shared fixtures: run the CLI in-process, locate the real nuScenes fixture, make small synthetic datasets."""

from __future__ import annotations

import os
import shutil
import tempfile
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
CACHE_HOME = pytest.StashKey[str]()

# Tests that train, run a whole pipeline, call the devkit venv or measure at scale: marked `slow` here in one place
# (as well as any `@pytest.mark.slow` in the files), so `pytest -m "not slow"` is the fast subset (under a minute on
# two idle cores). CI runs everything. Entries are node-id prefixes relative to the repository root.
SLOW = (
    "tests/detector/test_detector_floor.py",
    "tests/detector/test_detector_demo.py",
    "tests/detector/test_detector_train.py",
    "tests/detector/test_detector_cli.py",
    "tests/detector/test_detector_backends.py",
    "tests/detector/test_detector_finetune.py",
    "tests/detector/test_detector_finetune_cli.py",
    "tests/interop/",
    "tests/pose/test_pose_benchmark.py",
    "tests/convert/test_convert_interrupt.py",
    "tests/convert/test_convert_runs.py::test_kill_9_then_rerun_gives_identical_bytes",
    "tests/convert/test_convert_runs.py::test_rerun_skips_finished_keyframes_and_settings_must_match",
    "tests/convert/test_convert_geometry.py::test_occlusion_culling_against_synthetic_truth",
    "tests/convert/test_convert_geometry.py::test_multisweep_and_elevation_rings_add_points",
    "tests/evaluate/test_evaluate_differential.py::test_evaluate_random_cases_match_pycocotools",
    "tests/evaluate/test_evaluate_differential.py::test_evaluate_property_tiny_adversarial_cases",
    "tests/evaluate/test_evaluate_cli.py::test_evaluate_cli_on_the_coco_file_convert_writes",
    "tests/synth/test_synth.py::test_default_dataset_covers_every_category",
    "tests/synth/test_synth.py::test_same_arguments_give_identical_bytes",
    "tests/fewshot/test_fewshot_convert.py::test_on_real_convert_output",
    "tests/docs/test_docs_snippets.py",
    "tests/detector/test_detector_model.py",
    "tests/pose/test_pose_real.py",
    "tests/pose/test_pose_filter.py::test_known_pose_recovery_on_rendered_scenes",
    "tests/evaluate3d/test_evaluate3d.py::test_synth_writes_custom_splits_the_devkit_does_not_predefine",
    "tests/pose/test_pose_cli.py::test_no_third_party_noise_on_stderr",
)


def pytest_configure(config):
    config.stash[REPORTS] = []
    # The nuScenes table cache falls back to the user cache folder where a dataroot is read-only (the real
    # fixtures): keep the tests' entries in a folder of this run, not in the home folder.
    if "PYTEST_XDIST_WORKER" not in os.environ:
        os.environ["XDG_CACHE_HOME"] = tempfile.mkdtemp(prefix="pointglip-test-cache-")
        config.stash[CACHE_HOME] = os.environ["XDG_CACHE_HOME"]


def pytest_unconfigure(config):
    home = config.stash.get(CACHE_HOME, None)
    if home:
        shutil.rmtree(home, ignore_errors=True)


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.nodeid.startswith(SLOW):
            item.add_marker(pytest.mark.slow)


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


@pytest.fixture(autouse=True)
def _no_step_summary(monkeypatch):
    """The suite's own `evaluate` / `compare` runs never append to a CI job's $GITHUB_STEP_SUMMARY (the tests of
    that feature set their own)."""
    monkeypatch.delenv("GITHUB_STEP_SUMMARY", raising=False)
