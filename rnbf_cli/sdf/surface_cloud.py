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

from rnbf_cli.geometry.nearest import ChangingPoints, NearestPoints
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

    def bound(self, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(the cloud's bound on |SDF| (N,): the nearest distance plus the margin, nearest point)."""
        dist, near = self.nearest(pts)
        return dist + self.margin, near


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

    A frame touches a few hundred voxels, so the work of adding one does not grow with the map:
    voxels are rows in the order first seen (storage grows by doubling), found by key through a
    sorted index, and searched through `ChangingPoints`, which rebuilds its k-d tree only now and
    then (geometry/nearest.py).
    """

    def __init__(self, per_frame: int, seed: int, rays: PixelRays, voxel: float, margin: float = 0.0, range_margin: float = 0.0):
        self.per_frame, self.seed, self.rays, self.voxel, self.margin = per_frame, seed, rays, voxel, margin
        self.range_margin = range_margin  # sampling.bound_range_margin: per voxel, c r^2 / sqrt(readings)
        self._clear()

    def _clear(self) -> None:
        """No voxels: empty buffers, index and search."""
        self.points = 0  # voxels held: rows 0..points-1 of the buffers below
        self._keys = torch.empty(0, dtype=torch.long)  # per row: its voxel's key
        self._sums = torch.empty(0, 3, dtype=torch.float64)  # per row: sum of its readings
        self._counts = torch.empty(0, dtype=torch.long)
        self._views = torch.empty(0, 7, dtype=torch.float64)  # per row: sums of unit view dir, range, normal
        self._means = torch.empty(0, 3, dtype=torch.float32)  # per row: the averaged point searched
        self._sorted = torch.empty(0, dtype=torch.long)  # the keys in ascending order
        self._order = torch.empty(0, dtype=torch.long)  # the row of each of them
        self._index = ChangingPoints()

    keys = property(lambda self: self._keys[: self.points])
    sums = property(lambda self: self._sums[: self.points])
    counts = property(lambda self: self._counts[: self.points])
    views = property(lambda self: self._views[: self.points])

    @property
    def nbytes(self) -> int:
        per_row = (self._keys, self._sums, self._counts, self._views, self._means, self._sorted, self._order)
        return self.points * sum(t[:1].numel() * t.element_size() for t in per_row) + self._index.nbytes

    def add(self, frame: TrainFrame, normals=None) -> None:
        """Draw the frame's points (seeded by the run's seed and the frame's index) into their
        voxels. `normals(pix)`: the drawn pixels' world normals, for a frame without a normal map."""
        keys, pts, views = self.readings(frame, normals)
        uniq, inv = torch.unique(keys, sorted=True, return_inverse=True)
        rows = self._rows_of(uniq)
        row = rows[inv]
        # each reading added in turn to its voxel's running sums, as one pass over all would
        self._sums.index_add_(0, row, pts)
        self._counts.index_add_(0, row, torch.ones(len(keys), dtype=torch.long))
        self._views.index_add_(0, row, views)
        self._means[rows] = (self._sums[rows] / self._counts[rows, None]).float()
        self._index.update(self._means[: self.points].numpy(), rows.numpy(), self._order.numpy())

    def readings(self, frame: TrainFrame, normals=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The frame's draw: (voxel key (K,), world point (K, 3), view (K, 7)), float64."""
        gen = torch.Generator(device=frame.depth.device)
        gen.manual_seed(self.seed * 1_000_003 + frame.index)
        pix = sample_pixels(frame, self.per_frame, gen)
        pts = pixel_points(frame, self.rays, pix).detach().cpu().double()
        ray = pts - frame.pose[:3, 3].detach().cpu().double()
        rng = ray.norm(dim=1, keepdim=True)
        nrm = frame.normals.reshape(-1, 3)[pix] if normals is None else normals(pix)
        views = torch.cat([ray / rng, rng, nrm.detach().cpu().double()], dim=1)
        cell = torch.floor(pts / self.voxel).long() + 2**20  # non-negative within +-10 km at 1 cm
        return (cell[:, 0] << 42) | (cell[:, 1] << 21) | cell[:, 2], pts, views

    def _rows_of(self, uniq: torch.Tensor) -> torch.Tensor:
        """The row of each of these sorted, distinct voxel keys; new voxels get new rows (zero
        sums), in key order, and enter the sorted index."""
        n = self.points
        pos = torch.searchsorted(self._sorted[:n], uniq)
        held = pos < n
        held[held.clone()] = self._sorted[pos[held]] == uniq[held]
        rows = torch.empty(len(uniq), dtype=torch.long)
        rows[held] = self._order[pos[held]]
        new = ~held
        n_new = int(new.sum())
        rows[new] = torch.arange(n, n + n_new)
        self._reserve(n + n_new)
        self._keys[n : n + n_new] = uniq[new]
        # merge the new keys into the sorted index: old entry i moves up by the new keys before it
        ins = pos[new]
        before = torch.bincount(ins, minlength=n + 1).cumsum(0)[:n]
        sorted_keys, order = torch.empty(n + n_new, dtype=torch.long), torch.empty(n + n_new, dtype=torch.long)
        old_at, new_at = torch.arange(n) + before, ins + torch.arange(n_new)
        sorted_keys[old_at], order[old_at] = self._sorted[:n], self._order[:n]
        sorted_keys[new_at], order[new_at] = uniq[new], rows[new]
        self._sorted, self._order, self.points = sorted_keys, order, n + n_new
        return rows

    def _reserve(self, rows: int) -> None:
        """Room for this many rows; a grown buffer doubles, so adding stays cheap on average."""
        if rows <= len(self._keys):
            return
        cap = max(rows, 2 * len(self._keys), 1024)
        for name in ("_keys", "_sums", "_counts", "_views", "_means"):
            old = getattr(self, name)
            grown = torch.zeros((cap, *old.shape[1:]), dtype=old.dtype)
            grown[: self.points] = old[: self.points]
            setattr(self, name, grown)

    def replay_rays(self, n: int, gen: torch.Generator, device) -> tuple[torch.Tensor, ...] | None:
        """n voxels drawn uniformly (the observed surface, evenly, whenever it was seen), each as a
        ray: (origins (n, 3), unit directions, ranges (n,), normals (n, 3); 0 where unknown).
        A voxel's ray ends at its mean point and comes from its mean viewing direction and range.
        None while the cloud is empty. Voxels are drawn by their place in key order."""
        if not self.points:
            return None
        pick = self._order[torch.randint(0, self.points, (n,), generator=gen, device=gen.device).cpu()]
        cnt = self._counts[pick, None].double()
        pts, v = self._sums[pick] / cnt, self._views[pick] / cnt
        dirs = v[:, :3] / v[:, :3].norm(dim=1, keepdim=True).clamp_min(1e-9)
        rng = v[:, 3]
        nrm = v[:, 4:]
        nn = nrm.norm(dim=1, keepdim=True)
        nrm = torch.where(nn > 0.5, nrm / nn.clamp_min(1e-9), 0.0)  # readings that disagree: no normal
        out = (pts - dirs * rng[:, None], dirs, rng, nrm)
        return tuple(t.float().to(device) for t in out)

    def _voxel_margins(self, rows: torch.Tensor) -> torch.Tensor:
        """Each voxel's own margin: range_margin r^2 / sqrt(n), r its readings' mean range.

        Why: a depth reading's noise grows with the square of its range (structured light and
        stereo, the D435 and the Kinect alike), and a voxel's averaged point carries that noise
        over the square root of its readings. The nearest of many such points lies short of the
        surface by about the noise of the points near it, so a far, once-read voxel needs more
        margin than a near, often-read one, where one constant margin gives both the same.
        Derived from the voxel's sums when asked, for the searched rows only."""
        cnt = self._counts[rows].double()
        rng = self._views[rows, 3] / cnt
        return (self.range_margin * rng * rng / cnt.sqrt()).float()

    def nearest(self, pts: torch.Tensor, rows: bool = False):
        """(distance (N,), nearest cloud point (N, 3)) for world points (N, 3), on pts' device;
        with `rows`, also the nearest voxel's row (N,)."""
        dist, idx = self._index.query(pts.detach().cpu().numpy())
        idx = torch.from_numpy(idx)
        near = self._means[idx]
        out = (torch.from_numpy(dist.astype(np.float32)).to(pts.device), near.to(pts.device))
        return out + (idx,) if rows else out

    def bound(self, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(the cloud's bound on |SDF| (N,): the nearest distance plus the constant margin and the
        nearest voxel's own, nearest point)."""
        if self.range_margin <= 0:
            dist, near = self.nearest(pts)
            return dist + self.margin, near
        dist, near, idx = self.nearest(pts, rows=True)
        return dist + self.margin + self._voxel_margins(idx).to(pts.device), near

    def state(self) -> dict:
        """The voxels in row order, and the points the search's base tree holds (a resumed run
        searches the same trees, so it names the same nearest points)."""
        return {
            "keys": self.keys.clone(),
            "sums": self.sums.clone(),
            "counts": self.counts.clone(),
            "views": self.views.clone(),
            "index_points": torch.from_numpy(self._index.base_points.copy()),
            "index_order": torch.from_numpy(self._index.base_order.copy()),
        }

    def load_state(self, state: dict) -> None:
        """A saved cloud: this class's, or one written before rows kept their first-seen order
        (sorted by key then, and without the search's base: the first search builds one)."""
        keys = state["keys"]
        self._clear()
        self._reserve(len(keys))
        n = self.points = len(keys)
        self._keys[:n], self._sums[:n], self._counts[:n] = keys, state["sums"], state["counts"]
        self._views[:n] = state["views"]
        self._means[:n] = (self._sums[:n] / self._counts[:n, None]).float()
        self._sorted, self._order = torch.sort(self._keys[:n], stable=True)
        if "index_points" in state:
            self._index.restore(state["index_points"].numpy(), state["index_order"].numpy())
        self._index.update(self._means[:n].numpy(), None, self._order.numpy())
