"""Surface normals from a depth image, for the gradient targets and the geometric floor test."""

from __future__ import annotations

import functools

import numpy as np
import torch

from rnbf_cli.geometry.camera import Intrinsics, pixel_directions


def _one_sided(pts: torch.Tensor, depth: torch.Tensor, axis: int, s: int):
    """Per pixel, the forward or backward difference `s` pixels away, whichever jumps less.

    Choosing the smoother side keeps normals right up to occlusion edges, where a central
    difference would straddle two surfaces. The forward difference at pixel k is the backward
    one at k + s, so each is computed once and placed twice; a side without a neighbour (the
    image edge, no depth) jumps by inf.
    """
    n = depth.shape[axis]
    if n <= s:  # no neighbour on either side: every pixel jumps by inf
        return torch.zeros_like(pts), torch.full_like(depth, float("inf"))
    near, far = depth.narrow(axis, 0, n - s), depth.narrow(axis, s, n - s)
    jump = (far - near).abs_()
    jf = torch.full_like(depth, float("inf"))
    jb = torch.full_like(depth, float("inf"))
    jf.narrow(axis, 0, n - s).copy_(torch.where(far > 0, jump, float("inf")))
    jb.narrow(axis, s, n - s).copy_(torch.where(near > 0, jump, float("inf")))
    use_f = jf <= jb
    step = pts.narrow(axis, s, n - s) - pts.narrow(axis, 0, n - s)
    diff = torch.zeros_like(pts)
    diff.narrow(axis, s, n - s).copy_(step)  # backward differences
    fwd = diff.narrow(axis, 0, n - s)
    fwd.copy_(torch.where(use_f.narrow(axis, 0, n - s)[..., None], step, fwd))
    return diff, torch.minimum(jf, jb)


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a x b over the last axis, written out: 3x faster than torch.linalg.cross on images."""
    out = torch.empty_like(a)
    ax, ay, az = a.unbind(-1)
    bx, by, bz = b.unbind(-1)
    torch.mul(ay, bz, out=out[..., 0]).sub_(az * by)
    torch.mul(az, bx, out=out[..., 1]).sub_(ax * bz)
    torch.mul(ax, by, out=out[..., 2]).sub_(ay * bx)
    return out


@functools.lru_cache(maxsize=8)
def _directions(intr: Intrinsics) -> torch.Tensor:
    return torch.from_numpy(pixel_directions(intr))  # float64, as the points are formed in


def depth_normals(depth: np.ndarray, intr: Intrinsics, pose: np.ndarray | None = None, step: int = 2) -> np.ndarray:
    """(H, W, 3) unit normals facing the camera (world frame when `pose` is given); 0 where invalid.

    A pixel is invalid without depth, or when even the smoother neighbour jumps by more than
    5 % of the depth per pixel (no surface to speak of there). Computed with torch on the CPU:
    its elementwise kernels use every core, numpy's one.
    """
    d = torch.from_numpy(np.ascontiguousarray(depth, np.float32))
    pts = (_directions(intr) * d[..., None].double()).float()
    dx, jx = _one_sided(pts, d, 1, step)
    dy, jy = _one_sided(pts, d, 0, step)
    return _unit_facing(dx, dy, jx, jy, pts, d, step, pose).numpy()


def _unit_facing(dx, dy, jx, jy, pts, d, step: int, pose: np.ndarray | None) -> torch.Tensor:
    """The normals from each pixel's chosen differences (dx, dy) and their jumps (any leading
    shape, the last axis xyz): unit, facing the camera, in the world frame when `pose` is given,
    0 where invalid (see depth_normals)."""
    c = _cross(dx, dy)
    norm = torch.linalg.vector_norm(c, dim=-1, keepdim=True)
    ok = (d > 0) & (torch.maximum(jx, jy) < 0.05 * step * d) & (norm[..., 0] > 0)
    flip = (c * pts).sum(-1, keepdim=True) > 0  # face the camera: against the viewing ray
    c = torch.where(ok[..., None], c / torch.where(flip, -norm, norm), 0.0)
    if pose is not None:
        c = c @ torch.from_numpy(np.ascontiguousarray(pose[:3, :3].T, np.float32))
    return c


def normals_at(depth: np.ndarray, intr: Intrinsics, pose: np.ndarray | None, flat: torch.Tensor, step: int = 2) -> torch.Tensor:
    """`depth_normals` at the flat pixel indices `flat` only, (N, 3) float32: the same rule on
    each pixel's own neighbours. Why: a frame the clock skips adds a few hundred points to the
    frame cloud (OnlineSDF.observe_frame), and without a floor test to feed nothing else needs
    its normal map, which costs ~0.1-0.2 s for a 1200 x 680 frame on one core."""
    d = torch.from_numpy(np.ascontiguousarray(depth, np.float32))
    H, W = d.shape
    dirs = _directions(intr)
    v, u = flat // W, flat % W

    def at(vv, uu):  # (depth, camera-frame point) of pixels, formed as depth_normals forms them
        dd = d[vv, uu]
        return dd, (dirs[vv, uu] * dd[:, None].double()).float()

    d0, p0 = at(v, u)
    inf = torch.tensor(float("inf"))

    def side(k: torch.Tensor, n: int, other: torch.Tensor, axis: int):
        has_f, has_b = k + step < n, k - step >= 0
        kf, kb = (k + step).clamp(max=n - 1), (k - step).clamp(min=0)
        (df, pf), (db, pb) = (at(other, kf), at(other, kb)) if axis == 1 else (at(kf, other), at(kb, other))
        jf = torch.where(has_f & (df > 0), (df - d0).abs(), inf)
        jb = torch.where(has_b & (db > 0), (d0 - db).abs(), inf)
        use_f = has_f & (jf <= jb)
        diff = torch.where(use_f[:, None], pf - p0, torch.where(has_b[:, None], p0 - pb, 0.0))
        return diff, torch.minimum(jf, jb)

    dx, jx = side(u, W, v, 1)
    dy, jy = side(v, H, u, 0)
    return _unit_facing(dx, dy, jx, jy, p0, d0, step, pose)
