"""Pieces every command shares: error handling, progress bars, JSON output, option parsing."""

from __future__ import annotations

import datetime
import functools
import json
import signal
import sys
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from rnbf_cli.config import check_flag_values
from rnbf_cli.errors import EXIT_INPUT, EXIT_INTERRUPTED, ConfigError, RnbfError

console = Console(stderr=True, highlight=False)
stdout = Console(highlight=False)


def handle_errors(fn: Callable) -> Callable:
    """User errors become one red line and their exit code; bugs keep their traceback."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            check_flag_values(kwargs)
            return fn(*args, **kwargs)
        except RnbfError as err:
            console.print(f"[red]error:[/red] {escape(str(err))}", soft_wrap=True)
            raise typer.Exit(err.exit_code) from None
        except KeyboardInterrupt:
            console.print("[yellow]interrupted[/yellow]")
            raise typer.Exit(EXIT_INTERRUPTED) from None
        except OSError as err:  # the file system refused: a read-only folder, a full disk, a bad name
            where = f"{err.filename}: " if err.filename is not None else ""
            console.print(f"[red]error:[/red] {escape(str(where))}{escape(str(err.strerror or err))}", soft_wrap=True)
            raise typer.Exit(EXIT_INPUT) from None

    return wrapper


SPEED_WINDOW_S = 600.0
LOG_EVERY_S = 5.0  # a progress line in a batch log this often (a scheduler's log shows the job moving)


def progress(transient: bool = False) -> Progress:
    """A rich progress bar with count, rate and ETA, on stderr (stdout stays machine-readable).
    When stderr is not a terminal (a batch log), the same figures as a plain line every
    LOG_EVERY_S seconds instead: rich would draw the bar only once, at the end."""
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
    )
    # rate and ETA from the last 10 minutes of progress (rich's default, 30 s, leaves a sweep's
    # or a simulation's minutes-long items with none)
    if console.is_terminal:
        return Progress(*columns, console=console, transient=transient, speed_estimate_period=SPEED_WINDOW_S)
    return LogProgress(*columns, console=console, disable=True, speed_estimate_period=SPEED_WINDOW_S)


class LogProgress(Progress):
    """rich's Progress (the same tasks, counts and speed estimates) drawn as plain lines on a
    timer, for logs that are not terminals; a last line for each task when it stops."""

    def start(self) -> None:
        self._beat_stop = threading.Event()
        self._beat_thread = threading.Thread(target=self.print_on_a_timer, daemon=True, name="rnbf-progress-log")
        self._beat_thread.start()

    def print_on_a_timer(self) -> None:
        while not self._beat_stop.wait(LOG_EVERY_S):
            self.print_lines()

    def print_lines(self) -> None:
        with self._lock:
            lines = [log_line(t) for t in self.tasks if t.visible]
        for line in lines:
            console.print(line, markup=False, highlight=False, soft_wrap=True)

    def stop(self) -> None:
        if getattr(self, "_beat_thread", None) is not None:
            self._beat_stop.set()
            self._beat_thread.join()
            self._beat_thread = None
            self.print_lines()


def log_line(task) -> str:
    """One task's progress as a line: count (of total), rate, elapsed and remaining time."""

    def clock(s):
        return "-:--:--" if s is None else str(datetime.timedelta(seconds=int(s)))

    def count(x):
        return f"{x:,.0f}" if float(x).is_integer() else f"{x:,.1f}"

    done = count(task.completed) + ("" if task.total is None else f"/{count(task.total)}")
    rate, remaining = task.speed, task.time_remaining
    if not rate and task.completed and task.elapsed:  # items slower than rich's 30 s window: the mean so far
        rate = task.completed / task.elapsed
        remaining = None if task.total is None else max(task.total - task.completed, 0) / rate
    speed = f"{rate:.2f}/s" if rate else "-/s"
    extra = str(task.fields.get("rate", "")).strip()
    return f"{task.description}: {done}, {speed}, elapsed {clock(task.elapsed)}, eta {clock(remaining)}" + (
        f", {extra}" if extra else ""
    )


def print_warnings(warnings: list[str]) -> None:
    """A command's warnings for a person, on stderr (the JSON on stdout carries them too)."""
    for w in warnings:
        console.print(f"[yellow]warning:[/yellow] {escape(w)}", soft_wrap=True)


def emit_json(obj) -> None:
    """Machine-readable result on stdout."""
    sys.stdout.write(json.dumps(obj, indent=2, default=str) + "\n")
    sys.stdout.flush()


def parse_floats(text: str | None, n: tuple[int, ...], flag: str) -> list[float] | None:
    if text is None:
        return None
    import math

    try:
        vals = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise ConfigError(f"{flag}: expected numbers, got '{text}'") from None
    if not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"{flag}: expected finite numbers, got '{text}'")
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
