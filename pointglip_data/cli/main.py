"""The `pointglip` entry point: builds the typer app from the command modules and turns errors into one line."""

from __future__ import annotations

import sys

try:  # a Ctrl-C while the CLI loads (its imports take a moment) is an interrupt too: one line, exit 130
    import importlib
    import warnings
    from collections.abc import Sequence

    import click
    import typer

    from pointglip_data import __version__
    from pointglip_data.cli import options
    from pointglip_data.cli.console import reflow_app_help, tidy_help_types
    from pointglip_data.errors import PointglipError, caused_by_interrupt
except KeyboardInterrupt:
    sys.stderr.write("error: interrupted\n")
    raise SystemExit(130) from None

# One module per command group; each defines `register(app: typer.Typer) -> None`.
COMMAND_MODULES = (
    "pointglip_data.cli.info",
    "pointglip_data.cli.synth",
    "pointglip_data.cli.convert",
    "pointglip_data.cli.fewshot",
    "pointglip_data.cli.evaluate",
    "pointglip_data.cli.compare",
    "pointglip_data.cli.lift",
    "pointglip_data.cli.evaluate3d",
    "pointglip_data.cli.track",
    "pointglip_data.cli.detector",
    "pointglip_data.cli.pose",
    "pointglip_data.cli.importers",
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"pointglip-data {__version__}")
        raise typer.Exit()


def build_app() -> typer.Typer:
    app = typer.Typer(
        name="pointglip",
        help=(
            "pointglip-data: nuScenes-format lidar to six-camera depth maps and COCO boxes, few-shot splits, "
            "a grounding detector, a pycocotools-exact evaluator and RGB-D pose estimation.\n\n"
            "Every command works on the embedded synthetic dataset: start with `pointglip synth --out data`."
        ),
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
        context_settings={"help_option_names": ["-h", "--help"]},
    )

    @app.callback()
    def _root(
        version: bool = typer.Option(
            False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ) -> None:
        """pointglip-data command line."""

    for name in COMMAND_MODULES:
        importlib.import_module(name).register(app)
    reflow_app_help(app)
    tidy_help_types()
    return app


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    sys.stderr.write(f"warning: {message}\n")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code (0 ok, 1-8 a PointglipError subclass, 2 usage, 130 interrupted)."""
    warnings.showwarning = _show_warning
    try:
        app = build_app()  # imports every command module: interruptible like the command itself
        with options.scoped_environment():
            rv = app(args=list(argv) if argv is not None else None, prog_name="pointglip", standalone_mode=False)
    except PointglipError as exc:
        sys.stderr.write(f"error: {_one_line(str(exc))}\n")
        return exc.exit_code
    except _USAGE_ERRORS as exc:
        exc.show()
        return exc.exit_code
    except (click.exceptions.Abort, typer.Abort, KeyboardInterrupt):
        sys.stderr.write("error: interrupted\n")
        return 130
    except (click.exceptions.Exit, typer.Exit) as exc:
        return exc.exit_code
    except SystemError as exc:  # an interrupt inside a compiled call (see caused_by_interrupt)
        if not caused_by_interrupt(exc):
            raise
        sys.stderr.write("error: interrupted\n")
        return 130
    if rv == 130:  # typer turns a Ctrl-C inside a command into a return of 130, saying nothing; commands with
        # words of their own raise errors.Interrupted instead, so 130 here is always this case
        sys.stderr.write("error: interrupted\n")
    return rv if isinstance(rv, int) else 0


# Typer >= 0.2x parses with its own copy of click, whose errors (bad value, missing argument, unknown option) derive
# from typer.TyperException rather than click's ClickException: catch both, so a bad option is a usage message and
# exit 2, never a traceback.
_USAGE_ERRORS = (click.exceptions.ClickException, *([typer.TyperException] if hasattr(typer, "TyperException") else []))


def _one_line(text: str) -> str:
    return " ".join(text.split())


def entry() -> None:  # pragma: no cover - thin wrapper
    try:
        code = main()
    except KeyboardInterrupt:  # between the imports and main's own handler
        sys.stderr.write("error: interrupted\n")
        code = 130
    sys.exit(code)


if __name__ == "__main__":  # pragma: no cover
    entry()
