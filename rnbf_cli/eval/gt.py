"""Ground-truth signed distance from a mesh that may be open (Replica's is).

Unsigned distance comes from open3d. The sign comes from the camera rays, because inside/outside
tests are meaningless on an open mesh:
- positive in observed free space (in front of the surface along some frame's ray);
- negative within `band` metres behind an observed surface;
- excluded (NaN) everywhere else.
Distances are to the whole mesh, or (the main figure, see METHOD.md) only to the triangles that
the rays of the frames seen so far hit: no mapper can know surfaces it never saw.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rnbf_cli.errors import InputError
from rnbf_cli.geometry.camera import Intrinsics
from rnbf_cli.render.raycast import MeshRenderer, load_mesh


class MeshGT:
    def __init__(self, mesh_path: Path):
        from rnbf_cli.thirdparty import open3d

        o3d = open3d()
        self.path = Path(mesh_path)
        self.mesh = load_mesh(mesh_path)
        self.full = MeshRenderer(self.mesh)
        self._o3d = o3d
        self._observed: dict[tuple, MeshRenderer] = {}

    def render_depth(self, pose, intr: Intrinsics):
        return self.full.render(pose, intr)

    def observed(self, poses, intr: Intrinsics, scale: float = 0.25) -> MeshRenderer:
        """A renderer over only the triangles hit by the rays of these frames (cached)."""
        key = (len(poses), float(np.asarray(poses).sum()))
        if key not in self._observed:
            small = intr.scaled(scale)
            hit = np.zeros(len(self.full.triangles), bool)
            for T in poses:
                t = self.full.render(T, small).triangle
                hit[t[t >= 0]] = True
            if not hit.any():
                raise InputError(
                    f"{self.path}: no triangle of the mesh is seen from these poses (is the run in another frame than the mesh?)"
                )
            sub = self._o3d.geometry.TriangleMesh(self.mesh.vertices, self._o3d.utility.Vector3iVector(self.full.triangles[hit]))
            self._observed[key] = MeshRenderer(sub)
        return self._observed[key]

    def check_frame(self, poses, intr: Intrinsics, depths) -> float:
        """Median |rendered - measured| depth over a few frames: large means another frame."""
        errs = []
        for T, d in zip(poses, depths):
            r = self.full.render(T, intr).depth
            both = (r > 0) & (d > 0)
            if both.sum() > 100:
                errs.append(np.median(np.abs(r[both] - d[both])))
        return float(np.median(errs)) if errs else float("inf")


def run_ground_truth(run, gt_path: Path | None, required: bool = True) -> MeshGT | None:
    """The mesh to score a run against: `gt_path`, else its dataset's `gt_mesh`, checked to
    line up with the run's frames (a mesh in another frame gives meaningless distances).
    None when there is none and it is not `required`."""
    ds = run.dataset()
    path = gt_path or ds.gt_mesh
    if not path:
        if required:
            raise InputError(f"{run.path}: no ground-truth mesh; pass --gt MESH")
        return None
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: ground-truth mesh not found")
    gt = MeshGT(path)
    probe = list(range(0, len(ds), max(1, len(ds) // 5)))[:5]
    mismatch = gt.check_frame(ds.poses[probe], ds.intrinsics, [ds.depth(i) for i in probe])
    if mismatch > 0.1:
        raise InputError(
            f"{run.path}: its frames do not line up with {path} (median depth disagreement "
            f"{mismatch:.2f} m): is the mesh in another frame than the run?"
        )
    return gt


def signed_along_rays(
    gt: MeshGT,
    dataset,
    frames,
    per_frame: int = 400,
    near: float = 0.07,
    band: float = 0.1,
    seed: int = 0,
    renderer: MeshRenderer | None = None,
):
    """iSDF's visible region: points on the rays of `frames` from `near` to `band` behind the
    surface (the GT mesh's own depth), with GT signed distance (to `renderer`'s triangles, by
    default the whole mesh). Returns (points (N, 3), signed distance (N,), the frame each point's
    ray came from (N,))."""
    from rnbf_cli.eval.visible import sample_on_rays
    from rnbf_cli.geometry.camera import pixel_directions

    rng = np.random.default_rng(seed)
    intr = dataset.intrinsics
    dirs = pixel_directions(intr).reshape(-1, 3)
    pts, sign, source = [], [], []
    for i in frames:
        T = dataset.poses[i]
        d = gt.render_depth(T, intr).depth.reshape(-1)
        got = sample_on_rays(T, dirs, d, d > near, per_frame, near, band, rng)
        if got is None:
            continue
        pts.append(got[0])
        sign.append(np.where(got[1] <= got[2], 1.0, -1.0))
        source.append(np.full(len(got[0]), i))
    pts, sign = np.concatenate(pts), np.concatenate(sign)
    dist = (renderer or gt.full).unsigned_distance(pts)
    return pts, sign * dist, np.concatenate(source)


def label_volume(gt: MeshGT, points: np.ndarray, poses, intr: Intrinsics, band: float = 0.1) -> np.ndarray:
    """+1 observed free, -1 just behind an observed surface, 0 unobserved, by projecting into frames."""
    small = intr.scaled(0.5)
    free = np.zeros(len(points), bool)
    behind = np.zeros(len(points), bool)
    from rnbf_cli.geometry.camera import project

    for T in poses:
        depth = gt.render_depth(T, small).depth
        u, v, z, ok = project(points, T, small, min_z=0.05)
        dz = np.full(len(points), np.nan)
        dz[ok] = depth[v[ok], u[ok]]
        hit = ok & (dz > 0)
        free |= hit & (z < dz)
        behind |= hit & (z >= dz) & (z <= dz + band)
    return np.where(free, 1, np.where(behind, -1, 0))


def gt_gradient(renderer: MeshRenderer, points: np.ndarray, sign: np.ndarray, delta: float = 0.01) -> np.ndarray:
    """Central differences of the signed GT distance (iSDF's practice, delta = 1 cm)."""
    from rnbf_cli.fields.base import central_difference_gradient

    return central_difference_gradient(renderer.unsigned_distance, points, delta) * sign[:, None]
