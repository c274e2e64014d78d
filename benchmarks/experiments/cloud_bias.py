"""How far the frame cloud's `pc` bound lies below the true distance, by how often its voxels
were read: the noise shell behind `sampling.bound_margin` and `sampling.bound_skipped_frames`.

Repository tooling. Reads each run's frame cloud from its checkpoint (FrameCloud.state in
sdf/surface_cloud.py) and the ground-truth mesh, and prints:
- the voxels by reading count, with the mean and 90th percentile of their averaged point's
  distance to the mesh (a voxel read once holds one noisy reading);
- the bound's error (the distance to the nearest cloud point, as training searches it, minus the
  distance to the mesh) at query points placed 0.1-0.8 m before voxels along the rays they
  were seen along, by the true distance, with the share over by more than 5 cm.
The cloud margin is not added: the figures are what a margin has to make up.

    python benchmarks/experiments/cloud_bias.py eval-work/accuracy/paper_r10_none eval-work/accuracy/paper_r100_none \\
        --gt ../shared/data/replica-office0/mesh.ply
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rnbf_cli.process import configure_process

PROCESS = configure_process()  # the CLI's settings (the OpenMP spin above all), before torch loads

import numpy as np
import torch

from rnbf_cli.fields.mesh_field import SignedMeshField
from rnbf_cli.geometry.nearest import NearestPoints

COUNTS = ((1, 1), (2, 2), (3, 4), (5, 8), (9, None))
BANDS = ((0.1, 0.2), (0.2, 0.4), (0.4, 0.8))


def cloud(run: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(averaged points (V, 3), readings per voxel (V,), mean viewing direction (V, 3)) of the run."""
    state = torch.load(run / "checkpoints" / "latest.pt", weights_only=False)["frame_cloud"]
    counts = state["counts"]
    views = (state["views"] / counts[:, None]).numpy()
    dirs = views[:, :3] / np.linalg.norm(views[:, :3], axis=1, keepdims=True).clip(1e-9)
    return (state["sums"] / counts[:, None]).numpy(), counts.numpy(), dirs


def report(run: Path, mesh: SignedMeshField, queries: int, seed: int) -> None:
    pts, counts, dirs = cloud(run)
    dist = np.abs(mesh.sdf(pts))
    print(f"{run.name}: {len(pts)} voxels, {counts.mean():.2f} readings each")
    for lo, hi in COUNTS:
        m = (counts >= lo) & (counts <= (hi or counts.max()))
        if m.any():
            name = f"{lo}" if lo == hi else f"{lo}-{hi}" if hi else f">={lo}"
            print(
                f"  read {name:>4}: {100 * m.mean():5.1f} % of voxels, averaged point {100 * dist[m].mean():.2f} cm "
                f"from the mesh (90th percentile {100 * np.percentile(dist[m], 90):.2f})"
            )
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(pts), min(queries, len(pts)), replace=False)
    q = pts[pick] - dirs[pick] * rng.uniform(0.1, 0.8, len(pick))[:, None]
    true = np.abs(mesh.sdf(q))
    err = NearestPoints(pts).query(q)[0] - true
    for lo, hi in BANDS:
        m = (true >= lo) & (true < hi)
        print(
            f"  true distance {lo}-{hi} m: bound - true {100 * err[m].mean():+.2f} cm, "
            f"over by > 5 cm {100 * (err[m] > 0.05).mean():.1f} % ({int(m.sum())} points)"
        )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--gt", type=Path, required=True, help="the scene's mesh")
    ap.add_argument("--queries", type=int, default=20_000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    mesh = SignedMeshField(args.gt)
    for run in args.runs:
        report(run, mesh, args.queries, args.seed)


if __name__ == "__main__":
    main()
