"""Batch-distance bounds: cheap upper bounds on |SDF| from the batch itself (iSDF), with target
gradient directions for the gradient loss.

ray     (depth - z) * |dir|: distance to the ray's own surface point along the ray
normal  ray bound times |cos| of the angle between the ray and the surface normal
pc      distance to the nearest surface point of the whole batch; negative behind the surface
"""

from __future__ import annotations

import torch

from rnbf_cli.sdf.nearest import nearest_surface
from rnbf_cli.sdf.sampling import RayBatch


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
            direction = torch.where(has[:, None, None], batch.normals[:, None, :].expand_as(direction), direction)
        bounds = ray.abs()
    bounds = torch.where(behind, -bounds, bounds)
    direction = torch.where(behind[..., None], -direction, direction)
    # the surface sample's target is the depth-image normal where it is known
    has_n = batch.normals.abs().sum(-1) > 0
    direction[:, 0] = torch.where(has_n[:, None], batch.normals, direction[:, 0])
    valid = direction.norm(dim=-1) > 1e-6
    valid[:, 0] = has_n
    return bounds, direction, valid
