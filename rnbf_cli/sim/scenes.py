"""The worlds a simulation drives through: a triangle mesh, its up axis and its floor.

Two generated scenes (library code, like the fixtures), and any mesh file:
- `box`: a floor with one box between start and goal; the smallest closed-loop test;
- `hospital`: a corridor opening into a ward, with beds, carts and a column, walls of several
  colours and a floor of its own colour, so both floor segmenters have something to do;
- a mesh file (e.g. Replica office0, z up): its floor height is found from its upward faces.
`obstacles` is the scene without its floor: what the robot may not touch, and the ground truth
of the parametric CBF-QP.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rnbf_cli.errors import ConfigError
from rnbf_cli.render.shapes import box_mesh, joined

FLOOR_RGB = (0.62, 0.70, 0.80)  # a pale blue no other part uses
GENERATED = ("box", "hospital")


@dataclass
class Scene:
    name: str
    mesh: object  # open3d TriangleMesh with vertex colours and triangle normals
    up: np.ndarray  # (3,) unit
    floor: float  # height of the floor along `up`
    obstacles: object  # the mesh without its floor triangles
    path: str | None = None  # the mesh file, for scenes read from one

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        v = np.asarray(self.mesh.vertices)
        return v.min(0), v.max(0)


def load_scene(spec: str, up=(0.0, 0.0, 1.0), floor: float | None = None, where: str = "scene") -> Scene:
    """A generated scene by name, or a mesh file (relative paths already resolved by the caller)."""
    from rnbf_cli.thirdparty import open3d

    o3d = open3d()
    up = np.asarray(up, float) / np.linalg.norm(up)
    if spec in GENERATED:
        mesh = _box_scene() if spec == "box" else _hospital(o3d)
        mesh.compute_triangle_normals()
        return Scene(spec, mesh, np.array([0.0, 0.0, 1.0]), 0.0, without_floor(mesh, np.array([0, 0, 1.0]), 0.0))
    from rnbf_cli.render.raycast import load_mesh

    path = Path(spec)
    if not path.exists():
        raise ConfigError(f"{where}: '{spec}' is neither a generated scene ({', '.join(GENERATED)}) nor a mesh file")
    mesh = load_mesh(path)
    mesh.compute_triangle_normals()
    if floor is None:
        floor = floor_height(mesh, up)
    return Scene(path.stem, mesh, up, float(floor), without_floor(mesh, up, float(floor)), str(path.resolve()))


def floor_height(mesh, up: np.ndarray, bin_m: float = 0.02) -> float:
    """The height (along up) holding the most upward-facing area among the lowest 20 % of it."""
    v, t = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    n = np.asarray(mesh.triangle_normals)
    a = 0.5 * np.linalg.norm(np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]), axis=1)
    h = (v[t] @ up).mean(1)
    flat = (n @ up) > 0.9
    if not flat.any():
        raise ConfigError("the scene mesh has no upward-facing faces to find its floor from; give floor_height")
    lo = np.percentile(h[flat], 1)
    keep = flat & (h <= lo + 0.2 * (np.percentile(h[flat], 99) - lo) + bin_m)
    hist, edges = np.histogram(h[keep], bins=max(1, int(np.ptp(h[keep]) / bin_m) + 1), weights=a[keep])
    k = int(np.argmax(hist))
    return float(0.5 * (edges[k] + edges[k + 1]))


def without_floor(mesh, up: np.ndarray, floor: float, tol: float = 0.03):
    """The mesh less every triangle lying entirely at or below the floor (plus tol)."""
    import copy

    v, t = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    top = (v[t] @ up).max(1)
    out = copy.deepcopy(mesh)
    out.remove_triangles_by_mask(top <= floor + tol)
    out.remove_unreferenced_vertices()
    return out


def _box_scene():
    """An 8 x 4 m room with one 1.5 m box at x = 2 whose edge is 0.1 m from the x axis. (A flat
    face dead across the line would hold a CBF-QP in the symmetric deadlock of every
    gradient-based filter: the gradient has no sideways part to steer by.)"""
    wall = (0.80, 0.78, 0.72)
    return joined(
        [
            box_mesh((-1.6, -2.1, -0.1), (6.6, 2.1, 0.0), FLOOR_RGB),
            box_mesh((-1.6, -2.1, 0.0), (6.6, -2.0, 2.0), wall),
            box_mesh((-1.6, 2.0, 0.0), (6.6, 2.1, 2.0), wall),
            box_mesh((-1.6, -2.0, 0.0), (-1.5, 2.0, 2.0), (0.75, 0.74, 0.80)),
            box_mesh((6.5, -2.0, 0.0), (6.6, 2.0, 2.0), (0.82, 0.76, 0.70)),
            box_mesh((1.7, 0.1, 0.0), (2.3, 0.9, 1.5), (0.80, 0.15, 0.12)),
        ]
    )


def _hospital(o3d):
    """A 2 m corridor (x -6..2) opening into a 7 x 7 m ward (x 2..9), walls 2.5 m high."""
    H, t = 2.5, 0.1
    corridor, ward = (0.85, 0.82, 0.70), (0.78, 0.84, 0.76)
    parts = [
        box_mesh((-6.5, -4.0, -t), (9.5, 4.0, 0.0), FLOOR_RGB),
        # corridor walls and its closed end
        box_mesh((-6.0, 1.0, 0), (2.0, 1.0 + t, H), corridor),
        box_mesh((-6.0, -1.0 - t, 0), (2.0, -1.0, H), corridor),
        box_mesh((-6.0 - t, -1.0 - t, 0), (-6.0, 1.0 + t, H), (0.70, 0.72, 0.85)),
        # ward walls, the corridor opening in its west wall
        box_mesh((2.0, 1.0, 0), (2.0 + t, 3.5, H), ward),
        box_mesh((2.0, -3.5, 0), (2.0 + t, -1.0, H), ward),
        box_mesh((9.0, -3.5, 0), (9.0 + t, 3.5, H), (0.86, 0.76, 0.74)),
        box_mesh((2.0, 3.5, 0), (9.1, 3.5 + t, H), ward),
        box_mesh((2.0, -3.5 - t, 0), (9.1, -3.5, H), (0.74, 0.80, 0.88)),
    ]
    white, frame = (0.93, 0.93, 0.90), (0.45, 0.47, 0.52)
    for x in (3.2, 5.4, 7.6):  # beds along the north and south walls: a frame and a mattress
        for y0, y1 in ((2.4, 3.4), (-3.4, -2.4)):
            parts += [
                box_mesh((x - 0.45, y0, 0.0), (x + 0.45, y1, 0.35), frame),
                box_mesh((x - 0.45, y0, 0.35), (x + 0.45, y1, 0.6), white),
            ]
    for lo, hi in (((4.3, 1.2), (4.9, 1.6)), ((6.4, -1.9), (6.8, -1.3))):  # carts: a low shelf and a top
        parts += [box_mesh((*lo, 0.15), (*hi, 0.25), (0.55, 0.60, 0.70)), box_mesh((*lo, 0.8), (*hi, 0.9), (0.55, 0.60, 0.70))]
        for cx in (lo[0] + 0.03, hi[0] - 0.03):
            for cy in (lo[1] + 0.03, hi[1] - 0.03):
                parts.append(box_mesh((cx - 0.02, cy - 0.02, 0.0), (cx + 0.02, cy + 0.02, 0.8), frame))
    col = o3d.geometry.TriangleMesh.create_cylinder(radius=0.2, height=H, resolution=32, split=4)
    col.translate((5.5, 0.1, H / 2))  # the column between the corridor and the far wall
    col.paint_uniform_color((0.80, 0.55, 0.30))
    parts.append(col)
    return joined(parts)
