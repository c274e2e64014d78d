"""Pieces every command shares: error handling, progress bars, JSON output, option parsing."""

from __future__ import annotations

import functools
import json
import sys
from typing import Callable

import typer
from rich.console import Console

from rnbf_cli.errors import EXIT_INTERRUPTED, ConfigError, RnbfError

console = Console(stderr=True, highlight=False)
stdout = Console(highlight=False)


def handle_errors(fn: Callable) -> Callable:
    """User errors become one red line and their exit code; bugs keep their traceback."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except RnbfError as err:
            console.print(f"[red]error:[/red] {err}", soft_wrap=True)
            raise typer.Exit(err.exit_code) from None
        except KeyboardInterrupt:
            console.print("[yellow]interrupted[/yellow]")
            raise typer.Exit(EXIT_INTERRUPTED) from None

    return wrapper


def progress(transient: bool = False):
    """A rich progress bar with count, rate and ETA, on stderr (stdout stays machine-readable)."""
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                               TimeElapsedColumn, TimeRemainingColumn)
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.fields[rate]}"), TimeElapsedColumn(), TextColumn("eta"),
                    TimeRemainingColumn(), console=console, transient=transient)


def emit_json(obj) -> None:
    """Machine-readable result on stdout."""
    sys.stdout.write(json.dumps(obj, indent=2, default=str) + "\n")
    sys.stdout.flush()


def parse_floats(text: str | None, n: tuple[int, ...], flag: str) -> list[float] | None:
    if text is None:
        return None
    try:
        vals = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise ConfigError(f"{flag}: expected numbers, got '{text}'") from None
    if len(vals) not in n:
        raise ConfigError(f"{flag}: expected {' or '.join(map(str, n))} numbers, got {len(vals)}")
    return vals
