"""Batch-distance bounds: cheap upper bounds on |SDF| from the batch itself (iSDF), with target
gradient directions for the gradient loss.

ray     (depth - z) * |dir|: distance to the ray's own surface point along the ray
normal  ray bound times |cos| of the angle between the ray and the surface normal
pc      distance to the nearest surface point of the whole batch; negative behind the surface
"""

from __future__ import annotations

import torch

from rnbf_cli.sdf.sampling import RayBatch


def compute_bounds(batch: RayBatch, method: str, chunk: int = 8192) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(bounds (R, S), target direction (R, S, 3), target valid (R, S))."""
    behind = batch.z > batch.depth[:, None]
    dnorm = batch.dirs.norm(dim=-1, keepdim=True)
    unit = batch.dirs / dnorm
    if method == "pc":
        surf = batch.points[:, 0]  # (R, 3)
        pts = batch.points.reshape(-1, 3)
        dist = torch.empty(pts.shape[0], device=pts.device)
        near = torch.empty(pts.shape[0], dtype=torch.long, device=pts.device)
        for i in range(0, pts.shape[0], chunk):  # matmul-based cdist, in chunks to bound memory
            d = torch.cdist(pts[i:i + chunk], surf, compute_mode="use_mm_for_euclid_dist")
            dist[i:i + chunk], near[i:i + chunk] = d.min(dim=1)
        bounds = dist.reshape(batch.z.shape)
        direction = (pts - surf[near]).reshape(batch.points.shape)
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
