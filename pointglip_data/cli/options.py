"""The options every command shares, defined once: the same flag, short name and default wherever they appear.

    json_out: bool = options.json_out("Print the summary as JSON on stdout.")

Each function returns a `typer.Option` whose help text the command may specialise; the flag names stay the same
(one name per concept across commands).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import typer

from pointglip_data.nuscenes.cache import CACHE_DIR_ENV, NO_CACHE_ENV

JSON_FLAG = "--json"
QUIET_FLAGS = ("--quiet", "-q")
OVERWRITE_FLAG = "--overwrite"
WORKERS_FLAGS = ("--workers", "-j")
SEED_FLAG = "--seed"
SCORE_THRESHOLD_FLAG = "--score-threshold"
VERSION_FLAGS = ("--version", "-V")
CACHE_DIR_FLAG = "--cache-dir"
NO_CACHE_FLAG = "--no-cache"
SUMMARY_MD_FLAG = "--summary-md"
JUNIT_FLAG = "--junit"
VERSION_HELP = (
    "Table folder inside the dataroot, e.g. v1.0-mini, v1.0-trainval, v1.0-synth "
    "(default: the only one there; -v is its old spelling)."
)


def json_out(help: str = "Print the result as JSON on stdout (no tables).") -> Any:
    return typer.Option(False, JSON_FLAG, help=help)


def quiet(help: str = "Print nothing but warnings and errors.") -> Any:
    return typer.Option(False, *QUIET_FLAGS, help=help)


def overwrite(help: str = "Replace outputs already in --out.") -> Any:
    return typer.Option(False, OVERWRITE_FLAG, help=help)


def workers(help: str = "Parallel worker processes.", default: int = 1) -> Any:
    return typer.Option(default, *WORKERS_FLAGS, help=help)


def seed(help: str = "Random seed; the same seed and inputs give the same outputs.", default: int = 0) -> Any:
    return typer.Option(default, SEED_FLAG, help=help)


def score_threshold(help: str, default: float) -> Any:
    return typer.Option(default, SCORE_THRESHOLD_FLAG, help=help)


def dataset_version(help: str = VERSION_HELP) -> Any:
    """The dataroot's table folder (`--version` / `-V`; None: the only one there)."""
    return typer.Option(None, *VERSION_FLAGS, help=help, show_default=False)


def hidden_alias(flag: str, kind_default: Any = None) -> Any:
    """An older spelling of a flag kept for scripts: hidden from --help, None unless given (see `pick`)."""
    return typer.Option(kind_default, flag, hidden=True, show_default=False)


def pick(value: Any, alias_value: Any) -> Any:
    """The value of a flag given either under its name or under its hidden old spelling."""
    return value if alias_value is None else alias_value


def summary_md() -> Any:
    """`--summary-md FILE`: the CI job page summary of `evaluate` and `compare`."""
    return typer.Option(
        None,
        SUMMARY_MD_FLAG,
        help="Write a Markdown summary for a CI job page (also appended to $GITHUB_STEP_SUMMARY when set).",
        show_default=False,
    )


def junit() -> Any:
    """`--junit FILE`: the gates of `evaluate` and `compare` as JUnit XML."""
    return typer.Option(None, JUNIT_FLAG, help="Write JUnit XML, one test case per gate.", show_default=False)


def cache_dir() -> Any:
    """Where the nuScenes table cache lives (`--cache-dir`; None: beside the tables, else the user cache folder)."""
    return typer.Option(
        None,
        CACHE_DIR_FLAG,
        help=f"Folder for the table cache (default: VERSION/.pointglip-cache, else $XDG_CACHE_HOME; ${CACHE_DIR_ENV}).",
        show_default=False,
        file_okay=False,
    )


def no_cache() -> Any:
    """`--no-cache`: parse the JSON tables and write no table cache."""
    return typer.Option(
        False, NO_CACHE_FLAG, help=f"Parse the JSON tables; read and write no table cache (${NO_CACHE_ENV})."
    )


@contextlib.contextmanager
def scoped_environment() -> Iterator[None]:
    """Undo, when a command ends, what its flags put in the environment (`use_table_cache`), so one in-process
    `main()` call leaves none of its settings to the next."""
    saved = {k: os.environ.get(k) for k in (CACHE_DIR_ENV, NO_CACHE_ENV)}
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def use_table_cache(folder: Path | None, off: bool) -> None:
    """Apply `--cache-dir` / `--no-cache` for this command: the environment variables the reader reads (worker
    processes inherit them; `scoped_environment` restores them afterwards)."""
    if off:
        os.environ[NO_CACHE_ENV] = "1"
    if folder is not None:
        os.environ[CACHE_DIR_ENV] = str(folder)
