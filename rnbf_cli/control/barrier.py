"""Barrier functions h(xi) of a planar robot from a 3-D DistanceField: what the CBF-QP keeps
non-negative.

- `PointBarrier`: the SDF at one point of the robot minus a margin (what cbf-check uses: the
  camera). A point barrier underestimates how near an obstacle lower than that point comes.
- `BodyBarrier`: the robot is a vertical cylinder. The minimum of the SDF over a few heights on
  its axis, from just above the floor to its top, minus the radius and a margin, with the
  gradient of the minimising sample. Low obstacles count, and so does a floor the map did not
  segment out (an SDF that sees the floor as an obstacle makes h negative at the lowest sample).
  With a learned field it asks about the robot's own footprint, which a forward camera never
  sees (a camera 1.1 m up, pitched 15 deg, with a 58 deg vertical field of view sees the floor
  from about 1.1 m ahead): there the field is the network's extrapolation, not a measurement.
- `ElevationBarrier`: the RNBF authors' published controller: the SDF at the robot's point
  times the cosine of its gradient's elevation (the horizontal part of the distance), minus a
  fixed margin.
All of them return h and its in-plane gradient at the planar point xi.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rnbf_cli.control.plane import PlanarFrame

BARRIERS = ("point", "body", "rnbf-code")


@dataclass
class PointBarrier:
    frame: PlanarFrame
    height: float  # of the point above the plane's origin, along the up axis
    margin: float

    def __call__(self, field, xi) -> tuple[float, np.ndarray]:
        p = self.frame.to_world(xi) + self.height * self.frame.up
        s, g = field.query(p.astype(np.float32))
        return float(s[0]) - self.margin, self.frame.vector_to_plane(g)[0]


@dataclass
class BodyBarrier:
    frame: PlanarFrame
    heights: np.ndarray  # sample heights on the axis above the plane's origin
    radius: float
    margin: float

    @classmethod
    def cylinder(
        cls, frame: PlanarFrame, radius: float, height: float, margin: float, low: float = 0.1, samples: int = 5
    ) -> "BodyBarrier":
        return cls(frame, np.linspace(low, height, samples), radius, margin)

    def __call__(self, field, xi) -> tuple[float, np.ndarray]:
        base = self.frame.to_world(xi)[0]
        pts = base + self.heights[:, None] * self.frame.up
        s, g = field.query(pts.astype(np.float32))
        k = int(np.argmin(s))
        return float(s[k]) - self.radius - self.margin, self.frame.vector_to_plane(g[k])[0]


@dataclass
class ElevationBarrier:
    frame: PlanarFrame
    height: float
    margin: float = 0.46  # the published controller's margin

    def __call__(self, field, xi) -> tuple[float, np.ndarray]:
        p = self.frame.to_world(xi) + self.height * self.frame.up
        s, g = field.query(p.astype(np.float32))
        g = np.asarray(g[0], float)
        planar = self.frame.vector_to_plane(g)[0]
        cos_el = float(np.linalg.norm(planar)) / max(float(np.linalg.norm(g)), 1e-9)
        return float(s[0]) * cos_el - self.margin, planar * cos_el
