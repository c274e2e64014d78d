"""Batch-distance bounds: cheap upper bounds on |SDF| from the batch itself (iSDF), with target
gradient directions for the gradient loss.

ray     (depth - z) * |dir|: distance to the ray's own surface point along the ray
normal  ray bound times |cos| of the angle between the ray and the surface normal
pc      distance to the nearest surface point of the whole batch; negative behind the surface
"""

from __future__ import annotations

import torch

from rnbf_cli.sdf.sampling import RayBatch


def nearest_surface(pts: torch.Tensor, surf: torch.Tensor, chunk: int = 2048) -> torch.Tensor:
    """Index of each point's nearest surface point: a k-d tree on a CPU, brute force on a GPU.

    On a CPU the brute force below is memory-bound (one min over a 27,000 x 1,000-3,000 matrix):
    80-300 ms against 12-16 ms for open3d's k-d tree, built anew each step, on one thread of a
    2-core AMD EPYC (BENCHMARKS.md, "The fast preset"). Both are exact; they may differ only
    where two surface points are equally near."""
    if pts.device.type == "cpu":
        from rnbf_cli.geometry.nearest import NearestPoints
        _, idx = NearestPoints(surf.detach().numpy()).query(pts.detach().numpy())
        return torch.from_numpy(idx)
    return nearest_surface_brute(pts, surf, chunk)


def nearest_surface_brute(pts: torch.Tensor, surf: torch.Tensor, chunk: int = 2048) -> torch.Tensor:
    """Index of each point's nearest surface point, brute force (one matmul per chunk: fast on a GPU).

    |p - s|^2 - |p|^2 = -2 p.s + |s|^2, as one plain matmul per chunk of points of [p, 1] with
    [-2 s, |s|^2] (|p|^2 does not change the argmin). The chunk keeps the (chunk x surface)
    matrix in cache: 2048 x 1000 floats is 8 MB, against 33 MB for 8192 rows, which ran at half
    the speed. The caller measures the distance to the chosen point directly, which is exact,
    where the expansion loses ~1 mm to cancellation."""
    s_aug = torch.cat([surf * -2.0, (surf * surf).sum(1, keepdim=True)], dim=1)  # (M, 4)
    p_aug = torch.cat([pts, torch.ones_like(pts[:, :1])], dim=1)
    near = torch.empty(pts.shape[0], dtype=torch.long, device=pts.device)
    for i in range(0, pts.shape[0], chunk):
        near[i:i + chunk] = (p_aug[i:i + chunk] @ s_aug.T).min(dim=1).indices
    return near


def compute_bounds(batch: RayBatch, method: str, cloud=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(bounds (R, S), target direction (R, S, 3), target valid (R, S)). With `pc`, a
    kept cloud (sdf/surface_cloud.py: the keyframes' or every frame's points, each distance plus
    the cloud's margins: `bound`) can only tighten each bound."""
    behind = batch.z > batch.depth[:, None]
    dnorm = batch.dirs.norm(dim=-1, keepdim=True)
    unit = batch.dirs / dnorm
    if method == "pc":
        surf = batch.points[:, 0]  # (R, 3)
        if batch.extra_surface is not None:
            surf = torch.cat([surf, batch.extra_surface])
        pts = batch.points.reshape(-1, 3)
        direction = pts - surf[nearest_surface(pts, surf)]
        bounds = direction.norm(dim=-1)
        if cloud is not None and cloud.points:
            dist, near = cloud.bound(pts)
            closer = dist < bounds
            direction = torch.where(closer[:, None], pts - near, direction)
            bounds = torch.where(closer, dist, bounds)
        direction = direction.reshape(batch.points.shape)
        bounds = bounds.reshape(batch.points.shape[:2])
    else:
        ray = (batch.depth[:, None] - batch.z) * dnorm
        direction = -unit[:, None, :].expand_as(batch.points).clone()
        if method == "normal":
            cos = (unit * batch.normals).sum(-1).abs()
            has = batch.normals.abs().sum(-1) > 0
            ray = torch.where(has[:, None], ray * cos[:, None], ray)
            direction = torch.where(has[:, None, None], batch.normals[:, None, :].expand_as(direction),
                                    direction)
        bounds = ray.abs()
    bounds = torch.where(behind, -bounds, bounds)
    direction = torch.where(behind[..., None], -direction, direction)
    # the surface sample's target is the depth-image normal where it is known
    has_n = batch.normals.abs().sum(-1) > 0
    direction[:, 0] = torch.where(has_n[:, None], batch.normals, direction[:, 0])
    valid = direction.norm(dim=-1) > 1e-6
    valid[:, 0] = has_n
    return bounds, direction, valid
