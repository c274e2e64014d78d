"""Pieces every command shares: error handling, progress bars, JSON output, option parsing."""

from __future__ import annotations

import functools
import json
import signal
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

import typer
from rich.console import Console
from rich.markup import escape

from rnbf_cli.errors import EXIT_INPUT, EXIT_INTERRUPTED, ConfigError, RnbfError

console = Console(stderr=True, highlight=False)
stdout = Console(highlight=False)


def handle_errors(fn: Callable) -> Callable:
    """User errors become one red line and their exit code; bugs keep their traceback."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except RnbfError as err:
            console.print(f"[red]error:[/red] {escape(str(err))}", soft_wrap=True)
            raise typer.Exit(err.exit_code) from None
        except KeyboardInterrupt:
            console.print("[yellow]interrupted[/yellow]")
            raise typer.Exit(EXIT_INTERRUPTED) from None
        except OSError as err:  # the file system refused: a read-only folder, a full disk, a bad name
            where = err.filename if err.filename is not None else "a file"
            console.print(f"[red]error:[/red] {escape(str(where))}: {err.strerror or err}", soft_wrap=True)
            raise typer.Exit(EXIT_INPUT) from None

    return wrapper


def progress(transient: bool = False):
    """A rich progress bar with count, rate and ETA, on stderr (stdout stays machine-readable)."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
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


@contextmanager
def stop_on_signals():
    """A StopFlag that Ctrl-C and SIGTERM set, so a long job stops cleanly after its current step
    (and checkpoints); the previous handlers come back afterwards."""
    from rnbf_cli.sdf.run import StopFlag
    stop = StopFlag()

    def on_signal(signum, frame):
        stop.requested = True
        console.print("[yellow]stopping after this step; writing a checkpoint where it applies...[/yellow]")
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def parse_intrinsics(text: str | None, counts=(4, 6)):
    """'fx fy cx cy [w h]' -> Intrinsics (width and height 0 when not given), or None."""
    from rnbf_cli.geometry.camera import Intrinsics
    vals = parse_floats(text, counts, "--intrinsics")
    if vals is None:
        return None
    w, h = (int(vals[4]), int(vals[5])) if len(vals) == 6 else (0, 0)
    return Intrinsics(w, h, *vals[:4]).validate("--intrinsics")


def parse_extrinsic(text: str | None):
    """'x y z qx qy qz qw' or a file holding a 4x4 -> a 4x4 matrix, or None."""
    if text is None:
        return None
    import numpy as np

    from rnbf_cli.errors import ConfigError
    from rnbf_cli.geometry.poses import checked_pose, pose_from_tq
    try:
        if Path(text).is_file():
            return checked_pose(np.loadtxt(text).reshape(4, 4), f"--extrinsic {text}")
        v = parse_floats(text, (7,), "--extrinsic")
        return checked_pose(pose_from_tq(v[:3], v[3:]), "--extrinsic")
    except ValueError as err:
        raise ConfigError(f"--extrinsic {text}: {err}") from None
