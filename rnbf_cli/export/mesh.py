"""The zero (or any) level set of a field as a triangle mesh: marching cubes (scikit-image)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rnbf_cli.errors import ConfigError, InputError
from rnbf_cli.export.grid import Grid

MESH_FORMATS = ("ply", "obj", "glb")
OBJ_RECORDS = {"v", "vn", "vt", "f", "o", "g", "s", "l", "mtllib", "usemtl", "vp"}  # what an OBJ file holds


def extract_mesh(sdf: np.ndarray, grid: Grid, level: float = 0.0):
    """A trimesh.Trimesh of {x : sdf(x) = level}, in world coordinates, normals pointing to +sdf."""
    import trimesh
    from skimage.measure import marching_cubes

    if not (sdf.min() < level < sdf.max()):
        raise InputError(
            f"the field never crosses level {level:g} m inside these bounds "
            f"(range {sdf.min():.3f} .. {sdf.max():.3f} m): no surface to mesh"
        )
    verts, faces, _, _ = marching_cubes(sdf, level=level, spacing=(grid.voxel,) * 3, gradient_direction="descent")
    return trimesh.Trimesh(verts + grid.lo, faces, process=False)


def crop_to_observed(mesh, observed: np.ndarray, max_dist: float):
    """Drop faces whose centroid is farther than `max_dist` from every observed point (iSDF)."""
    from rnbf_cli.geometry.nearest import NearestPoints

    d, _ = NearestPoints(observed).query(mesh.triangles_center)
    mesh.update_faces(d <= max_dist)
    mesh.remove_unreferenced_vertices()
    return mesh


def simplify(mesh, faces: int):
    """Quadric decimation to about `faces` triangles (open3d)."""
    from rnbf_cli.thirdparty import open3d

    o3d = open3d()
    import trimesh

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(mesh.vertices), o3d.utility.Vector3iVector(mesh.faces))
    m = m.simplify_quadric_decimation(int(faces))
    return trimesh.Trimesh(np.asarray(m.vertices), np.asarray(m.triangles), process=False)


def color_by_normals(mesh, field):
    """Vertex colours from the field's gradient direction: (n + 1) / 2 as RGB."""
    _, g = field.query(mesh.vertices)
    n = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-9)
    mesh.visual.vertex_colors = np.c_[np.clip((n + 1) * 127.5, 0, 255).astype(np.uint8), np.full(len(n), 255, np.uint8)]
    return mesh


def color_from_frames(mesh, dataset, frames: list[int], tol: float = 0.05):
    """Vertex colours averaged over the frames that see each vertex (depth test within `tol`)."""
    from rnbf_cli.geometry.camera import project

    v = np.asarray(mesh.vertices)
    acc = np.zeros((len(v), 3))
    cnt = np.zeros(len(v))
    intr = dataset.intrinsics
    for i in frames:
        rgb = dataset.rgb(i)
        if rgb is None:
            raise InputError(f"{dataset.root}: the dataset has no colour images")
        depth = dataset.depth(i)
        u, w, z, ok = project(v, dataset.poses[i], intr)
        idx = np.nonzero(ok)[0]
        d = depth[w[idx], u[idx]]
        seen = (d > 0) & (np.abs(d - z[idx]) < tol)
        idx = idx[seen]
        acc[idx] += rgb[w[idx], u[idx]]
        cnt[idx] += 1
    col = np.where(cnt[:, None] > 0, acc / np.maximum(cnt, 1)[:, None], 128)
    mesh.visual.vertex_colors = np.c_[col.astype(np.uint8), np.full(len(v), 255, np.uint8)]
    return mesh


def write_mesh(mesh, path: Path, fmt: str) -> None:
    """The mesh into `path` (the caller's temp name: output.output_file swaps it in)."""
    if fmt not in MESH_FORMATS:
        raise ConfigError(f"--format must be ply, obj or glb (got '{fmt}')")
    mesh.export(Path(path), file_type=fmt)


def is_mesh_file(path: Path, fmt: str) -> bool:
    """Whether the file at `path` is a mesh of this format, so --force replaces only such files:
    a PLY or glTF binary by its magic bytes, an OBJ by text lines of its record types."""
    head = Path(path).read_bytes()[:4096]
    if fmt == "ply":
        return head.startswith(b"ply")
    if fmt == "glb":
        return head.startswith(b"glTF")
    try:
        lines = [l.split(maxsplit=1)[0] for l in head.decode().splitlines()[:-1] if l.strip()]
    except (UnicodeDecodeError, IndexError):
        return False
    return bool(lines) and all(w.startswith("#") or w in OBJ_RECORDS for w in lines)


def finish_mesh(mesh, run, field, opts, observed: np.ndarray | None):
    """What export-mesh does after marching cubes: crop to the observed points, simplify, colour
    (by normals, or from the frames seen by the field's time)."""
    if opts.crop_observed:
        observed = observed if observed is not None else run.observed_points(until=field.time)
        mesh = crop_to_observed(mesh, observed, opts.crop_observed)
    if opts.simplify_to:
        mesh = simplify(mesh, opts.simplify_to)
    if opts.color == "normals":
        mesh = color_by_normals(mesh, field)
    elif opts.color == "images":
        n = run.frames_until(field.time)
        mesh = color_from_frames(mesh, run.dataset(), list(range(0, n, max(1, n // 30))))
    return mesh
