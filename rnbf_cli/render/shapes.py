"""Coloured primitive meshes that the generated scenes are built from (the fixture's room, the
simulation's box and hospital scenes, a scenario's appearing boxes)."""

from __future__ import annotations

import numpy as np


def box_mesh(lo, hi, rgb):
    """An axis-aligned box from corner `lo` to corner `hi`, painted `rgb` (0-1), as an open3d mesh."""
    from rnbf_cli.thirdparty import open3d

    o3d = open3d()
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = o3d.geometry.TriangleMesh.create_box(*(hi - lo))
    m.translate(lo)
    m.paint_uniform_color(rgb)
    return m


def joined(parts):
    """One mesh of several."""
    mesh = parts[0]
    for p in parts[1:]:
        mesh += p
    return mesh
