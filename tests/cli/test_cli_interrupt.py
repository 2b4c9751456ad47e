"""Ctrl-C at any moment of a command's start, while the CLI imports its own modules and third-party ones, is one
line (`error: interrupted`) and exit 130, never a traceback. The interrupt is injected at a chosen import (a real
SIGINT raised by an import hook), not raced against the clock."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

HOOK = """
import importlib.abc, signal, sys

class InterruptAt(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == {target!r}:
            sys.meta_path.remove(self)
            signal.raise_signal(signal.SIGINT)  # the default handler: KeyboardInterrupt here, inside the import
        return None

sys.meta_path.insert(0, InterruptAt())
import runpy
runpy.run_module("pointglip_data", run_name="__main__")
"""


@pytest.mark.parametrize(
    "target",
    [
        "typer",  # a third-party import of the CLI's own module
        "pointglip_data.cli.console",  # the package's first CLI module
        "pointglip_data.cli.pose",  # the last command module build_app imports
        "pointglip_data.nuscenes.reader",  # a library module a command module pulls in
    ],
)
def test_sigint_during_the_cli_imports_is_one_line_and_130(tmp_path, target):
    code = HOOK.format(target=target)
    r = subprocess.run(
        [sys.executable, "-c", code, "info", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
        # as in a terminal: a job started in the background inherits SIGINT ignored, and Python then keeps it so
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    assert r.returncode == 130, (r.returncode, r.stderr)
    assert r.stderr == "error: interrupted\n"
    assert r.stdout == ""


def test_an_interrupt_while_the_commands_load_in_process(monkeypatch, capsys):
    from pointglip_data.cli import main as cli_main

    real = cli_main.importlib.import_module

    def interrupt(name, *args):
        if name == "pointglip_data.cli.lift":
            raise KeyboardInterrupt
        return real(name, *args)

    monkeypatch.setattr(cli_main.importlib, "import_module", interrupt)
    assert cli_main.main(["info", "--help"]) == 130
    captured = capsys.readouterr()
    assert captured.err == "error: interrupted\n" and captured.out == ""
