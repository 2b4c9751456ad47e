"""Without the `detector` extra, the toolkit still imports and the detector commands fail with one clear line."""

from __future__ import annotations

import subprocess
import sys

SCRIPT = r"""
import sys
sys.modules["torch"] = None  # as if torch were not installed: `import torch` raises ImportError
from pointglip_data.cli.main import main
import pointglip_data.detector, pointglip_data.detector.config, pointglip_data.detector.prompt
assert main(["train", "--help"]) == 0
code = main(["detect", "--images", sys.argv[1], "--out", sys.argv[2], "--checkpoint", "x.pt"])
print("exit", code)
"""


def test_detector_commands_without_torch(toy_data, tmp_path):
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(toy_data.val), str(tmp_path / "d.json")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert "exit 8" in out.stdout, out.stderr
    assert "install the 'detector' extra" in out.stderr and "Traceback" not in out.stderr
