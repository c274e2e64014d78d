"""Ray and point sampling (iSDF): per frame, random supervised pixels; per ray, stratified
samples from min_depth to depth + dist_behind_surf plus surface samples around the depth,
clamped to the same range.

Sample 0 of every ray is exactly at the measured depth: the `pc` bound uses those as the batch's
surface points.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from rnbf_cli.config import SamplingConfig
from rnbf_cli.sdf.frames import PixelRays, TrainFrame
from rnbf_cli.sdf.nearest import nearest_surface


@dataclass
class RayBatch:
    points: torch.Tensor  # (R, S, 3) world
    z: torch.Tensor  # (R, S) depth along the optical axis of each sample
    depth: torch.Tensor  # (R,) measured depth
    dirs: torch.Tensor  # (R, 3) world ray directions, camera z component = 1
    normals: torch.Tensor  # (R, 3) world normals at the surface point (0 if unknown)
    frame_ids: torch.Tensor  # (R,) position of the ray's frame in the window
    extra_surface: torch.Tensor | None = None  # (M, 3) more surface points for the pc bound only


def sample_pixels(frame: TrainFrame, n: int, gen: torch.Generator) -> torch.Tensor:
    """n flat pixel indices drawn uniformly (with replacement) from the frame's supervised pixels."""
    m = frame.valid_idx.numel()
    pick = torch.randint(0, m, (n,), generator=gen, device=gen.device).to(frame.valid_idx.device)
    return frame.valid_idx[pick]


def stratified(near: float, far: torch.Tensor, n: int, gen: torch.Generator) -> torch.Tensor:
    """(R, n) depths: one uniform draw in each of n equal bins from `near` to each ray's `far`."""
    u = torch.rand(far.numel(), n, generator=gen, device=gen.device).to(far.device)
    bins = (torch.arange(n, device=far.device)[None] + u) / max(n, 1)
    return near + (far - near)[:, None] * bins


def sample_rays(
    frames: list[TrainFrame],
    rays: PixelRays,
    cfg: SamplingConfig,
    gen: torch.Generator,
    replay: tuple[torch.Tensor, ...] | None = None,
) -> RayBatch:
    """Rays of the window's frames, then the `replay` rays (origins, directions, depths, normals;
    FrameCloud.replay_rays), which count as one more frame, numbered len(frames)."""
    dev = rays.dirs.device
    fid, dirs, origins, depth, normals = [], [], [], [], []
    for k, f in enumerate(frames):
        pix = sample_pixels(f, cfg.rays_per_frame, gen)
        R = f.pose[:3, :3]
        dirs.append(rays.dirs[pix] @ R.T)
        origins.append(f.pose[:3, 3].expand(pix.numel(), 3))
        depth.append(f.depth.reshape(-1)[pix])
        normals.append(f.normals.reshape(-1, 3)[pix])
        fid.append(torch.full((pix.numel(),), k, device=dev, dtype=torch.long))
    if replay is not None:
        for out, t in zip((origins, dirs, depth, normals), replay):
            out.append(t)
        fid.append(torch.full((replay[2].numel(),), len(frames), device=dev, dtype=torch.long))
    dirs, origins, depth = torch.cat(dirs), torch.cat(origins), torch.cat(depth)
    n_rays = depth.numel()
    strat = stratified(cfg.min_depth, depth + cfg.dist_behind_surf, cfg.n_strat, gen)
    surf = depth[:, None] + cfg.surf_std * torch.randn(n_rays, cfg.n_surf, generator=gen, device=gen.device).to(dev)
    surf[:, 0] = depth
    # iSDF's clamp: no sample deeper than depth + dist_behind_surf, where the stratified samples
    # end too. Deeper ones (up to ~3 std behind) would get negative targets inside thin obstacles.
    if cfg.clamp_surface:
        surf = torch.minimum(surf, (depth + cfg.dist_behind_surf)[:, None])
    surf = surf.clamp(min=cfg.min_depth)
    z = torch.cat([surf, strat], dim=1)
    points = origins[:, None, :] + z[..., None] * dirs[:, None, :]
    extra = surface_points(frames, rays, cfg.bound_points, gen) if cfg.bound_points > 0 else None
    return RayBatch(points, z, depth, dirs, torch.cat(normals), torch.cat(fid), extra)


def pixel_points(frame: TrainFrame, rays: PixelRays, pix: torch.Tensor) -> torch.Tensor:
    """(len(pix), 3) world points at the measured depth of the frame's flat pixels `pix`."""
    return frame.pose[:3, 3] + (rays.dirs[pix] * frame.depth.reshape(-1)[pix, None]) @ frame.pose[:3, :3].T


def surface_points(frames: list[TrainFrame], rays: PixelRays, n: int, gen: torch.Generator) -> torch.Tensor:
    """(len(frames) * n, 3) world points at the measured depth of n random supervised pixels per frame."""
    return torch.cat([pixel_points(f, rays, sample_pixels(f, n, gen)) for f in frames])


FLOOR_GUARD = 0.05  # metres short of the floor reading: a noisy reading may lie below the floor


def floor_free_space(
    frames: list[TrainFrame], rays: PixelRays, cfg: SamplingConfig, gen: torch.Generator, surface: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
    """Free-space samples along rays to segmented floor pixels: (points (P, 3), bounds (P,),
    target directions (P, 3)). The floor is no obstacle, so a point above it is as far from
    obstacles as the nearest non-floor surface point of the batch (`surface`) or farther: that
    distance bounds its SDF, as the `pc` bound does for the other samples. None without floor.
    The caller keeps these samples under the free-space loss only: near an obstacle's foot the
    batch's sparse surface points overestimate the distance, and the near-surface loss would pull
    the SDF up to that overestimate."""
    dev = rays.dirs.device
    pts = []
    for f in frames:
        if f.floor_idx is None or f.floor_idx.numel() == 0:
            continue
        pick = torch.randint(0, f.floor_idx.numel(), (cfg.floor_free_rays,), generator=gen, device=gen.device).to(dev)
        pix, depth = f.floor_idx[pick], f.floor_depth[pick]
        z = stratified(cfg.min_depth, (depth - FLOOR_GUARD).clamp(min=cfg.min_depth), max(cfg.n_strat, 1), gen)
        dirs = rays.dirs[pix] @ f.pose[:3, :3].T
        pts.append((f.pose[:3, 3] + z[..., None] * dirs[:, None, :]).reshape(-1, 3))
    if not pts or surface.numel() == 0:
        return None
    p = torch.cat(pts)
    direction = p - surface[nearest_surface(p, surface)]
    return p, direction.norm(dim=-1), direction
