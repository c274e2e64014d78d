"""Axis-aligned grids, observed bounds and chunked field sampling: shared by mesh export, slice
export and evaluation, so memory stays flat at any resolution."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rnbf_cli.errors import ConfigError

DEFAULT_MEMORY_BUDGET = 2 * 1024**3  # bytes for the sampled grid (float32 values)


def grid_shape(lo, hi, voxel: float) -> tuple[int, ...]:
    """Cells along each axis of a cell-centred grid from lo to hi (both included) at `voxel`."""
    return tuple(int(np.floor((h - l) / voxel + 1e-9)) + 1 for l, h in zip(lo, hi))


@dataclass(frozen=True)
class Grid:
    """Cell-centred samples: world = lo + index * voxel, index in [0, shape)."""

    lo: np.ndarray
    voxel: float
    shape: tuple[int, ...]

    @classmethod
    def from_bounds(cls, lo, hi, voxel: float | None = None, n: int | None = None, budget: int = DEFAULT_MEMORY_BUDGET) -> "Grid":
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        if np.any(hi <= lo):
            raise ConfigError(f"empty bounds: min {lo.round(3).tolist()} is not below max {hi.round(3).tolist()}")
        if voxel is None:
            voxel = float((hi - lo).max() / max((n or 128) - 1, 1))
        if voxel <= 0:
            raise ConfigError(f"resolution must be > 0 (got {voxel})")
        shape = grid_shape(lo, hi, voxel)
        need = int(np.prod(shape, dtype=np.float64)) * 4 * 4  # values plus gradients
        if need > budget:
            raise ConfigError(
                f"a {voxel:g} m grid over these bounds is {'x'.join(map(str, shape))} "
                f"= {need / 2**30:.1f} GiB, over the {budget / 2**30:.1f} GiB budget; "
                f"use a coarser --resolution or smaller --bounds"
            )
        return cls(lo, float(voxel), shape)

    @property
    def hi(self) -> np.ndarray:
        return self.lo + (np.asarray(self.shape) - 1) * self.voxel

    def index_to_world(self, idx) -> np.ndarray:
        return self.lo + np.asarray(idx, np.float64) * self.voxel

    def points(self, start: int, stop: int) -> np.ndarray:
        """World points of flat indices [start, stop) in C order."""
        idx = np.stack(np.unravel_index(np.arange(start, stop), self.shape), -1)
        return self.index_to_world(idx).astype(np.float32)

    def to_dict(self) -> dict:
        return {
            "lo": self.lo.tolist(),
            "voxel": self.voxel,
            "shape": list(self.shape),
            "index_to_world": "world = lo + index * voxel (index order as shape)",
        }


def sample_field(
    field, grid: Grid, chunk: int = 131072, with_grad: bool = False, on_chunk: Callable[[int, int], None] | None = None
):
    """Query a field over a grid chunk by chunk; returns sdf (shape) [and grad (shape + (3,))].

    Fields that offer a values-only `sdf(points)` are asked for that when no gradient is needed.
    """
    n = int(np.prod(grid.shape))
    sdf = np.empty(n, np.float32)
    grad = np.empty((n, 3), np.float32) if with_grad else None
    for i in range(0, n, chunk):
        j = min(n, i + chunk)
        pts = grid.points(i, j)
        if with_grad or not hasattr(field, "sdf"):
            s, g = field.query(pts)
            if with_grad:
                grad[i:j] = g
        else:
            s = field.sdf(pts)
        sdf[i:j] = s
        if on_chunk:
            on_chunk(j, n)
    sdf = sdf.reshape(grid.shape)
    return (sdf, grad.reshape(grid.shape + (3,))) if with_grad else sdf


def observed_bounds(points: np.ndarray, margin: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """Robust extent (0.5-99.5 percentiles) of observed points plus a margin."""
    lo = np.percentile(points, 0.5, axis=0) - margin
    hi = np.percentile(points, 99.5, axis=0) + margin
    return lo, hi
