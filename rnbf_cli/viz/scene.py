"""What a recording shows of the field: the slice plane at the robot's height (or above the
fitted floor), the slice as an image, and a coarse mesh of a snapshot, cached between calls."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rnbf_cli.errors import InputError

SLICE_VOXEL = 0.03  # m: a slice image of a room is ~200 x 200
MESH_CELLS = 48  # voxels along the longest side of a snapshot's coarse mesh


def slice_plane(up: np.ndarray, floor_plane, above_floor: float | None, robot_points: np.ndarray, lo, hi):
    """The slice: parallel to the fitted floor at `above_floor`, else across the up axis at the
    robot's median height (the probe's positions)."""
    from rnbf_cli.export.slice import SliceSpec

    if above_floor is not None:
        if floor_plane is None:
            raise InputError("--above-floor: this run has no fitted floor (trained with floor.method none?)")
        return SliceSpec.on_plane(floor_plane.normal, floor_plane.offset, above_floor, lo, hi, SLICE_VOXEL)
    height = float(np.median(robot_points @ up)) if len(robot_points) else float(((lo + hi) / 2) @ up)
    return SliceSpec.on_plane(up, 0.0, height, lo, hi, SLICE_VOXEL)


def slice_values(query, spec) -> np.ndarray:
    """The SDF over the slice's cells; `query(points) -> (sdf, grad)`."""
    pts = spec.points()
    sdf = np.concatenate([query(pts[i : i + 65536])[0] for i in range(0, len(pts), 65536)])
    return sdf.reshape(spec.shape)


def coarse_mesh(field, lo, hi, cache: Path | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """Marching cubes on a coarse grid: (vertices, faces), or None where the field has no
    surface there. Kept in `cache` (an .npz) when given, and read from it next time."""
    if cache is not None and cache.exists():
        with np.load(cache) as z:
            return (z["vertices"], z["faces"]) if len(z["faces"]) else None
    from rnbf_cli.export.grid import Grid, sample_field
    from rnbf_cli.export.mesh import extract_mesh

    grid = Grid.from_bounds(lo, hi, None, MESH_CELLS)
    try:
        mesh = extract_mesh(sample_field(field, grid), grid, 0.0)
        out = (np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.uint32))
    except InputError:  # no zero crossing yet (the first snapshots)
        out = (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32))
    if cache is not None:
        from rnbf_cli.io import atomic_path

        with atomic_path(cache, suffix=".npz") as tmp:
            np.savez(tmp, vertices=out[0], faces=out[1])
    return out if len(out[1]) else None
