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
        from rnbf_cli.thirdparty import open3d

        o3c = open3d().core
        self._o3c = o3c
        pts = np.ascontiguousarray(np.asarray(points, np.float32).reshape(-1, 3))
        if not len(pts):
            raise ValueError("NearestPoints needs at least one point")
        self.size = len(pts)
        self.nns = o3c.nns.NearestNeighborSearch(o3c.Tensor(pts))
        self.nns.knn_index()

    def query(self, points: np.ndarray, k: int = 1, chunk: int = 200_000) -> tuple[np.ndarray, np.ndarray]:
        """(distance, index) of each query point's nearest point: (N,) each for k = 1, else the
        k nearest, (N, k) each (k at most the number of points)."""
        q = np.ascontiguousarray(np.asarray(points, np.float32).reshape(-1, 3))
        dist = np.empty((len(q), k), np.float64)
        idx = np.empty((len(q), k), np.int64)
        for i in range(0, len(q), chunk):
            ind, d2 = self.nns.knn_search(self._o3c.Tensor(q[i : i + chunk]), k)
            idx[i : i + chunk] = ind.numpy().reshape(-1, k)
            dist[i : i + chunk] = np.sqrt(d2.numpy().reshape(-1, k))
        return (dist[:, 0], idx[:, 0]) if k == 1 else (dist, idx)


class ChangingPoints:
    """Exact nearest-point search over points that move or are added (row i stays point i),
    without building a k-d tree over all of them each time they change.

    Why: the frame cloud (sdf/surface_cloud.py) changes a few hundred of its points a frame, and
    one tree over all of them costs more each frame as the map grows (60 ms at 216,000 points).
    Here a base tree holds every point as it was at the last rebuild, and a small tree holds the
    points changed since (moved, or new). A query's nearest is the nearer of the two answers: the
    small tree's, and the base's nearest point that has not moved. When the base's nearest has
    moved, its next nearest (`PROBES`) are searched for one that has not; when all of those
    moved too and the small tree's answer is not nearer than them all, the base is rebuilt (rare).
    Distances are open3d's arithmetic throughout, so every distance equals that of one tree over
    the current points; only which of two equally near points is named may differ.

    When to rebuild: up to `SMALL` points, on every change (a small tree is cheap to build, and
    one search beats two: exactly one tree over the current points, as before this class). Above
    it, once the changed points outnumber `REBUILD_FRACTION` of them. The base is built in the
    order the caller gives (`order`), and its points and that order are the state, so a resumed
    run searches the same trees and names the same points.
    """

    SMALL, REBUILD_FRACTION, PROBES = 65_536, 1 / 16, (8, 64)

    def __init__(self):
        self.points = np.empty((0, 3), np.float32)  # the current points, by row
        self.order = np.empty(0, np.int64)  # the rows in the order a rebuilt base takes them
        self.base_points = np.empty((0, 3), np.float32)  # by row: where the base tree has each point
        self.base_order = np.empty(0, np.int64)  # the base tree's point i is row base_order[i]
        self.changed = np.zeros(0, bool)  # per row: not where the base tree has it
        self._base: NearestPoints | None = None
        self._fresh: tuple[NearestPoints, np.ndarray] | None = None  # the changed points' tree, their rows

    @property
    def nbytes(self) -> int:
        return self.base_points.nbytes + self.base_order.nbytes + self.changed.nbytes

    def update(self, points: np.ndarray, rows: np.ndarray | None = None, order: np.ndarray | None = None) -> None:
        """Take the current points (n, 3) float32, never fewer than before; `rows`: the ones
        that may have changed since the last call (None: any of them); `order`: the rows in the
        order a rebuilt base takes them (None: row order)."""
        n_base, before = len(self.base_points), len(self.changed)
        changed = np.ones(len(points), bool)
        changed[:before] = self.changed
        check = np.arange(n_base) if rows is None else rows[rows < n_base]
        changed[check] = (points[check] != self.base_points[check]).any(axis=1)
        self.points, self.changed, self._fresh = points, changed, None
        self.order = np.arange(len(points)) if order is None else np.asarray(order, np.int64)

    def restore(self, base_points: np.ndarray, base_order: np.ndarray) -> None:
        """The base of a saved search (`base_points`, `base_order`), before `update`."""
        self.base_points = np.ascontiguousarray(base_points, np.float32)
        self.base_order = np.asarray(base_order, np.int64)
        self._base = NearestPoints(self.base_points[self.base_order]) if len(self.base_order) else None
        self.changed = np.zeros(len(self.base_points), bool)

    def rebuild(self) -> None:
        self.restore(self.points.copy(), self.order.copy())
        self._fresh = None

    def query(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance (N,), row (N,)) of each query point's nearest current point."""
        n = len(self.points)
        if not n:
            raise ValueError("ChangingPoints has no points to search")
        n_changed = int(self.changed.sum())
        if n_changed > (0 if n <= self.SMALL else self.REBUILD_FRACTION * n):
            self.rebuild()
        fresh_d, fresh_r = self._fresh_nearest(q)
        if self._base is None:
            return fresh_d, fresh_r
        settled = self._unmoved_nearest(q, fresh_d)
        if settled is None:  # not settled by the probes: the base is out of date here
            self.rebuild()
            return self.query(q)
        base_d, base_r = settled
        take = base_d <= fresh_d
        return np.where(take, base_d, fresh_d), np.where(take, base_r, fresh_r)

    def _fresh_nearest(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rows = np.flatnonzero(self.changed)
        if not len(rows):
            return np.full(len(q), np.inf), np.zeros(len(q), np.int64)
        if self._fresh is None:
            self._fresh = (NearestPoints(self.points[rows]), rows)
        d, i = self._fresh[0].query(q)
        return d, self._fresh[1][i]

    def _unmoved_nearest(self, q: np.ndarray, fresh_d: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(distance, row) of each query's nearest base point that has not moved (inf where the
        changed points' answer is nearer than any could be), or None when some stays unsettled."""
        d, i = self._base.query(q)
        r = self.base_order[i]
        todo = self.changed[r]
        d[todo] = np.inf
        for k in self.PROBES:
            idx = np.flatnonzero(todo)
            if not len(idx):
                return d, r
            k = min(k, self._base.size)
            dk, ik = self._base.query(q[idx], k) if k > 1 else (d[idx, None], i[idx, None])
            rk = self.base_order[ik.reshape(len(idx), k)]
            dk = dk.reshape(len(idx), k)
            unmoved = np.where(self.changed[rk], np.inf, dk)
            j = unmoved.argmin(axis=1)
            best = unmoved[np.arange(len(idx)), j]
            found = np.isfinite(best)
            d[idx[found]], r[idx[found]] = best[found], rk[found, j[found]]
            # none unmoved among the k: every unmoved point lies at least the k-th distance away
            beaten = fresh_d[idx] <= dk.max(axis=1)
            todo[idx[found | beaten | (k == self._base.size)]] = False
        return (d, r) if not todo.any() else None
