"""`rnbf export-mesh` and `rnbf export-slice`."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from rnbf_cli.cli.common import emit_json, handle_errors, parse_floats, progress, stdout
from rnbf_cli.export import CROP_OBSERVED

# Options both export commands take (typer needs them in each signature).
RunArg = typer.Argument(..., help="A run folder from `rnbf train`.")
BoundsOpt = typer.Option(None, "--bounds", help="xmin ymin zmin xmax ymax zmax (default: observed region + margin).")
MarginOpt = typer.Option(0.2, help="Margin (m) around the observed region for default bounds.")
SnapshotOpt = typer.Option(None, "--snapshot", help="Use snapshot K.")
ForceOpt = typer.Option(False, "--force", help="Overwrite existing outputs.")
JsonOpt = typer.Option(False, "--json", help="Print a JSON summary on stdout.")


def _region(bounds: str | None, margin: float):
    from rnbf_cli.export.run_export import Region

    return Region(parse_floats(bounds, (6,), "--bounds"), margin)


def export_mesh(
    run: Path = RunArg,
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Output file (default RUN/mesh_<which>.<format>)."),
    resolution: Optional[float] = typer.Option(None, help="Voxel size in metres (default: 0.02)."),
    grid: Optional[int] = typer.Option(None, "--grid", help="Voxels along the longest side, instead of --resolution."),
    bounds: Optional[str] = BoundsOpt,
    margin: float = MarginOpt,
    level: float = typer.Option(0.0, help="Isosurface value; the safety margin shows the barrier's boundary."),
    crop_observed: float = typer.Option(
        CROP_OBSERVED,
        "--crop-observed",
        help="Drop faces farther than this (m) from every observed point: space no frame saw (0: keep every face).",
    ),
    at: Optional[float] = typer.Option(None, "--at", help="Use the snapshot at this replay time (s)."),
    snapshot: Optional[int] = SnapshotOpt,
    simplify_to: Optional[int] = typer.Option(None, "--simplify", help="Decimate to about N faces."),
    color: str = typer.Option("none", "--color", help="none | normals | images."),
    fmt: str = typer.Option("ply", "--format", help="ply | obj | glb."),
    max_memory_gb: float = typer.Option(2.0, help="Refuse grids needing more memory than this."),
    force: bool = ForceOpt,
    json_out: bool = JsonOpt,
):
    """Extract the SDF's level set as a mesh (marching cubes), for any standard viewer."""
    from rnbf_cli.export.run_export import MeshExport
    from rnbf_cli.export.run_export import export_mesh as export

    opts = MeshExport(
        out=out,
        resolution=resolution,
        grid=grid,
        region=_region(bounds, margin),
        level=level,
        crop_observed=crop_observed,
        at=at,
        snapshot=snapshot,
        simplify_to=simplify_to,
        color=color,
        fmt=fmt,
        max_memory_gb=max_memory_gb,
        force=force,
    )
    with progress() as bar:
        task = bar.add_task("query", total=None, rate="")
        summary = export(run, opts, on_chunk=lambda j, n: bar.update(task, completed=j, total=n))
    emit_json(summary) if json_out else print_mesh(summary)


def print_mesh(summary: dict) -> None:
    g = summary["grid"]
    made = "the TSDF's fused surface" if g is None else f"{'x'.join(map(str, g['shape']))} grid at {g['voxel']:g} m"
    stdout.print(
        f"wrote {summary['mesh']}: {summary['vertices']} vertices, {summary['faces']} faces ({made}, {summary['model']})"
    )


def export_slice(
    run: Path = RunArg,
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Output folder (default RUN/slices)."),
    axis: str = typer.Option("z", help="The plane's normal axis: x, y or z."),
    at: Optional[float] = typer.Option(None, "--at", help="Plane coordinate along the axis (world, m)."),
    above_floor: Optional[float] = typer.Option(None, "--above-floor", help="Plane height above the fitted floor (m)."),
    bounds: Optional[str] = BoundsOpt,
    margin: float = MarginOpt,
    resolution: float = typer.Option(0.02, help="Cell size in metres."),
    time: Optional[float] = typer.Option(None, "--time", help="Use the snapshot at this replay time (s)."),
    snapshot: Optional[int] = SnapshotOpt,
    every: Optional[float] = typer.Option(None, "--every", help="A series: one slice every S seconds of replay."),
    animation: Optional[str] = typer.Option(None, help="With --every: assemble into NAME.gif or NAME.mp4."),
    safety_margin: float = typer.Option(0.3, help="Draw this contour too (the barrier's boundary)."),
    quiver: bool = typer.Option(False, "--quiver", help="Draw gradient arrows."),
    force: bool = ForceOpt,
    json_out: bool = JsonOpt,
):
    """Write an SDF slice (axis-aligned, or parallel to the fitted floor): .npy + JSON, PNG heat map."""
    from rnbf_cli.export.run_export import SliceExport, export_slices

    opts = SliceExport(
        out=out,
        axis=axis,
        at=at,
        above_floor=above_floor,
        region=_region(bounds, margin),
        resolution=resolution,
        time=time,
        snapshot=snapshot,
        every=every,
        animation=animation,
        safety_margin=safety_margin,
        quiver=quiver,
        force=force,
    )
    with progress() as bar:
        summary = export_slices(run, opts, on_start=lambda n: _counter(bar, n))
    emit_json(summary) if json_out else print_slices(summary)


def print_slices(summary: dict) -> None:
    for x in summary["outputs"]:
        stdout.print("wrote " + (x.get("png") or x.get("animation")))


def _counter(bar, total: int):
    task = bar.add_task("slices", total=total, rate="")
    return lambda: bar.advance(task)


def register(app: typer.Typer) -> None:
    app.command("export-mesh")(handle_errors(export_mesh))
    app.command("export-slice")(handle_errors(export_slice))
