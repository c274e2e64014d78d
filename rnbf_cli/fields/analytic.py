"""Exact analytic fields: what tests compare exporters, metrics and controllers against."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SphereField:
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 1.0

    def query(self, points):
        p = np.asarray(points, np.float64).reshape(-1, 3) - np.asarray(self.center)
        r = np.linalg.norm(p, axis=1)
        g = p / np.maximum(r, 1e-12)[:, None]
        return (r - self.radius).astype(np.float32), g.astype(np.float32)


@dataclass
class PlaneField:
    """Signed distance to the plane normal . p + offset = 0 (positive on the normal's side)."""

    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    offset: float = 0.0

    def query(self, points):
        n = np.asarray(self.normal, np.float64)
        n = n / np.linalg.norm(n)
        p = np.asarray(points, np.float64).reshape(-1, 3)
        return (p @ n + self.offset).astype(np.float32), np.broadcast_to(n, p.shape).astype(np.float32)


@dataclass
class OffsetField:
    """Another field plus a constant: for tests of metrics against a known bias."""

    base: object
    offset: float

    def query(self, points):
        s, g = self.base.query(points)
        return s + np.float32(self.offset), g
