"""Pluggable floor segmenters (`--floor color|geometric|none`).

Each returns a boolean mask of floor pixels for a frame. The trainer removes those pixels from
supervision (their depth is set to "no reading"); it never turns them into free space.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rnbf_cli.config import FloorConfig
from rnbf_cli.errors import ConfigError
from rnbf_cli.geometry.camera import cached_directions
from rnbf_cli.geometry.up import guess_up
from rnbf_cli.opencv import cv2


@dataclass
class FloorPlane:
    normal: np.ndarray  # unit, pointing up
    offset: float  # plane: normal . p + offset = 0

    def height(self, pts: np.ndarray) -> np.ndarray:
        return pts @ self.normal + self.offset

    def to_dict(self) -> dict:
        return {"normal": self.normal.tolist(), "offset": float(self.offset)}

    @classmethod
    def from_dict(cls, d: dict) -> "FloorPlane":
        return cls(np.asarray(d["normal"], float), float(d["offset"]))


class NoFloor:
    name = "none"
    plane: FloorPlane | None = None
    needs_color = False  # whether `mask` reads the colour image
    needs_normals = False  # whether `mask` reads the depth image's normals

    def mask(self, rgb, depth, pose, intr, normals) -> np.ndarray:
        return np.zeros(depth.shape, bool)

    def state(self) -> dict:
        return {"method": self.name}

    def load_state(self, d: dict) -> None:
        pass


def ransac_plane(pts: np.ndarray, dist: float, iters: int, seed: int, chunk: int = 64) -> np.ndarray:
    """Indices of the inliers of the best-supported plane among `iters` 3-point hypotheses.

    Seeded and single-threaded, so the same points give the same plane on every machine and
    under any load. (open3d's segment_plane draws its samples from threads that share one random
    engine: under load, seed 1 of the Replica office0 sweep fitted a floor 0.3 deg and 3 mm
    apart from its unloaded run, and the whole run differed.)"""
    rng = np.random.default_rng(seed)
    tri = pts[rng.integers(0, len(pts), size=(iters, 3))]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12  # collinear samples propose no plane
    n = n[ok] / norm[ok, None]
    d = -np.einsum("ij,ij->i", n, tri[ok, 0])
    counts = (
        np.concatenate([(np.abs(pts @ n[i : i + chunk].T + d[i : i + chunk]) < dist).sum(0) for i in range(0, len(n), chunk)])
        if len(n)
        else np.zeros(0, int)
    )
    if not len(counts):
        return np.zeros(0, int)
    best = int(np.argmax(counts))  # the first of equals: deterministic
    return np.nonzero(np.abs(pts @ n[best] + d[best]) < dist)[0]


class GeometricFloor(NoFloor):
    """RANSAC floor plane in world coordinates, fitted once (`ransac_plane`).

    The fit uses up-facing points (by depth-image normal) well below the camera, takes the lowest
    dense height band (so a table top is never mistaken for the floor), and runs RANSAC there.
    Pixels within `tolerance` of the plane whose normals point up are floor.
    """

    name = "geometric"
    needs_normals = True

    def __init__(self, cfg: FloorConfig, up: np.ndarray | None, seed: int = 0):
        self.cfg = cfg
        self.up = up
        self.seed = seed
        self.plane: FloorPlane | None = None

    def fit(self, depth, pose, intr, normals) -> FloorPlane | None:
        cfg = self.cfg
        up = self.up if self.up is not None else guess_up(pose[None])
        valid = (depth > 0) & ((normals @ up) > cfg.normal_cos)
        if valid.sum() < 200:
            return None
        pts = (cached_directions(intr)[valid] * depth[valid, None]) @ pose[:3, :3].T + pose[:3, 3]
        h = pts @ up - pose[:3, 3] @ up
        pts, h = pts[h < -0.3], h[h < -0.3]  # at least 30 cm below the camera
        if len(pts) < 200:
            return None
        bins = np.floor(h / 0.02).astype(int)
        counts = np.bincount(bins - bins.min())
        lowest = int(np.nonzero(counts >= 0.1 * counts.max())[0][0]) + bins.min()
        band = np.abs(h - (lowest + 0.5) * 0.02) < 0.06
        if band.sum() < 100:
            return None
        inliers = ransac_plane(pts[band], cfg.ransac_dist, cfg.ransac_iters, self.seed)
        # least-squares refit on the RANSAC inliers: the 3-point hypothesis alone tilts the plane
        inl = pts[band][inliers]
        centre = inl.mean(0)
        n = np.linalg.svd(inl - centre, full_matrices=False)[2][2]
        d = -float(n @ centre)
        if n @ up < 0:
            n, d = -n, -d
        if np.degrees(np.arccos(np.clip(n @ up, -1, 1))) > cfg.max_tilt_deg or len(inliers) < 100:
            return None
        return FloorPlane(n, float(d))

    def mask(self, rgb, depth, pose, intr, normals) -> np.ndarray:
        if self.plane is None:
            self.plane = self.fit(depth, pose, intr, normals)
            if self.plane is None:
                return np.zeros(depth.shape, bool)
        # the height of R (depth dir) + t is depth (dir . R^T n) + (n . t + offset): one dot
        # product per pixel in the camera frame, no world point cloud (1200 x 680: 48 -> 24 ms)
        n = self.plane.normal
        dist = np.abs(depth * (cached_directions(intr) @ (pose[:3, :3].T @ n)) + (n @ pose[:3, 3] + self.plane.offset))
        facing = (normals @ n) > self.cfg.normal_cos
        # where normals are unknown (edges, holes), a point on the plane still counts
        unknown = ~normals.any(axis=-1)
        tol = self.cfg.tolerance
        if self.cfg.range_tolerance > 0:  # noise grows with depth: so do the band and its trust
            tol = tol + self.cfg.range_tolerance * depth**2
            unknown = unknown | (dist < tol / 2)
        return (depth > 0) & (dist < tol) & (facing | (unknown & (dist < tol / 2)))

    def state(self) -> dict:
        return {
            "method": self.name,
            "plane": self.plane.to_dict() if self.plane else None,
            "up": None if self.up is None else self.up.tolist(),
        }

    def load_state(self, d: dict) -> None:
        self.plane = FloorPlane.from_dict(d["plane"]) if d.get("plane") else None


class ColorFloor(NoFloor):
    """The paper's fast colour segmenter: an HSV range on the RGB image.

    With `learn_color_frames > 0` the range is learnt from the pixels the geometric segmenter calls
    floor in the first frames (1st-99th percentiles), then applied on colour alone.
    """

    name = "color"
    needs_color = True
    needs_normals = True  # its geometric teacher's, while it learns the colour range

    def __init__(self, cfg: FloorConfig, geometric: GeometricFloor | None):
        self.cfg = cfg
        self.low = np.array(cfg.hsv_low, np.uint8)
        self.high = np.array(cfg.hsv_high, np.uint8)
        self.teacher = geometric
        self.samples: list[np.ndarray] = []
        self.learning = cfg.learn_color_frames > 0

    def mask(self, rgb, depth, pose, intr, normals) -> np.ndarray:
        if rgb is None:
            raise ConfigError("floor.method 'color' needs colour images; this dataset has none")
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        if self.learning:
            teach = self.teacher.mask(rgb, depth, pose, intr, normals)
            if teach.sum() > 50:
                self.samples.append(hsv[teach])
            if len(self.samples) >= self.cfg.learn_color_frames:
                allpx = np.concatenate(self.samples).astype(float)
                self.low = np.clip(np.percentile(allpx, 1, axis=0) - (2, 10, 10), 0, 255).astype(np.uint8)
                self.high = np.clip(np.percentile(allpx, 99, axis=0) + (2, 10, 10), 0, 255).astype(np.uint8)
                self.learning = False
                self.samples = []
            else:
                return teach
        return cv2.inRange(hsv, self.low, self.high) > 0

    @property
    def plane(self):
        return self.teacher.plane if self.teacher else None

    def state(self) -> dict:
        return {
            "method": self.name,
            "hsv_low": self.low.tolist(),
            "hsv_high": self.high.tolist(),
            "learning": self.learning,
            "teacher": self.teacher.state() if self.teacher else None,
        }

    def load_state(self, d: dict) -> None:
        self.low, self.high = np.array(d["hsv_low"], np.uint8), np.array(d["hsv_high"], np.uint8)
        self.learning = d.get("learning", False)
        if self.teacher and d.get("teacher"):
            self.teacher.load_state(d["teacher"])


def make_floor(cfg: FloorConfig, seed: int = 0, up: np.ndarray | None = None):
    """The configured segmenter, for a world whose up axis is `up` (resolved once per run, see
    geometry/up.py); the geometric teacher of a colour segmenter gets it too. Without one, the
    geometric fit guesses up from the frame it fits on."""
    if cfg.method == "none":
        return NoFloor()
    geo = GeometricFloor(cfg, None if up is None else np.asarray(up, float), seed)
    if cfg.method == "geometric":
        return geo
    return ColorFloor(cfg, geo if cfg.learn_color_frames > 0 else None)
