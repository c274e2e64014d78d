"""The keyframes' surface points, for the `pc` bound of every step.

The batch's own surface points are the depth readings of the step's five window frames. A
sample near a surface that none of them sees gets a loose bound (the distance to whatever the
window does see), and the free-space loss lets the field grow up to it: the field overestimates
there, which is the unsafe side for a barrier. Every keyframe keeps a fixed draw of its depth
points; the bound of each sample becomes the nearer of the batch's and these. Both are
distances to observed surface points, so the bound stays an upper bound on the distance.

The points of a keyframe are drawn with a generator seeded by the run's seed and the frame's
index, so a resumed run rebuilds the same cloud from its keyframes without storing it.
"""

from __future__ import annotations

import numpy as np
import torch

from rnbf_cli.geometry.nearest import NearestPoints
from rnbf_cli.sdf.frames import PixelRays, TrainFrame
from rnbf_cli.sdf.sampling import pixel_points, sample_pixels


class SurfaceCloud:
    def __init__(self, per_frame: int, seed: int, rays: PixelRays):
        self.per_frame, self.seed, self.rays = per_frame, seed, rays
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
        _, nns, cloud = self._index
        dist, idx = nns.query(pts.detach().cpu().numpy())
        idx_t = torch.from_numpy(idx).to(cloud.device)
        return torch.from_numpy(dist.astype(np.float32)).to(pts.device), cloud[idx_t].to(pts.device)
