"""The frame cloud's nearest-point index at the sizes `make accuracy` reaches: build time (once
per new frame in training) and the time of a 27,000-point query (once per update).

Repository tooling: reads the cloud from each run's checkpoint (FrameCloud.state in
sdf/surface_cloud.py) and times geometry.nearest.NearestPoints on one thread, median of 7. The
queries are cloud points moved by 0.3 m Gaussian noise (seeded), a stand-in for the samples
along an update's rays.

    OMP_NUM_THREADS=1 python benchmarks/experiments/cloud_index.py eval-work/accuracy/paper_r10_none ...
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from rnbf_cli.process import configure_process

PROCESS = configure_process()  # the CLI's settings (the OpenMP spin above all), before torch loads

import numpy as np
import torch

from rnbf_cli.geometry.nearest import NearestPoints


def cloud_points(run: Path) -> np.ndarray:
    """The averaged voxel points of the run's frame cloud, as training searched them."""
    state = torch.load(run / "checkpoints" / "latest.pt", weights_only=False)["frame_cloud"]
    return (state["sums"] / state["counts"][:, None]).float().numpy()


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--queries", type=int, default=27_000)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    for run in args.runs:
        cloud = cloud_points(run)
        q = (cloud[rng.integers(0, len(cloud), args.queries)] + rng.normal(0, 0.3, (args.queries, 3))).astype(np.float32)
        build, query = [], []
        for _ in range(7):
            t = time.perf_counter()
            index = NearestPoints(cloud)
            build.append(time.perf_counter() - t)
            t = time.perf_counter()
            index.query(q)
            query.append(time.perf_counter() - t)
        print(
            f"{run.name}: {len(cloud)} voxels, build {1000 * statistics.median(build):.0f} ms, "
            f"{args.queries} queries {1000 * statistics.median(query):.1f} ms"
        )


if __name__ == "__main__":
    main()
