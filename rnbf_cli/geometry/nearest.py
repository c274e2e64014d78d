"""Nearest-neighbour queries over a point set, through open3d's own search.

Why not scipy's cKDTree: in long processes that also load open3d and torch it crashed natively
(twice in this project's test suite). Mixing their native libraries in one process is a known
source of such crashes (see open3d issues #1426 and #6757). open3d is loaded wherever this is
used anyway.
"""

from __future__ import annotations

import numpy as np


class NearestPoints:
    def __init__(self, points: np.ndarray):
        import open3d.core as o3c
        self._o3c = o3c
        pts = np.ascontiguousarray(np.asarray(points, np.float32).reshape(-1, 3))
        if not len(pts):
            raise ValueError("NearestPoints needs at least one point")
        self.nns = o3c.nns.NearestNeighborSearch(o3c.Tensor(pts))
        self.nns.knn_index()

    def query(self, points: np.ndarray, chunk: int = 200_000) -> tuple[np.ndarray, np.ndarray]:
        """(distance (N,), index (N,)) of each query point's nearest point."""
        q = np.ascontiguousarray(np.asarray(points, np.float32).reshape(-1, 3))
        dist = np.empty(len(q), np.float64)
        idx = np.empty(len(q), np.int64)
        for i in range(0, len(q), chunk):
            ind, d2 = self.nns.knn_search(self._o3c.Tensor(q[i:i + chunk]), 1)
            idx[i:i + chunk] = ind.numpy()[:, 0]
            dist[i:i + chunk] = np.sqrt(d2.numpy()[:, 0])
        return dist, idx
