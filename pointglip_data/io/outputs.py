"""Checks on an output file before any work: the one wording every writer of a single file uses."""

from __future__ import annotations

from pathlib import Path

from pointglip_data.errors import OutputError
from pointglip_data.io.atomic import writable_folder_problem


def check_output_file(out: Path, overwrite: bool, *, what: str, example: str) -> None:
    """`out` must be a new file (or `overwrite`) that can be created where it is named; nothing is created here
    (an output is made only when it is written).

    what: what the file is ("results file"), example: a name for it ("boxes3d.json"), both for the message.
    """
    if out.is_dir():
        raise OutputError(f"{out}: is a folder; --out names the {what} (e.g. {example})")
    if out.exists() and not overwrite:
        raise OutputError(f"{out}: already exists; use --overwrite to replace it")
    problem = writable_folder_problem(out.parent)
    if problem is not None:
        raise OutputError(f"{out}: cannot write the {what} here ({problem})")
