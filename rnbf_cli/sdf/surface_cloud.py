"""Kept surface points for the `pc` bound of every step: the keyframes' (`SurfaceCloud`) or
every frame's, averaged per voxel (`FrameCloud`).

The batch's own surface points are the depth readings of the step's window frames. A sample
near a surface that none of them sees gets a loose bound (the distance to whatever the window
does see), and the free-space loss lets the field grow up to it: the field overestimates there,
which is the unsafe side for a barrier. With a kept cloud, the bound of each sample becomes the
nearer of the batch's points and the cloud's (plus `sampling.bound_margin`). Both are distances
to observed surface points, so the bound stays an upper bound on the distance.

A keyframe's points are drawn with a generator seeded by the run's seed and the frame's index,
so a resumed run rebuilds the same cloud from its keyframes without storing it.
"""
from __future__ import annotations

import numpy as np
import torch

from rnbf_cli.geometry.nearest import NearestPoints
from rnbf_cli.sdf.frames import PixelRays, TrainFrame
from rnbf_cli.sdf.sampling import pixel_points, sample_pixels


class SurfaceCloud:
    def __init__(self, per_frame: int, seed: int, rays: PixelRays, margin: float = 0.0):
        self.per_frame, self.seed, self.rays = per_frame, seed, rays
        self.margin = margin  # metres added to each distance to the cloud (see sampling.bound_margin)
        self.points: dict[int, torch.Tensor] = {}  # dataset frame index -> (per_frame, 3) world points
        self._index: tuple[tuple[int, ...], NearestPoints, torch.Tensor] | None = None

    def sync(self, frames: list[TrainFrame]) -> None:
        """Hold the points of exactly these keyframes (new ones drawn, evicted ones dropped)."""
        keep = {f.index for f in frames}
        self.points = {i: p for i, p in self.points.items() if i in keep}
        for f in frames:
            if f.index not in self.points:
                gen = torch.Generator(device=f.depth.device)
                gen.manual_seed(self.seed * 1_000_003 + f.index)
                self.points[f.index] = pixel_points(f, self.rays, sample_pixels(f, self.per_frame, gen))

    def nearest(self, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(distance (N,), nearest cloud point (N, 3)) for world points (N, 3), on pts' device."""
        key = tuple(sorted(self.points))
        if self._index is None or self._index[0] != key:
            cloud = torch.cat([self.points[i] for i in key])
            self._index = (key, NearestPoints(cloud.cpu().numpy()), cloud)
        return _nearest(self._index[1], self._index[2], pts)


def _nearest(nns: NearestPoints, cloud: torch.Tensor, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(distance (N,), nearest cloud point (N, 3)) of world points (N, 3), on pts' device."""
    dist, idx = nns.query(pts.detach().cpu().numpy())
    idx_t = torch.from_numpy(idx).to(cloud.device)
    return torch.from_numpy(dist.astype(np.float32)).to(pts.device), cloud[idx_t].to(pts.device)


class FrameCloud:
    """The depth points of every frame seen, one averaged point per voxel, for the `pc` bound.

    Keyframes are few when the model already renders new frames well (two on office0's 300
    frames), so surfaces seen only between keyframes bound no later step. This cloud keeps a
    draw of every frame's points instead. Memory is bounded by the observed surface's area over
    the voxel's face, not by the run's length, and averaging a voxel's readings takes the depth
    noise out of the nearest distance (the nearest of many noisy points lies too close).

    Each voxel also sums its readings' viewing directions, ranges and normals, so it can stand in
    for a ray (`replay_rays`): the camera saw free space along that direction up to the point.
    It is the run's own state (stored in the checkpoint), so a resumed run continues from it.
    """

    def __init__(self, per_frame: int, seed: int, rays: PixelRays, voxel: float, margin: float = 0.0):
        self.per_frame, self.seed, self.rays, self.voxel, self.margin = per_frame, seed, rays, voxel, margin
        self.keys = torch.empty(0, dtype=torch.long)  # voxel key per point, sorted
        self.sums = torch.empty(0, 3, dtype=torch.float64)
        self.counts = torch.empty(0, dtype=torch.long)
        self.views = torch.empty(0, 7, dtype=torch.float64)  # per voxel: sums of unit view dir, range, normal
        self._index: tuple[NearestPoints, torch.Tensor] | None = None

    @property
    def points(self) -> int:
        return int(self.keys.numel())

    @property
    def nbytes(self) -> int:
        return sum(t.numel() * t.element_size() for t in (self.keys, self.sums, self.counts, self.views))

    def add(self, frame: TrainFrame) -> None:
        """Draw the frame's points (seeded by the run's seed and the frame's index) into their voxels."""
        gen = torch.Generator(device=frame.depth.device)
        gen.manual_seed(self.seed * 1_000_003 + frame.index)
        pix = sample_pixels(frame, self.per_frame, gen)
        pts = pixel_points(frame, self.rays, pix).detach().cpu().double()
        ray = pts - frame.pose[:3, 3].detach().cpu().double()
        rng = ray.norm(dim=1, keepdim=True)
        views = torch.cat([ray / rng, rng, frame.normals.reshape(-1, 3)[pix].detach().cpu().double()], dim=1)
        cell = torch.floor(pts / self.voxel).long() + 2**20  # non-negative within +-10 km at 1 cm
        keys = (cell[:, 0] << 42) | (cell[:, 1] << 21) | cell[:, 2]
        allk = torch.cat([self.keys, keys])
        uniq, inv = torch.unique(allk, sorted=True, return_inverse=True)
        self.sums = torch.zeros(len(uniq), 3, dtype=torch.float64).index_add_(0, inv, torch.cat([self.sums, pts]))
        self.counts = torch.zeros(len(uniq), dtype=torch.long).index_add_(
            0, inv, torch.cat([self.counts, torch.ones(len(keys), dtype=torch.long)]))
        self.views = torch.zeros(len(uniq), 7, dtype=torch.float64).index_add_(0, inv, torch.cat([self.views, views]))
        self.keys, self._index = uniq, None

    def replay_rays(self, n: int, gen: torch.Generator, device) -> tuple[torch.Tensor, ...] | None:
        """n voxels drawn uniformly (the observed surface, evenly, whenever it was seen), each as a
        ray: (origins (n, 3), unit directions, ranges (n,), normals (n, 3); 0 where unknown).
        A voxel's ray ends at its mean point and comes from its mean viewing direction and range.
        None while the cloud is empty."""
        if not self.points:
            return None
        pick = torch.randint(0, self.points, (n,), generator=gen, device=gen.device).cpu()
        cnt = self.counts[pick, None].double()
        pts, v = self.sums[pick] / cnt, self.views[pick] / cnt
        dirs = v[:, :3] / v[:, :3].norm(dim=1, keepdim=True).clamp_min(1e-9)
        rng = v[:, 3]
        nrm = v[:, 4:]
        nn = nrm.norm(dim=1, keepdim=True)
        nrm = torch.where(nn > 0.5, nrm / nn.clamp_min(1e-9), 0.0)  # readings that disagree: no normal
        out = (pts - dirs * rng[:, None], dirs, rng, nrm)
        return tuple(t.float().to(device) for t in out)

    def nearest(self, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(distance (N,), nearest cloud point (N, 3)) for world points (N, 3), on pts' device."""
        if self._index is None:
            cloud = (self.sums / self.counts[:, None]).float()
            self._index = (NearestPoints(cloud.numpy()), cloud)
        return _nearest(*self._index, pts)

    def state(self) -> dict:
        return {"keys": self.keys, "sums": self.sums, "counts": self.counts, "views": self.views}

    def load_state(self, state: dict) -> None:
        self.keys, self.sums, self.counts, self._index = state["keys"], state["sums"], state["counts"], None
        self.views = state["views"]
