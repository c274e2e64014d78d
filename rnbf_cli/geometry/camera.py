"""Pinhole intrinsics and the rays they define (optical frame: x right, y down, z forward)."""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass

import numpy as np

MAX_SIDE = 20_000  # pixels: larger images are a typo, not a camera


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera; pixel centres sit at integer coordinates (OpenCV convention)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def to_dict(self) -> dict:
        return asdict(self)

    def validate(self, where: str, error=None) -> "Intrinsics":
        """Refuse cameras no ray can come from (fx <= 0, NaN, absurd sizes); `error` is the
        exception type to raise (ConfigError for a flag, InputError for a file)."""
        import math

        from rnbf_cli.errors import ConfigError

        vals = (self.fx, self.fy, self.cx, self.cy)
        ok = all(math.isfinite(v) for v in vals) and self.fx > 0 and self.fy > 0
        ok = ok and 0 <= self.width <= MAX_SIDE and 0 <= self.height <= MAX_SIDE
        if not ok:
            raise (error or ConfigError)(
                f"{where}: invalid camera (fx, fy > 0, finite cx, cy, sides up to {MAX_SIDE} px): {self.to_dict()}"
            )
        # with the image's size known: a field of view from ~0.5 to ~180 degrees, the principal
        # point inside the image (a camera off these is a typo: fx in mm, cx of another image)
        for f, c, side, axis in ((self.fx, self.cx, self.width, "x"), (self.fy, self.cy, self.height, "y")):
            if side and not (side / 200 <= f <= 100 * side and -0.5 <= c <= side - 0.5):
                raise (error or ConfigError)(
                    f"{where}: implausible camera along {axis}: f{axis} {f:g}, c{axis} {c:g} "
                    f"for a {side} px side (expected {side / 200:g} <= f{axis} <= {100 * side:g}, "
                    f"c{axis} inside the image)"
                )
        return self

    @classmethod
    def from_dict(cls, d: dict) -> "Intrinsics":
        return cls(int(d["width"]), int(d["height"]), float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]))

    def scaled(self, factor: float) -> "Intrinsics":
        """Intrinsics of the image resized by `factor` (pixel-centre aware)."""
        w, h = int(round(self.width * factor)), int(round(self.height * factor))
        sx, sy = w / self.width, h / self.height
        return Intrinsics(w, h, self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5)


def pixel_directions(intr: Intrinsics) -> np.ndarray:
    """(H, W, 3) camera-frame ray directions with z = 1, so depth * dir is the 3D point."""
    u, v = np.meshgrid(np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64))
    return np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)


@functools.lru_cache(maxsize=8)
def cached_directions(intr: Intrinsics) -> np.ndarray:
    """pixel_directions, made once per camera (read-only): per-frame work reuses it."""
    d = pixel_directions(intr)
    d.setflags(write=False)
    return d


def backproject(depth: np.ndarray, intr: Intrinsics, pose: np.ndarray | None = None) -> np.ndarray:
    """Valid depth pixels to (N, 3) points, in the world frame when a c2w `pose` is given."""
    dirs = cached_directions(intr)
    valid = depth > 0
    pts = dirs[valid] * depth[valid, None]
    if pose is not None:
        pts = pts @ pose[:3, :3].T + pose[:3, 3]
    return pts


def project(points: np.ndarray, pose: np.ndarray, intr: Intrinsics, min_z: float = 0.0):
    """World points into a camera: pixel columns u, rows v (rounded), depth z, and in-image mask."""
    pc = (np.asarray(points, np.float64) - pose[:3, 3]) @ pose[:3, :3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(pc[:, 0] / z * intr.fx + intr.cx)
        v = np.round(pc[:, 1] / z * intr.fy + intr.cy)
    ok = (z > min_z) & (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
    u = np.where(ok, u, 0).astype(np.int64)
    v = np.where(ok, v, 0).astype(np.int64)
    return u, v, z, ok
