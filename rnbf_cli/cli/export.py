"""`rnbf export-mesh` and `rnbf export-slice`."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from rnbf_cli.cli.common import emit_json, handle_errors, progress, stdout

# Options both export commands take (typer needs them in each signature).
RunArg = typer.Argument(..., help="A run folder from `rnbf train`.")
BoundsOpt = typer.Option(None, "--bounds", help="xmin ymin zmin xmax ymax zmax (default: observed region + margin).")
MarginOpt = typer.Option(0.2, help="Margin (m) around the observed region for default bounds.")
SnapshotOpt = typer.Option(None, "--snapshot", help="Use snapshot K.")
ForceOpt = typer.Option(False, "--force", help="Overwrite existing outputs.")
JsonOpt = typer.Option(False, "--json", help="Print a JSON summary on stdout.")


def _bounds(run, text, margin, until=None):
    from rnbf_cli.cli.common import parse_floats
    from rnbf_cli.export.grid import observed_bounds
    if text:
        v = parse_floats(text, (6,), "--bounds")
        return v[:3], v[3:], None
    pts = run.observed_points(until=until)
    lo, hi = observed_bounds(pts, margin)
    return lo, hi, pts


def register(app: typer.Typer) -> None:
    @app.command("export-mesh")
    @handle_errors
    def export_mesh(
        run: Path = RunArg,
        out: Optional[Path] = typer.Option(None, "--out", "-o", help="Output file (default RUN/mesh_<which>.<format>)."),
        resolution: Optional[float] = typer.Option(None, help="Voxel size in metres (default: 0.02)."),
        grid: Optional[int] = typer.Option(None, "--grid", help="Voxels along the longest side, instead of --resolution."),
        bounds: Optional[str] = BoundsOpt,
        margin: float = MarginOpt,
        level: float = typer.Option(0.0, help="Isosurface value; the safety margin shows the barrier's boundary."),
        crop_observed: Optional[float] = typer.Option(None, "--crop-observed", help="Drop faces farther than this (m) from observed points."),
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
        from rnbf_cli.errors import ConfigError
        from rnbf_cli.export.grid import Grid, sample_field
        from rnbf_cli.export.mesh import color_by_normals, color_from_frames, crop_to_observed, extract_mesh, simplify, write_mesh
        from rnbf_cli.fields.neural import Run
        from rnbf_cli.io import check_output_free
        if color not in ("none", "normals", "images"):
            raise ConfigError(f"--color must be none, normals or images (got '{color}')")
        if fmt not in ("ply", "obj", "glb"):
            raise ConfigError(f"--format must be ply, obj or glb (got '{fmt}')")
        r = Run(run)
        field = r.field(snapshot=snapshot, at=at)
        which = "final" if field.time is None else f"t{field.time - r.start_time():.2f}"
        out = out or run / f"mesh_{which}.{fmt}"
        check_output_free(out, force)
        until = None if field.time is None else field.time
        lo, hi, pts = _bounds(r, bounds, margin, until)
        if resolution is None and grid is None:
            resolution = 0.02
        g = Grid.from_bounds(lo, hi, resolution, grid, budget=int(max_memory_gb * 2**30))
        with progress() as bar:
            task = bar.add_task("query", total=int(__import__("numpy").prod(g.shape)), rate="")
            sdf = sample_field(field, g, on_chunk=lambda j, n: bar.update(task, completed=j))
        mesh = extract_mesh(sdf, g, level)
        if crop_observed is not None:
            pts = pts if pts is not None else r.observed_points(until=until)
            mesh = crop_to_observed(mesh, pts, crop_observed)
        if simplify_to:
            mesh = simplify(mesh, simplify_to)
        if color == "normals":
            mesh = color_by_normals(mesh, field)
        elif color == "images":
            ds = r.dataset()
            n = len(ds) if until is None else int((ds.timestamps <= until + 1e-9).sum())
            mesh = color_from_frames(mesh, ds, list(range(0, n, max(1, n // 30))))
        write_mesh(mesh, out, fmt)
        summary = {"mesh": str(out), "vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces)),
                   "grid": g.to_dict(), "level": level, "model": field.label}
        emit_json(summary) if json_out else stdout.print(
            f"wrote {out}: {summary['vertices']} vertices, {summary['faces']} faces "
            f"({'x'.join(map(str, g.shape))} grid at {g.voxel:g} m, {field.label})")

    @app.command("export-slice")
    @handle_errors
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
        import numpy as np

        from rnbf_cli.errors import ConfigError
        from rnbf_cli.export.slice import (SliceSpec, assemble_animation, compute_slice, floor_plane,
                                           plot_slice, save_slice_arrays)
        from rnbf_cli.fields.neural import Run
        from rnbf_cli.io import check_output_free
        if (at is None) == (above_floor is None):
            raise ConfigError("give exactly one of --at (world coordinate) or --above-floor (height)")
        if every is not None and (time is not None or snapshot is not None):
            raise ConfigError("--every makes a series; it does not combine with --time or --snapshot")
        if animation and every is None:
            raise ConfigError("--animation needs --every")
        if every is not None and every <= 0:
            raise ConfigError(f"--every must be > 0 (got {every})")
        r = Run(run)
        out = out or run / "slices"
        lo, hi, _ = _bounds(r, bounds, margin)
        if above_floor is not None:  # a plane parallel to the fitted floor, even where it is tilted
            n, d = floor_plane(r.floor)
            spec = SliceSpec.on_plane(n, d, above_floor, lo, hi, resolution)
            where = f"floor{above_floor:+.2f}"
        else:
            spec = SliceSpec.make(axis, at, lo, hi, resolution)
            where = f"{spec.axis}{spec.at:+.2f}"
        ds = r.dataset()
        traj = ds.poses[:, :3, 3]
        t0 = float(ds.timestamps[0])

        def one(field, stem, vmax=None):
            sdf, grad = compute_slice(field, spec)
            npy, png = out / f"{stem}.npy", out / f"{stem}.png"
            for p in (npy, png):
                check_output_free(p, force)
            t = None if field.time is None else field.time
            seen = traj if t is None else traj[ds.timestamps <= t + 1e-9]
            save_slice_arrays(sdf, spec, npy, {"model": field.label,
                                               "time_s": None if t is None else round(t - t0, 6)})
            title = (f"SDF {above_floor:g} m above the fitted floor" if above_floor is not None
                     else f"SDF {spec.axis} = {spec.at:.2f} m")
            title += "" if t is None else f", t = {t - t0:.1f} s"
            plot_slice(sdf, grad, spec, png, margin=safety_margin, quiver=quiver, trajectory=seen,
                       current=seen[-1] if len(seen) else None, vmax=vmax, title=title)
            return {"npy": str(npy), "png": str(png), "model": field.label,
                    "min": float(sdf.min()), "max": float(sdf.max())}

        results = []
        if every is None:
            field = r.field(snapshot=snapshot, at=time)
            stem = f"slice_{where}" + ("" if field.time is None else f"_t{field.time - t0:06.2f}")
            results.append(one(field, stem))
        else:
            if not r.snapshots:
                raise ConfigError(f"{run}: run has no snapshots; train with --snapshot-every S to use --every")
            duration = r.snapshots[-1]["time"] - t0
            times = np.arange(0.0, duration + 1e-9, every)
            with progress() as bar:
                task = bar.add_task("slices", total=len(times), rate="")
                for t in times:
                    field = r.field(at=float(t))
                    results.append(one(field, f"slice_{where}_t{t:06.2f}", vmax=1.0))
                    bar.advance(task)
            if animation:
                anim = out / animation
                check_output_free(anim, force)
                assemble_animation([Path(x["png"]) for x in results], anim)
                results.append({"animation": str(anim)})
        summary = {"slice": spec.to_dict(), "outputs": results}
        if json_out:
            emit_json(summary)
        else:
            for x in results:
                stdout.print("wrote " + (x.get("png") or x.get("animation")))
