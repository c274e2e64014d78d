"""Render depth, colour, normals and hit triangles of a mesh at camera poses (open3d raycasting).

Library code: the fixture generator, the pose-convention test and the evaluation sequences use it.
Depth is z-depth along the optical axis (rays have z = 1 in the camera frame).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rnbf_cli.errors import InputError
from rnbf_cli.geometry.camera import Intrinsics, pixel_directions


@dataclass
class Rendering:
    depth: np.ndarray  # (H, W) float32 metres, 0 where nothing was hit
    rgb: np.ndarray  # (H, W, 3) uint8
    normals: np.ndarray  # (H, W, 3) float32 world-frame triangle normals
    triangle: np.ndarray  # (H, W) int64 hit triangle index, -1 for a miss


def load_mesh(path: Path):
    """An open3d legacy TriangleMesh, or an InputError naming the file."""
    from rnbf_cli.thirdparty import open3d

    o3d = open3d()
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: mesh file not found")
    mesh = o3d.io.read_triangle_mesh(str(path))
    if len(mesh.triangles) == 0:
        raise InputError(f"{path}: no triangles in mesh")
    return mesh


class MeshRenderer:
    def __init__(self, mesh):
        from rnbf_cli.thirdparty import open3d

        o3d = open3d()
        if isinstance(mesh, (str, Path)):
            mesh = load_mesh(mesh)
        self.vertices = np.asarray(mesh.vertices, dtype=np.float64)
        self.triangles = np.asarray(mesh.triangles, dtype=np.int64)
        colors = np.asarray(mesh.vertex_colors, dtype=np.float64)
        self.colors = colors if len(colors) == len(self.vertices) else np.full_like(self.vertices, 0.7)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(self.vertices.astype(np.float32)), o3d.core.Tensor(self.triangles.astype(np.uint32))
        )

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> dict:
        from rnbf_cli.thirdparty import open3d

        o3d = open3d()
        rays = np.concatenate([np.broadcast_to(origins, dirs.shape), dirs], -1).astype(np.float32)
        ans = self.scene.cast_rays(o3d.core.Tensor(rays.reshape(-1, 6)))
        return {k: v.numpy().reshape(dirs.shape[:-1] + tuple(v.shape[1:])) for k, v in ans.items()}

    def render(self, pose: np.ndarray, intr: Intrinsics) -> Rendering:
        dirs = pixel_directions(intr) @ pose[:3, :3].T
        ans = self.cast(pose[:3, 3], dirs)
        t = ans["t_hit"]
        hit = np.isfinite(t)
        tri = np.where(hit, ans["primitive_ids"].astype(np.int64), -1)
        uv = ans["primitive_uvs"]
        idx = self.triangles[np.where(hit, tri, 0)]  # (H, W, 3) vertex ids
        w = np.stack([1 - uv[..., 0] - uv[..., 1], uv[..., 0], uv[..., 1]], -1)[..., None]
        rgb = (self.colors[idx] * w).sum(-2)
        rgb = np.where(hit[..., None], rgb, 0.0)
        normals = np.where(hit[..., None], ans["primitive_normals"], 0.0).astype(np.float32)
        return Rendering(
            np.where(hit, t, 0.0).astype(np.float32), np.clip(np.round(rgb * 255), 0, 255).astype(np.uint8), normals, tri
        )

    def unsigned_distance(self, points: np.ndarray) -> np.ndarray:
        from rnbf_cli.thirdparty import open3d

        o3d = open3d()
        d = self.scene.compute_distance(o3d.core.Tensor(np.asarray(points, np.float32)))
        return d.numpy().astype(np.float64)
