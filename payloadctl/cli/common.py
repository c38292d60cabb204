"""Shared pieces of the CLI: consoles, option declarations, summary output."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

err_console = Console(stderr=True, soft_wrap=True)

JSON_OPTION = typer.Option(False, "--json", help="Print a machine-readable JSON summary on stdout (and nothing else there).")


def output_option(help_text: str, required: bool = True):
    return typer.Option(... if required else None, "-o", "--output", help=help_text, dir_okay=False, writable=True)


def emit(summary: dict, as_json: bool, human: str | None = None) -> None:
    """Print `summary` as JSON on stdout, or the human text on stderr."""
    if as_json:
        typer.echo(json.dumps(summary, sort_keys=True, allow_nan=False, default=float))
    elif human:
        err_console.print(human, highlight=False, markup=False)


def info(text: str, as_json: bool = False) -> None:
    """A human message on stderr (kept even with --json: stdout stays machine-readable)."""
    err_console.print(text, highlight=False, markup=False)


def warn(text: str) -> None:
    err_console.print(f"[yellow]warning:[/yellow] {escape(text)}", highlight=False)


def progress(disable: bool = False) -> Progress:
    """A rich progress bar on stderr: done/total, rate, time left."""
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TaskProgressColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err_console,
        disable=disable,
        transient=False,
    )


def parse_list(text: str | None) -> list[str] | None:
    """'a,b, c' -> ['a', 'b', 'c']; None stays None."""
    if text is None:
        return None
    return [t.strip() for t in text.split(",") if t.strip()]


def input_path(path: Path) -> Path:
    """Check an input file exists (DataError naming it otherwise)."""
    from ..errors import DataError

    if not path.exists():
        raise DataError("file not found", str(path))
    return path
