"""convert's edges a user reaches: Ctrl-C says it was interrupted and that a rerun resumes (exit 130), and an --out
that names an existing file is one line, exit 5, before any work."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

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
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "pointglip_data", "convert", str(six_keyframes), *ARGS, "--quiet", "--out", str(out)]
    proc = subprocess.Popen(
        [*cmd, "--workers", workers], start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    records = out / ".work" / "records"
    deadline = time.time() + 300
    while time.time() < deadline and not (records.is_dir() and any(records.iterdir())) and proc.poll() is None:
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole foreground group
    _, err = proc.communicate(timeout=300)
    if (out / "manifest.json").exists():
        pytest.skip("the run finished before it could be interrupted")
    assert proc.returncode == 130, err
    assert err == (
        f"error: convert interrupted; the keyframes finished so far are kept in {out}, "
        "run the same command again to resume\n"
    )
    rerun = subprocess.run([*cmd, "--workers", "1"], capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stderr
    assert (out / "manifest.json").is_file()


def test_out_naming_an_existing_file_is_one_line_exit_5(six_keyframes, tmp_path, cli):
    target = tmp_path / "conv"
    target.write_text("not a folder")
    r = cli("convert", six_keyframes, *ARGS, "--out", target)
    assert r.code == OutputError.exit_code
    assert r.err == f"error: {target}: exists and is not a folder (--out names the output folder)\n"
    assert target.read_text() == "not a folder"
