"""A triangle mesh as a signed DistanceField: open3d distance, signed by the closest face's normal,
gradient by central differences. Used for the TSDF baseline's mesh (its faces point to free
space), and as a parametric ground-truth field."""

from __future__ import annotations

from pathlib import Path

import numpy as np


class SignedMeshField:
    def __init__(self, mesh, delta: float = 0.01, label: str = "mesh"):
        from rnbf_cli.thirdparty import open3d

        o3d = open3d()
        if isinstance(mesh, (str, Path)):
            from rnbf_cli.render.raycast import load_mesh

            mesh = load_mesh(mesh)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        self.delta = delta
        self.time = None
        self.label = label
        self._o3c = o3d.core

    def sdf(self, points) -> np.ndarray:
        p = np.asarray(points, np.float32).reshape(-1, 3)
        ans = self.scene.compute_closest_points(self._o3c.Tensor(p))
        closest = ans["points"].numpy()
        normal = ans["primitive_normals"].numpy()
        d = np.linalg.norm(p - closest, axis=1)
        sign = np.where(((p - closest) * normal).sum(1) >= 0, 1.0, -1.0)
        return (sign * d).astype(np.float32)

    def query(self, points):
        from rnbf_cli.fields.base import central_difference_gradient

        return self.sdf(points), central_difference_gradient(self.sdf, points, self.delta).astype(np.float32)
