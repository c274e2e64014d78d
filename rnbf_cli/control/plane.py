"""The robot's plane: where the unicycle drives, and the frame every top-down figure is drawn in."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from rnbf_cli.geometry.up import plane_axes


@dataclass
class PlanarFrame:
    """The robot's plane: a world point on it and two orthonormal in-plane axes."""

    origin: np.ndarray  # (3,)
    e1: np.ndarray  # (3,) heading 0
    e2: np.ndarray  # (3,) heading pi/2; e1 x e2 is the up axis

    @classmethod
    def from_up(cls, up, origin) -> "PlanarFrame":
        e1, e2 = plane_axes(up)
        return cls(np.asarray(origin, float), e1, e2)

    @cached_property
    def up(self) -> np.ndarray:
        """e1 x e2, once: np.cross costs tens of microseconds, and the controller asks every tick."""
        return np.cross(self.e1, self.e2)

    def to_world(self, xi) -> np.ndarray:
        xi = np.asarray(xi, float).reshape(-1, 2)
        return self.origin + xi[:, :1] * self.e1 + xi[:, 1:] * self.e2

    def to_plane(self, points) -> np.ndarray:
        d = np.asarray(points, float).reshape(-1, 3) - self.origin
        return np.stack([d @ self.e1, d @ self.e2], axis=1)

    def vector_to_plane(self, vecs) -> np.ndarray:
        v = np.asarray(vecs, float).reshape(-1, 3)
        return np.stack([v @ self.e1, v @ self.e2], axis=1)

    def heading(self, forward) -> float:
        f = self.vector_to_plane(forward)[0]
        return math.atan2(f[1], f[0])
