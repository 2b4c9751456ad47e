"""docs/pose.md's Python examples run as written (on the rendered frame of the `demo_files` fixture)."""

from __future__ import annotations

import re
from pathlib import Path

DOC = Path(__file__).resolve().parents[2] / "docs" / "pose.md"


def python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_the_library_snippet_runs(demo_files, tmp_path, monkeypatch):
    blocks = python_blocks(DOC.read_text())
    assert blocks, "docs/pose.md has no Python example"
    (tmp_path / "demo").symlink_to(demo_files / "frame", target_is_directory=True)
    (tmp_path / "tpl.npz").symlink_to(demo_files / "tpl.npz")
    monkeypatch.chdir(tmp_path)
    for code in blocks:
        namespace: dict = {}
        exec(compile(code, str(DOC), "exec"), namespace)
    assert "estimate" in namespace and namespace["fit"].rms_px < 1e-3
