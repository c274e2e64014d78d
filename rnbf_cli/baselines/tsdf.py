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

from rnbf_cli.config import Config
from rnbf_cli.dataset.store import Dataset
from rnbf_cli.errors import InputError, Interrupted
from rnbf_cli.geometry.up import resolve_up
from rnbf_cli.output import locked
from rnbf_cli.runfolder import RunWriter
from rnbf_cli.version import __version__

TRUNC_VOXELS = 8.0  # open3d's default truncation: 8 voxels
BLOCK_RESOLUTION = 16  # voxels along a block's edge


class TsdfFusion:
    """The voxel grid and the frames' floor-masked depth integrated into it."""

    def __init__(self, cfg: Config, intrinsics, up: np.ndarray, voxel: float, block_count: int = 60000):
        from rnbf_cli.perception.floor import make_floor
        from rnbf_cli.thirdparty import open3d

        o3d = open3d()
        o3c = o3d.core
        self.o3d, self.o3c, self.cfg, self.intr, self.voxel = o3d, o3c, cfg, intrinsics, voxel
        self.floor = make_floor(cfg.floor, cfg.train.seed, up)
        self.floor_up = np.asarray(up, float)
        self.K = o3c.Tensor(intrinsics.K, o3c.float64)
        self.vbg = o3d.t.geometry.VoxelBlockGrid(
            ["tsdf", "weight"],
            [o3c.float32, o3c.float32],
            [[1], [1]],
            voxel_size=voxel,
            block_resolution=BLOCK_RESOLUTION,
            block_count=block_count,
        )
        self.frames = 0

    def integrate(self, f) -> None:
        """Fuse one frame (readers/base.Frame: depth, pose, rgb), its floor masked out."""
        from rnbf_cli.geometry.normals import depth_normals

        s, intr = self.cfg.sampling, self.intr
        mask = self.floor.mask(f.rgb, f.depth, f.pose, intr, depth_normals(f.depth, intr, f.pose))
        d = np.where((f.depth >= s.min_depth) & (f.depth <= s.max_depth) & ~mask, f.depth, 0).astype(np.float32)
        depth = self.o3d.t.geometry.Image(self.o3c.Tensor(d))
        ext = self.o3c.Tensor(np.linalg.inv(f.pose), self.o3c.float64)
        coords = self.vbg.compute_unique_block_coordinates(depth, self.K, ext, 1.0, s.max_depth)
        self.vbg.integrate(coords, depth, self.K, ext, 1.0, s.max_depth)
        self.frames += 1

    def result_mesh(self):
        """The surface fused so far (legacy mesh; empty before any surface crossed zero)."""
        try:
            return self.vbg.extract_triangle_mesh().to_legacy()
        except RuntimeError as err:  # open3d 0.20 fails to colour an empty extraction
            if "shape {0}" not in str(err):
                raise
            return self.o3d.geometry.TriangleMesh()

    def result(self):
        """(legacy mesh, observed voxel centres, their TSDF values)."""
        mesh = self.result_mesh()
        coords, flat = self.vbg.voxel_coordinates_and_flattened_indices()
        tsdf = self.vbg.attribute("tsdf").reshape((-1,))[flat].numpy()
        seen = self.vbg.attribute("weight").reshape((-1,))[flat].numpy() > 0
        return mesh, coords.numpy()[seen], tsdf[seen]

    def save(self, writer: RunWriter, meta: dict, where: str) -> dict:
        """Write the fused map as a TSDF run folder (mesh, observed voxels, config, floor, meta);
        returns the summary (`meta` and the grid's figures). An empty map names `where`."""
        mesh, coords, tsdf = self.result()
        if len(mesh.triangles) == 0:
            raise InputError(f"{where}: TSDF fusion produced an empty mesh (no depth in range?)")
        with writer.tsdf_files() as (mesh_tmp, voxels_tmp):
            self.o3d.io.write_triangle_mesh(str(mesh_tmp), mesh)
            np.savez_compressed(
                voxels_tmp, coords=coords.astype(np.float32), tsdf=tsdf.astype(np.float16), voxel=np.float32(self.voxel)
            )
        writer.write_config(self.cfg)
        writer.write_floor(self.floor)
        blocks = int(self.vbg.hashmap().size())
        summary = {
            "method": "tsdf",
            "voxel": self.voxel,
            "trunc_m": self.voxel * TRUNC_VOXELS,
            "frames_used": self.frames,
            **meta,
            "voxel_blocks": blocks,
            "triangles": int(len(mesh.triangles)),
            # the grid's own memory: blocks of 16^3 voxels with a float32 tsdf and weight each
            "grid_bytes": blocks * BLOCK_RESOLUTION**3 * 8,
        }
        writer.write_meta(
            {"rnbf": __version__, "status": "complete", "seed": self.cfg.train.seed, "up": [float(v) for v in self.floor_up]}
            | summary
        )
        return summary

    def voxel_values(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(TSDF value, integrated?) of the grid sample nearest each point, read straight from
        the voxel blocks: a hash lookup, where indexing every voxel again would cost more than
        the fusion. Samples lie at multiples of the voxel; a block's are stored z, y, x."""
        res = BLOCK_RESOLUTION
        g = np.round(np.asarray(points, np.float64) / self.voxel).astype(np.int64)
        block = np.floor_divide(g, res)
        buf, found = self.vbg.hashmap().find(self.o3c.Tensor(block.astype(np.int32)))
        buf, found = buf.numpy().astype(np.int64), found.numpy().astype(bool)
        loc = g - block * res
        flat = self.o3c.Tensor(np.where(found, buf * res**3 + (loc[:, 2] * res + loc[:, 1]) * res + loc[:, 0], 0))
        tsdf = self.vbg.attribute("tsdf").reshape((-1,))[flat].numpy()
        weight = self.vbg.attribute("weight").reshape((-1,))[flat].numpy()
        return tsdf, found & (weight > 0)

    def field(self):
        """What was fused so far as a DistanceField (fields/tsdf.TsdfField), for a consumer that
        queries the map while it grows (rnbf simulate's tsdf method): the mesh extracted now,
        signed by the grid's own voxels (`voxel_values`: the grid as it is when queried)."""
        from rnbf_cli.fields.tsdf import TsdfField

        mesh = self.result_mesh() if self.frames else self.o3d.geometry.TriangleMesh()
        return TsdfField.from_arrays(mesh, None, None, self.voxel, self.voxel * TRUNC_VOXELS, lookup=self.voxel_values)


def fuse_run(
    dataset_path: Path, out: Path, cfg: Config, *, force: bool = False, voxel: float = 0.02, on_frame=None, stop=None
) -> dict:
    """Fuse every frame of the dataset and write the result as a run folder; returns the summary."""
    ds = Dataset(dataset_path)
    with locked(Path(out)):
        writer = RunWriter.create(out, force, inputs=(Path(dataset_path),))
        summary = _fuse(ds, dataset_path, writer, cfg, voxel, on_frame, stop)
        writer.commit()
    return summary


def _fuse(ds: Dataset, dataset_path: Path, writer: RunWriter, cfg: Config, voxel: float, on_frame, stop) -> dict:
    out = writer.target
    up = resolve_up(cfg.floor.up, ds.poses)
    fusion = TsdfFusion(cfg, ds.intrinsics, up, voxel)
    tracemalloc.start()
    t0 = time.perf_counter()
    for i in range(len(ds)):
        if stop is not None and stop.requested:
            raise Interrupted(f"{out}: interrupted; a TSDF baseline run cannot be resumed, run it again")
        fusion.integrate(ds[i])
        if on_frame:
            on_frame(i)
    wall = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return fusion.save(
        writer,
        {
            "dataset": str(Path(dataset_path).resolve()),
            "wall_s": round(wall, 3),
            "ms_per_frame": round(1000 * wall / len(ds), 2),
            "python_peak_bytes": int(peak),
        },
        where=str(dataset_path),
    )
