"""A TSDF baseline run (written by baselines/tsdf.py; read here through its run folder alone)
as a DistanceField."""

from __future__ import annotations

import numpy as np


class TsdfField:
    """The fused result: unsigned distance to the extracted mesh, signed by the TSDF voxel
    nearest the point (inside the truncation band), positive beyond the band, where only free
    space was integrated; gradients by central differences."""

    def __init__(self, run, delta: float = 0.01):
        from rnbf_cli.fields.mesh_field import SignedMeshField
        from rnbf_cli.geometry.nearest import NearestPoints
        self.mesh = SignedMeshField(run.tsdf_mesh_file, delta, label="tsdf")
        v = np.load(run.tsdf_voxels_file)
        self.voxel = float(v["voxel"])
        self.trunc = float(run.meta.get("trunc_m", 8.0 * self.voxel))  # the fusion's truncation band
        self.tree = NearestPoints(v["coords"])
        self.tsdf = v["tsdf"].astype(np.float32)
        self.delta = delta
        self.time = None
        self.label = "tsdf"

    def sdf(self, points) -> np.ndarray:
        p = np.asarray(points, np.float32).reshape(-1, 3)
        unsigned = np.abs(self.mesh.sdf(p))
        dist, idx = self.tree.query(p)
        near = dist <= 1.5 * self.voxel
        sign = np.ones(len(p), np.float32)
        sign[near] = np.where(self.tsdf[idx[near]] < 0, -1.0, 1.0)
        band = unsigned < self.trunc
        unknown = band & ~near  # in the band but no integrated voxel: the closest face decides
        if unknown.any():
            by_face = self.mesh.sdf(p[unknown])
            sign[unknown] = np.where(by_face < 0, -1.0, 1.0)
        return sign * unsigned

    def query(self, points):
        from rnbf_cli.fields.base import central_difference_gradient
        return self.sdf(points), central_difference_gradient(self.sdf, points, self.delta).astype(np.float32)
