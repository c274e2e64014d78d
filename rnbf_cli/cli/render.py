"""`rnbf render`: a posed RGB-D sequence of a mesh, with a depth-noise model, as a dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from rnbf_cli.cli.common import emit_json, handle_errors, progress


def render(
    mesh: Path = typer.Argument(..., help="A triangle mesh (PLY, OBJ, ...), e.g. replica-office0/mesh.ply."),
    out: Path = typer.Argument(..., help="Output dataset folder."),
    poses: Path = typer.Option(..., "--poses", help="traj.txt, TUM groundtruth.txt, or a dataset folder."),
    intrinsics: Optional[str] = typer.Option(None, help="'fx fy cx cy w h' (default: cam_params.json beside the mesh)."),
    scale: float = typer.Option(1.0, help="Resize the camera by this factor (e.g. 0.5)."),
    first: Optional[int] = typer.Option(None, help="Use the first N poses."),
    every: int = typer.Option(1, help="Use every N-th pose."),
    fps: float = typer.Option(30.0, help="Frame rate when the poses carry no timestamps."),
    noise: str = typer.Option("none", help="none | kinect | d435 | a YAML file of noise parameters."),
    seed: int = typer.Option(0, help="Noise seed."),
    force: bool = typer.Option(False, "--force", help="Replace OUT."),
    json_out: bool = typer.Option(False, "--json", help="Print the manifest as JSON."),
):
    """Render a posed RGB-D sequence of a mesh (open3d raycasting) into the normalized dataset."""
    from rnbf_cli.cli.ingest import parse_intrinsics, print_summary
    from rnbf_cli.render.sequence import RenderOptions, render_dataset

    opts = RenderOptions(
        intrinsics=parse_intrinsics(intrinsics, (6,)),
        scale=scale,
        first=first,
        every=every,
        fps=fps,
        noise=noise,
        seed=seed,
        force=force,
    )
    with progress() as bar:
        manifest = render_dataset(mesh, out, poses, opts, on_start=lambda n: _counter(bar, n))
    emit_json(manifest) if json_out else print_summary(manifest, out)


def _counter(bar, total: int):
    task = bar.add_task("render", total=total, rate="")
    return lambda k: bar.advance(task)


def register(app: typer.Typer) -> None:
    app.command()(handle_errors(render))
