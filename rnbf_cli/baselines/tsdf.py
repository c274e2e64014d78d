"""TSDF fusion baseline (open3d's tensor VoxelBlockGrid), on the same frames and floor mask as
the neural runs, written as a run folder whose field is the fused mesh's signed distance.

open3d 0.20's legacy ScalableTSDFVolume produced empty meshes here (METHOD.md), so the tensor
VoxelBlockGrid is used: integrate every frame, then extract the triangle mesh.
"""

from __future__ import annotations

import time
import tracemalloc
from pathlib import Path

import numpy as np

from rnbf_cli import __version__
from rnbf_cli.config import Config
from rnbf_cli.dataset.store import Dataset
from rnbf_cli.errors import InputError, OutputExistsError
from rnbf_cli.io import atomic_path, atomic_write_json

TSDF_MESH = "tsdf_mesh.ply"
TSDF_VOXELS = "tsdf_voxels.npz"
TRUNC_VOXELS = 8.0  # open3d's default truncation: 8 voxels


def fuse_run(dataset_path: Path, out: Path, cfg: Config, *, force: bool = False, voxel: float = 0.02,
             on_frame=None) -> dict:
    import open3d as o3d
    import open3d.core as o3c

    from rnbf_cli.geometry.normals import depth_normals
    from rnbf_cli.perception.floor import make_floor
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        if not force:
            raise OutputExistsError(f"{out}: already exists; pass --force to overwrite it")
        import shutil
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    ds = Dataset(dataset_path)
    floor = make_floor(cfg.floor, cfg.train.seed, poses=ds.poses)
    intr = ds.intrinsics
    K = o3c.Tensor(intr.K, o3c.float64)
    vbg = o3d.t.geometry.VoxelBlockGrid(["tsdf", "weight"], [o3c.float32, o3c.float32], [[1], [1]],
                                        voxel_size=voxel, block_resolution=16, block_count=60000)
    tracemalloc.start()
    t0 = time.perf_counter()
    s = cfg.sampling
    for i in range(len(ds)):
        f = ds[i]
        mask = floor.mask(f.rgb, f.depth, f.pose, intr, depth_normals(f.depth, intr, f.pose))
        d = np.where((f.depth >= s.min_depth) & (f.depth <= s.max_depth) & ~mask, f.depth, 0).astype(np.float32)
        depth = o3d.t.geometry.Image(o3c.Tensor(d))
        ext = o3c.Tensor(np.linalg.inv(f.pose), o3c.float64)
        coords = vbg.compute_unique_block_coordinates(depth, K, ext, 1.0, s.max_depth)
        vbg.integrate(coords, depth, K, ext, 1.0, s.max_depth)
        if on_frame:
            on_frame(i)
    mesh = vbg.extract_triangle_mesh().to_legacy()
    coords, flat = vbg.voxel_coordinates_and_flattened_indices()
    tsdf = vbg.attribute("tsdf").reshape((-1,))[flat].numpy()
    weight = vbg.attribute("weight").reshape((-1,))[flat].numpy()
    seen = weight > 0
    wall = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    if len(mesh.triangles) == 0:
        raise InputError(f"{dataset_path}: TSDF fusion produced an empty mesh (no depth in range?)")
    with atomic_path(out / TSDF_MESH) as tmp:
        o3d.io.write_triangle_mesh(str(tmp), mesh)
    with atomic_path(out / TSDF_VOXELS) as tmp:
        np.savez_compressed(tmp, coords=coords.numpy()[seen].astype(np.float32),
                            tsdf=tsdf[seen].astype(np.float16), voxel=np.float32(voxel))
    cfg.dump(out / "config.yaml")
    if getattr(floor, "plane", None) is not None:
        atomic_write_json(out / "floor.json", floor.plane.to_dict() | {"method": floor.name})
    summary = {"method": "tsdf", "voxel": voxel, "trunc_m": voxel * TRUNC_VOXELS, "frames_used": len(ds), "wall_s": round(wall, 3),
               "ms_per_frame": round(1000 * wall / len(ds), 2), "python_peak_bytes": int(peak),
               "voxel_blocks": int(vbg.hashmap().size()), "triangles": int(len(mesh.triangles)),
               # the grid's own memory: blocks of 16^3 voxels with a float32 tsdf and weight each
               "grid_bytes": int(vbg.hashmap().size()) * 16 ** 3 * 8}
    atomic_write_json(out / "run.json", {"rnbf": __version__, "dataset": str(Path(dataset_path).resolve()),
                                         "status": "complete", "seed": cfg.train.seed} | summary)
    return summary


class TsdfField:
    """The fused result as a DistanceField: unsigned distance to the extracted mesh, signed by the
    TSDF voxel nearest the point (inside the truncation band), positive beyond the band, where
    only free space was integrated; gradients by central differences."""

    def __init__(self, run: Path, delta: float = 0.01):
        from rnbf_cli.geometry.nearest import NearestPoints
        from rnbf_cli.fields.mesh_field import SignedMeshField
        run = Path(run)
        self.mesh = SignedMeshField(run / TSDF_MESH, delta, label="tsdf")
        v = np.load(run / TSDF_VOXELS)
        self.voxel = float(v["voxel"])
        self.tree = NearestPoints(v["coords"])
        self.tsdf = v["tsdf"].astype(np.float32)
        self.delta = delta
        self.time = None
        self.label = "tsdf"

    def sdf(self, points) -> np.ndarray:
        p = np.asarray(points, np.float32).reshape(-1, 3)
        unsigned = np.abs(self.mesh.sdf(p))
        dist, idx = self.tree.query(p)
        near = dist <= 1.5 * self.voxel
        sign = np.ones(len(p), np.float32)
        sign[near] = np.where(self.tsdf[idx[near]] < 0, -1.0, 1.0)
        band = unsigned < TRUNC_VOXELS * self.voxel
        unknown = band & ~near  # in the band but no integrated voxel: the closest face decides
        if unknown.any():
            by_face = self.mesh.sdf(p[unknown])
            sign[unknown] = np.where(by_face < 0, -1.0, 1.0)
        return sign * unsigned

    def query(self, points):
        from rnbf_cli.fields.base import central_difference_gradient
        return self.sdf(points), central_difference_gradient(self.sdf, points, self.delta).astype(np.float32)
