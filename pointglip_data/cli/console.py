"""Shared console helpers: stdout/stderr consoles, progress bars, tables and machine-readable output."""

from __future__ import annotations

import inspect
import sys
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, TypeVar

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from pointglip_data.io.jsonio import dumps_json

T = TypeVar("T")


def stdout() -> Console:
    """A console on the current sys.stdout (looked up at call time, so tests can capture it)."""
    return Console(file=sys.stdout, highlight=False, soft_wrap=True)


def stderr() -> Console:
    return Console(file=sys.stderr, highlight=False, soft_wrap=True)


def print_json(obj: Any) -> None:
    """Print `obj` as JSON on stdout (for `--json`)."""
    sys.stdout.write(dumps_json(obj).decode("utf-8"))
    sys.stdout.flush()


def make_table(title: str | None, columns: Sequence[str], rows: Iterable[Sequence[Any]]) -> Table:
    table = Table(title=title, title_justify="left")
    for i, col in enumerate(columns):
        table.add_column(col, justify="left" if i == 0 else "right")
    for row in rows:
        table.add_row(*[_fmt(v) for v in row])
    return table


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4f}" if abs(v) < 1000 else f"{v:,.1f}"
    if isinstance(v, int) and not isinstance(v, bool):
        return f"{v:,}"
    return str(v)


@contextmanager
def progress_bar(enabled: bool = True) -> Iterator[Progress]:
    """A rich progress bar on stderr (disabled with --quiet/--json or when stderr is not a terminal)."""
    console = stderr()
    progress = Progress(
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        console=console,
        # off the terminal rich would still print the bar's last frame: a log or a script's stderr gets none
        disable=not enabled or not console.is_terminal,
        transient=False,
    )
    # The display starts with the first task, so a run refused before its work (a rerun with other settings, a
    # full output folder) prints its one-line error without an empty "0/?" bar first.
    add_task = progress.add_task

    def add_task_and_start(*args: Any, **kwargs: Any) -> Any:
        if not progress.live.is_started:
            progress.start()
        return add_task(*args, **kwargs)

    progress.add_task = add_task_and_start  # type: ignore[method-assign]
    try:
        yield progress
    finally:
        if progress.live.is_started:
            progress.stop()


def track(items: Sequence[T], description: str, enabled: bool = True) -> Iterator[T]:
    with progress_bar(enabled) as progress:
        task = progress.add_task(description, total=len(items))
        for item in items:
            yield item
            progress.advance(task)


def tidy_help_types() -> None:
    """--help shows no type after a flag and `[png|sparse|both]` for a choice (typer's own: `<bool>`, `<str>` or
    `<png|sparse|both>`). Applied once, by `build_app`, to every command; choices are `Literal[...]` annotations."""
    from typer.core import TyperOption

    if getattr(TyperOption, "_pointglip_tidy", False):
        return
    original = TyperOption.display_type_rich

    def display_type_rich(self: TyperOption, ctx: Any) -> str | None:
        if self.is_flag:
            return None
        text = original(self, ctx)
        if text and self.type_descriptor.is_choice and text.startswith("<") and text.endswith(">"):
            return f"[{text[1:-1]}]"
        return text

    TyperOption.display_type_rich = display_type_rich  # type: ignore[method-assign]
    TyperOption._pointglip_tidy = True  # type: ignore[attr-defined]


def resolve_version(dataroot: Any, version: str | None, old_flag: str | None = None) -> str:
    """The table folder to read: --version / -V if given (or the deprecated -v, with a warning), else the only folder
    of the dataroot holding a sample.json (v1.0-synth for `pointglip synth`'s output)."""
    from pathlib import Path

    from pointglip_data.errors import UsageError
    from pointglip_data.nuscenes.reader import DEFAULT_VERSION

    if old_flag is not None:
        if version is not None:
            raise UsageError("-v is the old spelling of --version / -V: give one of them")
        sys.stderr.write("warning: -v for the table folder is deprecated, use --version or -V\n")
        return old_flag
    if version is not None:
        return version
    root = Path(dataroot)
    found = sorted(d.name for d in root.iterdir() if (d / "sample.json").is_file()) if root.is_dir() else []
    if len(found) > 1:
        raise UsageError(f"{root}: holds several table folders ({', '.join(found)}); pick one with --version")
    return found[0] if found else DEFAULT_VERSION  # none: the reader names what is missing


def reflow_help(text: str | None) -> str | None:
    """A command's help with each paragraph on one line, so rich wraps it at the terminal's width (typer keeps the
    source's line breaks, written at ~115 columns, and rich then breaks those lines again: ragged at 80 or 100).
    Paragraphs are separated by a blank line; a `\\b` paragraph (a table of options) keeps its lines, and an
    `Example:` line starts a paragraph of its own."""
    if not text:
        return text
    out = []
    for para in inspect.cleandoc(text).split("\n\n"):
        if para.startswith("\b"):
            out.append(para)
            continue
        lines, current = [], []
        for line in para.splitlines():
            if line.startswith("Example:") and current:
                lines.append(" ".join(current))
                current = []
            current.append(line.strip())
        lines.append(" ".join(current))
        out.append("\n\n".join(lines))
    return "\n\n".join(out)


def reflow_app_help(app: Any) -> None:
    """`reflow_help` on every command and group of a typer app (their `help=` or their docstring)."""
    for info in app.registered_commands:
        info.help = reflow_help(info.help if info.help is not None else inspect.getdoc(info.callback))
    for group in app.registered_groups:
        group.help = reflow_help(group.help) if group.help is not None else None
        sub = group.typer_instance
        if sub.info.help is not None:
            sub.info.help = reflow_help(sub.info.help)
        reflow_app_help(sub)
