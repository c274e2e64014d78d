"""A run's field exported: a marching-cubes mesh, or SDF slices (one, or a series over replay
time with an animation). What `rnbf export-mesh` and `rnbf export-slice` do, for scripts too."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rnbf_cli.errors import ConfigError, InputError
from rnbf_cli.export import CROP_OBSERVED
from rnbf_cli.output import check_file_replaceable, output_file

MESH_COLORS = ("none", "normals", "images")


@dataclass
class Region:
    """Where to sample: explicit bounds, else the observed region plus a margin."""

    bounds: list[float] | None = None  # xmin ymin zmin xmax ymax zmax
    margin: float = 0.2

    def resolve(self, run, until: float | None = None):
        """(lo, hi, the observed points or None when the bounds were given)."""
        from rnbf_cli.export.grid import observed_bounds

        if self.bounds is not None:
            return np.asarray(self.bounds[:3]), np.asarray(self.bounds[3:]), None
        if not (np.isfinite(self.margin) and self.margin >= 0):
            raise ConfigError(f"--margin must be >= 0 (got {self.margin})")
        pts = run.observed_points(until=until)
        lo, hi = observed_bounds(pts, self.margin)
        return lo, hi, pts


@dataclass
class MeshExport:
    out: Path | None = None  # default RUN/mesh_<which>.<format>
    resolution: float | None = None  # voxel (m); default 0.02 unless `grid` is given
    grid: int | None = None  # voxels along the longest side
    region: Region = dataclasses.field(default_factory=Region)
    level: float = 0.0
    crop_observed: float = CROP_OBSERVED  # drop faces farther than this from every observed point; 0: keep all
    at: float | None = None
    snapshot: int | None = None
    simplify_to: int | None = None
    color: str = "none"
    fmt: str = "ply"
    max_memory_gb: float = 2.0
    force: bool = False

    def validate(self) -> None:
        if self.color not in MESH_COLORS:
            raise ConfigError(f"--color must be none, normals or images (got '{self.color}')")
        from rnbf_cli.export.mesh import MESH_FORMATS

        if self.fmt not in MESH_FORMATS:
            raise ConfigError(f"--format must be ply, obj or glb (got '{self.fmt}')")
        if self.out is not None and Path(self.out).suffix.lstrip(".").lower() not in ("", self.fmt):
            raise ConfigError(f"--out {self.out} does not end in .{self.fmt}; pass --format to match")
        if self.grid is not None and self.grid < 2:
            raise ConfigError(f"--grid must be >= 2 (got {self.grid})")
        if not self.crop_observed >= 0:
            raise ConfigError(f"--crop-observed must be >= 0 m (got {self.crop_observed}; 0 keeps every face)")
        if self.simplify_to is not None and self.simplify_to < 4:
            raise ConfigError(f"--simplify must be >= 4 faces (got {self.simplify_to})")


def export_mesh(run_path: Path, opts: MeshExport, on_chunk: Callable[[int, int], None] | None = None) -> dict:
    """Marching cubes over the chosen field; writes the mesh and returns a summary."""
    from rnbf_cli.export.grid import Grid, sample_field
    from rnbf_cli.export.mesh import extract_mesh, finish_mesh, is_mesh_file, write_mesh
    from rnbf_cli.fields.run import Run

    opts.validate()
    run = Run(run_path)
    field = run.field(snapshot=opts.snapshot, at=opts.at)
    which = "final" if field.time is None else f"t{field.time - run.start_time():.2f}"
    out = Path(opts.out or Path(run_path) / f"mesh_{which}.{opts.fmt}")
    with output_file(
        out, opts.force, kind=f"{opts.fmt} mesh", inputs=(run.path, run.model_file), accept=lambda p: is_mesh_file(p, opts.fmt)
    ) as tmp:  # an unwritable place fails now
        lo, hi, pts = opts.region.resolve(run, field.time)
        if run.is_tsdf:  # the fusion's own surface: marching its re-signed field would add phantom faces
            g, mesh = None, tsdf_surface(run)
        else:
            resolution = 0.02 if opts.resolution is None and opts.grid is None else opts.resolution
            g = Grid.from_bounds(lo, hi, resolution, opts.grid, budget=int(opts.max_memory_gb * 2**30))
            mesh = extract_mesh(sample_field(field, g, on_chunk=on_chunk), g, opts.level)
        mesh = finish_mesh(mesh, run, field, opts, pts)
        write_mesh(mesh, tmp, opts.fmt)
    return {
        "mesh": str(out),
        "vertices": int(len(mesh.vertices)),
        "faces": int(len(mesh.faces)),
        "grid": None if g is None else g.to_dict(),
        "level": opts.level,
        "model": field.label,
    }


def tsdf_surface(run):
    """A TSDF baseline run's fused mesh (its zero level, as the fusion extracted it), as trimesh."""
    import trimesh

    if not run.tsdf_mesh_file.exists():
        raise InputError(f"{run.tsdf_mesh_file}: missing; the TSDF run is incomplete, fuse it again with --force")
    try:
        return trimesh.load(run.tsdf_mesh_file, force="mesh", process=False)
    except Exception as err:  # trimesh raises many types for a damaged file
        raise InputError(f"{run.tsdf_mesh_file}: unreadable mesh ({type(err).__name__})") from None


@dataclass
class SliceExport:
    out: Path | None = None  # default RUN/slices
    axis: str = "z"
    at: float | None = None  # plane coordinate along the axis (world)
    above_floor: float | None = None  # or height above the fitted floor
    region: Region = dataclasses.field(default_factory=Region)
    resolution: float = 0.02
    time: float | None = None  # the snapshot at this replay time
    snapshot: int | None = None
    every: float | None = None  # a series: one slice every S seconds of replay
    animation: str | None = None  # with `every`: NAME.gif or NAME.mp4
    safety_margin: float = 0.3
    quiver: bool = False
    force: bool = False

    def validate(self) -> None:
        if (self.at is None) == (self.above_floor is None):
            raise ConfigError("give exactly one of --at (world coordinate) or --above-floor (height)")
        if self.every is not None and (self.time is not None or self.snapshot is not None):
            raise ConfigError("--every makes a series; it does not combine with --time or --snapshot")
        if self.animation and self.every is None:
            raise ConfigError("--animation needs --every")
        if self.animation and Path(self.animation).suffix not in (".gif", ".mp4"):
            raise ConfigError(f"--animation must end in .gif or .mp4 (got '{self.animation}')")
        if self.every is not None and not self.every > 0:
            raise ConfigError(f"--every must be > 0 (got {self.every})")


def export_slices(run_path: Path, opts: SliceExport, on_start: Callable[[int], Callable[[], None]] | None = None) -> dict:
    """One slice, or a series with an optional animation; returns the slice spec and the outputs."""
    from rnbf_cli.export.slice import SliceWriter, assemble_animation
    from rnbf_cli.fields.run import Run

    opts.validate()
    run = Run(run_path)
    out = Path(opts.out or Path(run_path) / "slices")
    out.mkdir(parents=True, exist_ok=True)  # an unwritable place fails now, not after the work
    lo, hi, _ = opts.region.resolve(run)
    writer = SliceWriter(run, opts, out, lo, hi)
    if opts.every is None:
        return {"slice": writer.spec.to_dict(), "outputs": [writer.write(run.field(snapshot=opts.snapshot, at=opts.time))]}
    if not run.snapshots:
        raise ConfigError(f"{run_path}: run has no snapshots; train with --snapshot-every S to use --every")
    times = np.arange(0.0, run.snapshots[-1]["time"] - run.start_time() + 1e-9, opts.every)
    anim = out / opts.animation if opts.animation else None
    if anim is not None:
        check_file_replaceable(anim, opts.force, "animation", None)
    tick = on_start(len(times)) if on_start else None
    results = []
    for t in times:
        results.append(writer.write(run.field(at=float(t)), t=float(t), vmax=1.0))
        if tick:
            tick()
    if anim is not None:
        assemble_animation([Path(x["png"]) for x in results], anim)
        results.append({"animation": str(anim)})
    return {"slice": writer.spec.to_dict(), "outputs": results}
