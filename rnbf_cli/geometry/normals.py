"""Surface normals from a depth image, for the gradient targets and the geometric floor test."""

from __future__ import annotations

import functools

import numpy as np
import torch

from rnbf_cli.geometry.camera import Intrinsics, pixel_directions


def _shift(a: torch.Tensor, axis: int, k: int, fill: float) -> torch.Tensor:
    """a moved k pixels along `axis` (0: rows, 1: columns), the uncovered edge set to `fill`."""
    out = torch.full_like(a, fill)
    n = a.shape[axis]
    if k > 0:
        out.narrow(axis, 0, n - k).copy_(a.narrow(axis, k, n - k))
    else:
        out.narrow(axis, -k, n + k).copy_(a.narrow(axis, 0, n + k))
    return out


def _one_sided(pts: torch.Tensor, depth: torch.Tensor, axis: int, s: int):
    """Per pixel, the forward or backward difference `s` pixels away, whichever jumps less.

    Choosing the smoother side keeps normals right up to occlusion edges, where a central
    difference would straddle two surfaces.
    """
    big = float("inf")
    fwd_d, bwd_d = _shift(depth, axis, s, 0.0), _shift(depth, axis, -s, 0.0)
    jf = torch.where(fwd_d > 0, (fwd_d - depth).abs(), big)
    jb = torch.where(bwd_d > 0, (depth - bwd_d).abs(), big)
    use_f = jf <= jb
    diff = torch.where(use_f[..., None], _shift(pts, axis, s, 0.0) - pts, pts - _shift(pts, axis, -s, 0.0))
    return diff, torch.minimum(jf, jb)


@functools.lru_cache(maxsize=8)
def _directions(intr: Intrinsics) -> torch.Tensor:
    return torch.from_numpy(pixel_directions(intr))  # float64, as the points are formed in


def depth_normals(depth: np.ndarray, intr: Intrinsics, pose: np.ndarray | None = None,
                  step: int = 2) -> np.ndarray:
    """(H, W, 3) unit normals facing the camera (world frame when `pose` is given); 0 where invalid.

    A pixel is invalid without depth, or when even the smoother neighbour jumps by more than
    5 % of the depth per pixel (no surface to speak of there). Computed with torch on the CPU:
    its elementwise kernels use every core, numpy's one.
    """
    d = torch.from_numpy(np.ascontiguousarray(depth, np.float32))
    pts = (_directions(intr) * d[..., None].double()).float()
    dx, jx = _one_sided(pts, d, 1, step)
    dy, jy = _one_sided(pts, d, 0, step)
    c = torch.linalg.cross(dx, dy, dim=-1)
    norm = torch.linalg.vector_norm(c, dim=-1, keepdim=True)
    ok = (d > 0) & (torch.maximum(jx, jy) < 0.05 * step * d) & (norm[..., 0] > 0)
    c = torch.where(ok[..., None], c / norm.clamp_min(1e-12), 0.0)
    flip = (c * pts).sum(-1) > 0  # face the camera: against the viewing ray
    c = torch.where(flip[..., None], -c, c)
    if pose is not None:
        c = c @ torch.from_numpy(np.ascontiguousarray(pose[:3, :3].T, np.float32))
    return c.numpy()
