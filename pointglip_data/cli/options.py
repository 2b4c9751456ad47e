"""The options every command shares, defined once: the same flag, short name and default wherever they appear.

    json_out: bool = options.json_out("Print the summary as JSON on stdout.")

Each function returns a `typer.Option` whose help text the command may specialise; the flag names stay the same
(one name per concept across commands).
"""

from __future__ import annotations

from typing import Any

import typer

JSON_FLAG = "--json"
QUIET_FLAGS = ("--quiet", "-q")
OVERWRITE_FLAG = "--overwrite"
WORKERS_FLAGS = ("--workers", "-j")
SEED_FLAG = "--seed"
SCORE_THRESHOLD_FLAG = "--score-threshold"
VERSION_FLAGS = ("--version", "-V")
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
