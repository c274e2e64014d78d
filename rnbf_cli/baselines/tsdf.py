"""TSDF fusion baseline (open3d's tensor VoxelBlockGrid), on the same frames and floor mask as
the neural runs, written as a run folder whose field is the fused mesh's signed distance
(rnbf_cli/fields/tsdf.py reads it back).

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
from rnbf_cli.errors import InputError, Interrupted
from rnbf_cli.geometry.up import resolve_up
from rnbf_cli.runfolder import RunWriter

TRUNC_VOXELS = 8.0  # open3d's default truncation: 8 voxels


class TsdfFusion:
    """The voxel grid and the frames' floor-masked depth integrated into it."""

    def __init__(self, cfg: Config, ds: Dataset, up: np.ndarray, voxel: float):
        import open3d as o3d
        import open3d.core as o3c

        from rnbf_cli.perception.floor import make_floor
        self.o3d, self.o3c, self.cfg, self.ds = o3d, o3c, cfg, ds
        self.floor = make_floor(cfg.floor, cfg.train.seed, up)
        self.K = o3c.Tensor(ds.intrinsics.K, o3c.float64)
        self.vbg = o3d.t.geometry.VoxelBlockGrid(["tsdf", "weight"], [o3c.float32, o3c.float32], [[1], [1]],
                                                 voxel_size=voxel, block_resolution=16, block_count=60000)

    def integrate(self, i: int) -> None:
        from rnbf_cli.geometry.normals import depth_normals
        f, s, intr = self.ds[i], self.cfg.sampling, self.ds.intrinsics
        mask = self.floor.mask(f.rgb, f.depth, f.pose, intr, depth_normals(f.depth, intr, f.pose))
        d = np.where((f.depth >= s.min_depth) & (f.depth <= s.max_depth) & ~mask, f.depth, 0).astype(np.float32)
        depth = self.o3d.t.geometry.Image(self.o3c.Tensor(d))
        ext = self.o3c.Tensor(np.linalg.inv(f.pose), self.o3c.float64)
        coords = self.vbg.compute_unique_block_coordinates(depth, self.K, ext, 1.0, s.max_depth)
        self.vbg.integrate(coords, depth, self.K, ext, 1.0, s.max_depth)

    def result(self):
        """(legacy mesh, observed voxel centres, their TSDF values)."""
        mesh = self.vbg.extract_triangle_mesh().to_legacy()
        coords, flat = self.vbg.voxel_coordinates_and_flattened_indices()
        tsdf = self.vbg.attribute("tsdf").reshape((-1,))[flat].numpy()
        seen = self.vbg.attribute("weight").reshape((-1,))[flat].numpy() > 0
        return mesh, coords.numpy()[seen], tsdf[seen]


def fuse_run(dataset_path: Path, out: Path, cfg: Config, *, force: bool = False, voxel: float = 0.02,
             on_frame=None, stop=None) -> dict:
    """Fuse every frame of the dataset and write the result as a run folder; returns the summary."""
    ds = Dataset(dataset_path)
    writer = RunWriter.create(out, force, inputs=(Path(dataset_path),))
    up = resolve_up(cfg.floor.up, ds.poses)
    fusion = TsdfFusion(cfg, ds, up, voxel)
    tracemalloc.start()
    t0 = time.perf_counter()
    for i in range(len(ds)):
        if stop is not None and stop.requested:
            raise Interrupted(f"{out}: interrupted; a TSDF baseline run cannot be resumed, run it again")
        fusion.integrate(i)
        if on_frame:
            on_frame(i)
    mesh, coords, tsdf = fusion.result()
    wall = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    if len(mesh.triangles) == 0:
        raise InputError(f"{dataset_path}: TSDF fusion produced an empty mesh (no depth in range?)")
    with writer.tsdf_files() as (mesh_tmp, voxels_tmp):
        fusion.o3d.io.write_triangle_mesh(str(mesh_tmp), mesh)
        np.savez_compressed(voxels_tmp, coords=coords.astype(np.float32), tsdf=tsdf.astype(np.float16),
                            voxel=np.float32(voxel))
    writer.write_config(cfg)
    writer.write_floor(fusion.floor)
    blocks = int(fusion.vbg.hashmap().size())
    summary = {"method": "tsdf", "voxel": voxel, "trunc_m": voxel * TRUNC_VOXELS, "frames_used": len(ds),
               "wall_s": round(wall, 3), "ms_per_frame": round(1000 * wall / len(ds), 2),
               "python_peak_bytes": int(peak), "voxel_blocks": blocks, "triangles": int(len(mesh.triangles)),
               # the grid's own memory: blocks of 16^3 voxels with a float32 tsdf and weight each
               "grid_bytes": blocks * 16 ** 3 * 8}
    writer.write_meta({"rnbf": __version__, "dataset": str(Path(dataset_path).resolve()), "status": "complete",
                       "seed": cfg.train.seed, "up": [float(v) for v in up]} | summary)
    return summary
