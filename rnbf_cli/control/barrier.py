"""Barrier functions h(xi) of a planar robot from a 3-D DistanceField: what the CBF-QP keeps
non-negative.

- `BodyBarrier` (the default): the robot is a vertical cylinder standing on the floor. The
  minimum of the field over heights on its axis, from the floor to its top, minus the radius,
  half the spacing of the heights and a margin, with the gradient of the minimising sample.
  Sound for any field that is a true distance: a distance is 1-Lipschitz, so every point of the
  axis lies within half a spacing of a sample and is at least (sample's distance - half the
  spacing) from an obstacle; h >= 0 then keeps every obstacle out of the radius, at every height.
  The floor is no obstacle (the field segments it out), so the lowest sample sits on it.
- `PointBarrier`: the field at one point of the robot minus a margin (the camera: the paper's
  barrier). It underestimates how near an obstacle lower or higher than that point comes.
- `ElevationBarrier`: the RNBF authors' published controller: the field at the robot's point
  times the cosine of its gradient's elevation (the horizontal part of the distance), minus a
  fixed margin, with the in-plane gradient normalised to unit length.
All of them return h and its in-plane gradient at the planar point xi.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rnbf_cli.control.plane import PlanarFrame

BARRIERS = ("auto", "body", "seen", "point", "rnbf-code")
FIELD_BARRIERS = ("body", "point", "rnbf-code")  # those that read a field alone (`seen` also reads the frames)
DEFAULT_BARRIER = "auto"  # rnbf simulate's: body on the true distance, seen on a map built from the frames
AXIS_SPACING = 0.1  # metres between the body barrier's heights: 13 queries for a 1.2 m robot


@dataclass
class PointBarrier:
    frame: PlanarFrame
    height: float  # of the point above the plane's origin, along the up axis
    margin: float

    def __call__(self, field, xi) -> tuple[float, np.ndarray]:
        p = self.frame.to_world(xi) + self.height * self.frame.up
        s, g = field.query(p.astype(np.float32))
        return float(s[0]) - self.margin, self.frame.vector_to_plane(g)[0]

    def values(self, field, xis) -> np.ndarray:
        """h at many planar points at once (no gradient)."""
        p = self.frame.to_world(xis) + self.height * self.frame.up
        return distances(field, p) - self.margin


@dataclass
class BodyBarrier:
    frame: PlanarFrame
    heights: np.ndarray  # sample heights on the axis above the plane's origin, evenly spaced
    radius: float
    margin: float

    @classmethod
    def cylinder(
        cls, frame: PlanarFrame, radius: float, height: float, margin: float, bottom: float = 0.0, spacing: float = AXIS_SPACING
    ) -> "BodyBarrier":
        """The cylinder from `bottom` (the floor, above the plane's origin) up `height` metres,
        sampled at both ends and at most `spacing` apart."""
        n = max(2, int(math.ceil(height / spacing - 1e-9)) + 1)
        return cls(frame, bottom + np.linspace(0.0, height, n), radius, margin)

    @property
    def gap(self) -> float:
        """How far a point of the axis can lie from its nearest sample: half the spacing."""
        return 0.5 * float(np.max(np.diff(self.heights))) if len(self.heights) > 1 else 0.0

    @property
    def offset(self) -> float:
        """What h subtracts from the least sampled distance."""
        return self.radius + self.gap + self.margin

    def points(self, xis) -> np.ndarray:
        """(N, heights, 3): the axis samples of a robot at each planar point."""
        base = self.frame.to_world(xis)
        return base[:, None, :] + self.heights[None, :, None] * self.frame.up

    def __call__(self, field, xi) -> tuple[float, np.ndarray]:
        s, g = field.query(self.points(np.asarray(xi, float)[None])[0].astype(np.float32))
        k = int(np.argmin(s))
        return float(s[k]) - self.offset, self.frame.vector_to_plane(g[k])[0]

    def values(self, field, xis) -> np.ndarray:
        """h at many planar points at once (no gradient)."""
        pts = self.points(xis)
        return distances(field, pts.reshape(-1, 3)).reshape(pts.shape[:2]).min(axis=1) - self.offset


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
        n = float(np.linalg.norm(planar))
        cos_el = n / max(float(np.linalg.norm(g)), 1e-9)
        unit = planar / n if n > 1e-12 else np.zeros(2)  # a zero gradient: the filter passes the command
        return float(s[0]) * cos_el - self.margin, unit

    def values(self, field, xis) -> np.ndarray:
        """h at many planar points at once."""
        p = self.frame.to_world(xis) + self.height * self.frame.up
        s, g = field.query(p.astype(np.float32))
        g = np.asarray(g, float)
        cos_el = np.linalg.norm(self.frame.vector_to_plane(g), axis=1) / np.maximum(np.linalg.norm(g, axis=1), 1e-9)
        return np.asarray(s, float) * cos_el - self.margin


def distances(field, points) -> np.ndarray:
    """The field's distances at points, without the gradient where the field can skip it."""
    p = np.asarray(points, np.float32).reshape(-1, 3)
    sdf = getattr(field, "sdf", None)  # a value-only pass (NeuralField.sdf); an online map's `sdf` is its trainer
    return np.asarray(sdf(p) if callable(sdf) else field.query(p)[0], float)


@dataclass
class RobotShape:
    """Where a barrier looks, in heights above the robot's plane: a simulation's plane is the
    floor; cbf-check's runs through the recorded camera, with the floor below it."""

    radius: float  # of the robot's cylinder
    height: float  # of its top above the floor
    floor: float  # the floor's height above the plane
    camera: float  # the camera's height above the plane: where `point` and `rnbf-code` read the field


def make_barrier(name: str, frame: PlanarFrame, shape: RobotShape, margin: float, memory=None):
    """The barrier named by --barrier; `margin` is kept beyond the robot's radius. `seen` reads
    `memory` (control/seen.SeenSpace, fed by the caller with the frames) and the field at the camera."""
    if name == "seen":
        from rnbf_cli.control.seen import SeenBarrier

        body = BodyBarrier.cylinder(frame, shape.radius, shape.height, margin, bottom=shape.floor)
        return SeenBarrier(memory, PointBarrier(frame, shape.camera, shape.radius + margin), body)
    check_barrier_name(name)
    if name == "body":
        return BodyBarrier.cylinder(frame, shape.radius, shape.height, margin, bottom=shape.floor)
    if name == "point":
        return PointBarrier(frame, shape.camera, shape.radius + margin)
    return ElevationBarrier(frame, shape.camera)


def resolve_barrier(name: str, true_distance: bool) -> str:
    """The barrier `auto` stands for: `body` on a field that is a true distance everywhere (the
    scene's own SDF: sound by construction), `seen` on a map built from a forward camera's frames,
    which below the camera is a guess (a network's, or a TSDF's unobserved voxels)."""
    if name != "auto":
        return name
    return "body" if true_distance else "seen"


def check_barrier_name(name: str) -> None:
    """One line naming the known barriers when `name` is none of them (exit 2)."""
    if name not in BARRIERS:
        from rnbf_cli.errors import ConfigError

        raise ConfigError(f"--barrier '{name}': unknown (known: {', '.join(BARRIERS)})")
