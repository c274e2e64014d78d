"""Fixture accuracy figures: the test config (L1) and its Huber variant (the
paper preset's delta, FIXTURE_HUBER) through the fast path, and the test config through the
plain autograd reference.

  python benchmarks/experiments/fixture_accuracy.py [OUT.json]

SDF error on points along the rays of every 5th frame (7 cm to the measured depth) against the
whole ground-truth mesh, and mesh accuracy / completion (point-to-mesh, 100k samples each, both
cropped to within 5 cm of observed points) at a 3 cm grid.
"""

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import open3d as o3d
import trimesh

from rnbf_cli.config import Config
from rnbf_cli.dataset.sources import open_source
from rnbf_cli.dataset.store import Dataset, write_dataset
from rnbf_cli.eval.visible import points_along_rays
from rnbf_cli.fields.run import Run
from rnbf_cli.fixtures.configs import FIXTURE_CONFIG, FIXTURE_HUBER  # the exact configs the tests use
from rnbf_cli.geometry.nearest import NearestPoints
from rnbf_cli.readers.base import ReadOptions
from rnbf_cli.render.raycast import MeshRenderer
from rnbf_cli.sdf.run import train_run

ROOT = Path(__file__).resolve().parents[2]
GT = ROOT / "fixtures" / "scene_mesh.ply"
out = {}
with tempfile.TemporaryDirectory() as tmp:
    tmp = Path(tmp)
    reader = open_source(ROOT / "fixtures" / "tum", None, ReadOptions())
    write_dataset(iter(reader), tmp / "ds", source="fixtures/tum", source_format="tum", drops=reader.drops)
    ds = Dataset(tmp / "ds")
    gt = MeshRenderer(GT)
    for name, config, fast in (
        ("l1", FIXTURE_CONFIG, True),
        ("huber", FIXTURE_HUBER, True),
        ("l1_reference", FIXTURE_CONFIG, False),
    ):
        cfg = Config.from_dict(config)
        cfg.train.fast = fast
        t = time.perf_counter()
        train_run(tmp / "ds", tmp / name, cfg)
        wall = time.perf_counter() - t
        field = Run(tmp / name).field()
        pts = points_along_rays(ds, range(0, len(ds), 5), per_frame=300)
        e = field.query(pts)[0] - gt.unsigned_distance(pts)
        subprocess.run(
            [
                sys.executable,
                "-m",
                "rnbf_cli.cli.main",
                "export-mesh",
                str(tmp / name),
                "--out",
                str(tmp / f"{name}.ply"),
                "--resolution",
                "0.03",
            ],
            check=True,
            capture_output=True,
        )
        obs = NearestPoints(Run(tmp / name).observed_points(max_points=100_000))
        ours = trimesh.load(tmp / f"{name}.ply", force="mesh")
        po, pg = ours.sample(100_000, seed=1), trimesh.load(GT, force="mesh").sample(100_000, seed=2)
        po, pg = po[obs.query(po)[0] < 0.05], pg[obs.query(pg)[0] < 0.05]
        acc = gt.unsigned_distance(po).mean()
        comp = MeshRenderer(o3d.io.read_triangle_mesh(str(tmp / f"{name}.ply"))).unsigned_distance(pg).mean()
        out[name] = {
            "sdf_mean_abs_m": float(np.abs(e).mean()),
            "sdf_signed_mean_m": float(e.mean()),
            "mesh_accuracy_m": float(acc),
            "mesh_completion_m": float(comp),
            "mesh_symmetric_m": float((acc + comp) / 2),
            "train_wall_s": wall,
        }
        print(name, out[name], flush=True)
Path(sys.argv[1] if len(sys.argv) > 1 else ROOT / "docs" / "bench" / "fixture_accuracy.json").write_text(
    json.dumps(out, indent=2) + "\n"
)
