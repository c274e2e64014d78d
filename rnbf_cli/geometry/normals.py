"""Surface normals from a depth image, for the gradient targets and the geometric floor test."""

from __future__ import annotations

import numpy as np

from rnbf_cli.geometry.camera import Intrinsics, pixel_directions


def _one_sided(pts: np.ndarray, depth: np.ndarray, axis: int, s: int):
    """Per pixel, the forward or backward difference `s` pixels away, whichever jumps less.

    Choosing the smoother side keeps normals right up to occlusion edges, where a central
    difference would straddle two surfaces.
    """
    H, W = depth.shape
    big = np.float32(np.inf)

    def shift(a, k, fill):
        out = np.full_like(a, fill)
        if axis == 1:
            if k > 0:
                out[:, :-k] = a[:, k:]
            else:
                out[:, -k:] = a[:, :k]
        else:
            if k > 0:
                out[:-k] = a[k:]
            else:
                out[-k:] = a[:k]
        return out

    fwd_d, bwd_d = shift(depth, s, 0), shift(depth, -s, 0)
    jf = np.where(fwd_d > 0, np.abs(fwd_d - depth), big)
    jb = np.where(bwd_d > 0, np.abs(depth - bwd_d), big)
    use_f = jf <= jb
    diff = np.where(use_f[..., None], shift(pts, s, 0) - pts, pts - shift(pts, -s, 0))
    jump = np.minimum(jf, jb)
    return diff, jump


def depth_normals(depth: np.ndarray, intr: Intrinsics, pose: np.ndarray | None = None,
                  step: int = 2) -> np.ndarray:
    """(H, W, 3) unit normals facing the camera (world frame when `pose` is given); 0 where invalid.

    A pixel is invalid without depth, or when even the smoother neighbour jumps by more than
    5 % of the depth per pixel (no surface to speak of there).
    """
    depth = np.asarray(depth, np.float32)
    pts = (pixel_directions(intr) * depth[..., None]).astype(np.float32)
    dx, jx = _one_sided(pts, depth, 1, step)
    dy, jy = _one_sided(pts, depth, 0, step)
    c = np.cross(dx, dy)
    norm = np.linalg.norm(c, axis=-1, keepdims=True)
    ok = (depth > 0) & (np.maximum(jx, jy) < 0.05 * step * depth) & (norm[..., 0] > 0)
    c = np.where(ok[..., None], c / np.maximum(norm, 1e-12), 0.0)
    flip = (c * pts).sum(-1) > 0  # face the camera: against the viewing ray
    c[flip] *= -1
    if pose is not None:
        c = c @ pose[:3, :3].T.astype(np.float32)
    return c.astype(np.float32)
