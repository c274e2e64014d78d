"""A TSDF baseline run (written by baselines/tsdf.py; read here through its run folder alone)
as a DistanceField."""

from __future__ import annotations

import numpy as np


class TsdfField:
    """The fused result: unsigned distance to the extracted mesh, signed by the TSDF voxel
    nearest the point (inside the truncation band), positive beyond the band, where only free
    space was integrated; gradients by central differences. Before any surface was fused, every
    point is `EMPTY_M` from one: the TSDF's reading of unobserved space is free. A map queried
    while it grows (rnbf simulate's tsdf) gives a `lookup` of its voxels instead of their list:
    indexing every voxel again at each update would cost more than the fusion itself."""

    EMPTY_M = 10.0

    def __init__(self, run, delta: float = 0.01):
        from rnbf_cli.render.raycast import load_mesh

        v = np.load(run.tsdf_voxels_file)
        voxel = float(v["voxel"])
        trunc = float(run.meta.get("trunc_m", 8.0 * voxel))  # the fusion's truncation band
        self._init(load_mesh(run.tsdf_mesh_file), v["coords"], v["tsdf"], voxel, trunc, delta)

    @classmethod
    def from_arrays(cls, mesh, coords, tsdf, voxel: float, trunc: float, delta: float = 0.01, lookup=None) -> "TsdfField":
        """A field straight from a fusion in memory (baselines/tsdf.TsdfFusion.field): the
        voxels as arrays, or (coords and tsdf None) `lookup(points) -> (tsdf, integrated)`, the
        voxel sample nearest each point."""
        f = cls.__new__(cls)
        f._init(mesh, coords, tsdf, voxel, trunc, delta)
        f.lookup = lookup
        return f

    def _init(self, mesh, coords, tsdf, voxel: float, trunc: float, delta: float) -> None:
        from rnbf_cli.fields.mesh_field import SignedMeshField
        from rnbf_cli.geometry.nearest import NearestPoints

        self.empty = len(mesh.triangles) == 0 or (coords is not None and len(coords) == 0)
        self.mesh = None if self.empty else SignedMeshField(mesh, delta, label="tsdf")
        self.tree = None if self.empty or coords is None else NearestPoints(np.asarray(coords, np.float32))
        self.tsdf = None if tsdf is None else np.asarray(tsdf, np.float32)
        self.voxel, self.trunc, self.delta = voxel, trunc, delta
        self.time = None
        self.label = "tsdf"
        self.lookup = None

    def _nearest_voxel(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(TSDF of the voxel nearest each point, whether one lies within 1.5 voxels)."""
        if self.lookup is not None:
            return self.lookup(p)
        dist, idx = self.tree.query(p)
        return self.tsdf[idx], dist <= 1.5 * self.voxel

    def sdf(self, points) -> np.ndarray:
        p = np.asarray(points, np.float32).reshape(-1, 3)
        if self.empty:
            return np.full(len(p), self.EMPTY_M, np.float32)
        unsigned = np.abs(self.mesh.sdf(p))
        value, near = self._nearest_voxel(p)
        sign = np.ones(len(p), np.float32)
        sign[near] = np.where(value[near] < 0, -1.0, 1.0)
        band = unsigned < self.trunc
        unknown = band & ~near  # in the band but no integrated voxel: the closest face decides
        if unknown.any():
            by_face = self.mesh.sdf(p[unknown])
            sign[unknown] = np.where(by_face < 0, -1.0, 1.0)
        return sign * unsigned

    def query(self, points):
        from rnbf_cli.fields.base import central_difference_gradient

        return self.sdf(points), central_difference_gradient(self.sdf, points, self.delta).astype(np.float32)
