"""The DistanceField protocol."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class DistanceField(Protocol):
    def query(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance (N,) and its gradient (N, 3) at world points (N, 3), float32."""
        ...


def central_difference_gradient(fn, points: np.ndarray, delta: float = 0.01) -> np.ndarray:
    """d fn / dx by central differences (iSDF's practice for ground truth: delta = 1 cm)."""
    p = np.asarray(points, np.float32).reshape(-1, 3)
    g = np.zeros(p.shape, np.float64)
    for k in range(3):
        e = np.zeros(3, np.float32)
        e[k] = delta
        g[:, k] = (np.asarray(fn(p + e), np.float64) - np.asarray(fn(p - e), np.float64)) / (2 * delta)
    return g
