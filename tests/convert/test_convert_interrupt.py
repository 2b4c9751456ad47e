"""convert's edges a user reaches: Ctrl-C says it was interrupted and that a rerun resumes (exit 130), and an --out
that names an existing file is one line, exit 5, before any work."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest
from helpers import CONVERT_PAUSED, wait_for

from pointglip_data.errors import OutputError
from pointglip_data.synth import SynthConfig, generate

ARGS = ["--version", "v1.0-synth", "--split", "all", "--scale", "0.25", "--format", "sparse"]


@pytest.fixture(scope="module")
def six_keyframes(tmp_path_factory):
    root = tmp_path_factory.mktemp("six")
    generate(SynthConfig(scenes=1, samples_per_scene=6, sweeps=False, camera_images=False, objects_per_scene=20), root)
    return root


@pytest.mark.parametrize("workers", ["1", "2"])
def test_ctrl_c_says_interrupted_and_a_rerun_resumes(six_keyframes, tmp_path, workers):
    out, hold = tmp_path / "out", tmp_path / "hold"
    hold.mkdir()
    args = ["convert", str(six_keyframes), *ARGS, "--quiet", "--out", str(out)]
    # every writer holds after its first record: the run is midway for certain when Ctrl-C comes
    proc = subprocess.Popen(
        [sys.executable, "-c", CONVERT_PAUSED, str(hold), *args, "--workers", workers],
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    wait_for(hold / "paused", proc)
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole foreground group
    (hold / "go").touch()  # let the held writers go: the keyframe being written is finished whole
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert err == (
        f"error: convert interrupted; the keyframes finished so far are kept in {out}, "
        "run the same command again to resume\n"
    )
    assert not (out / "manifest.json").exists()
    # at least the held keyframe is kept (with workers, the pool may finish the jobs it had already handed out)
    assert len(list((out / ".work" / "records").iterdir())) >= 1
    rerun = subprocess.run(
        [sys.executable, "-m", "pointglip_data", *args, "--workers", "1"], capture_output=True, text=True, timeout=600
    )
    assert rerun.returncode == 0, rerun.stderr
    assert (out / "manifest.json").is_file()


def test_out_naming_an_existing_file_is_one_line_exit_5(six_keyframes, tmp_path, cli):
    target = tmp_path / "conv"
    target.write_text("not a folder")
    r = cli("convert", six_keyframes, *ARGS, "--out", target)
    assert r.code == OutputError.exit_code
    assert r.err == f"error: {target}: exists and is not a folder (--out names the output folder)\n"
    assert target.read_text() == "not a folder"
