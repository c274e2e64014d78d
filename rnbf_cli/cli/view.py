"""`rnbf view`: a run as a Rerun recording."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from rnbf_cli.cli.common import emit_json, handle_errors, progress, stdout
from rnbf_cli.runfolder import SNAPSHOTS


def view(
    run: Path = typer.Argument(..., help="A run folder from `rnbf train` (complete or interrupted)."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="The recording (default RUN/run.rrd)."),
    above_floor: Optional[float] = typer.Option(
        None, "--above-floor", help="Slice this high (m) above the fitted floor (default: at the robot's height)."
    ),
    image_every: int = typer.Option(1, "--image-every", help="Log the images of every N-th frame."),
    check: Optional[Path] = typer.Option(
        None, "--check", help="A cbf-check report folder to include (default: RUN/cbf-check when there)."
    ),
    spawn: bool = typer.Option(False, "--spawn", help="Open the Rerun viewer on the recording when one is installed."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing recording."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary on stdout."),
):
    """Write a Rerun recording of a run: camera, depth, floor mask, keyframes, slices and meshes per
    snapshot, every loss and probe value per update, and a cbf-check in RUN/cbf-check."""
    from rnbf_cli.viz.offline import ViewOptions, record_run

    opts = ViewOptions(out=out, above_floor=above_floor, image_every=image_every, check=check, spawn=spawn, force=force)
    with progress() as bar:
        summary = record_run(run, opts, on_step=lambda name, n: _counter(bar, name, n))
    if as_json:
        emit_json(summary)
    else:
        stdout.print(
            f"recording: {summary['recording']} ({summary['frames']['poses']} frames, "
            f"{summary['updates']} updates, {summary[SNAPSHOTS]} snapshots); {summary['open']}",
            soft_wrap=True,
        )


def _counter(bar, name: str, total: int):
    task = bar.add_task(name, total=total, rate="")
    return lambda: bar.advance(task)


def register(app: typer.Typer) -> None:
    app.command("view")(handle_errors(view))
