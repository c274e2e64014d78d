"""`make bench-floor`: the floor segmenters' masks scored against the mesh's floor faces, on the
fixture (all 40 frames) and Replica office0 (the first 300 poses, every frame, half resolution).
Writes docs/bench/floor.json and its section of BENCHMARKS.md."""

import json
from pathlib import Path

from results import record

from rnbf_cli.config import FloorConfig
from rnbf_cli.eval.floor_score import score_sequence
from rnbf_cli.fixtures.scene import SceneSpec, build_scene_mesh, trajectory
from rnbf_cli.readers.folders import load_matrix_poses
from rnbf_cli.readers.replica import load_cam_params
from rnbf_cli.render.raycast import MeshRenderer

out = {}
spec = SceneSpec()
_, poses = trajectory(spec)
fixture = MeshRenderer(build_scene_mesh())
src = Path(__file__).resolve().parents[2] / "shared" / "data" / "replica-office0"
intr, _ = load_cam_params(src / "cam_params.json")
rep_poses = load_matrix_poses(src / "traj.txt")[:300]
replica = MeshRenderer(src / "mesh.ply")
for method in ("geometric", "color"):
    out[f"fixture/{method}"] = score_sequence(fixture, poses, spec.intrinsics, FloorConfig(method=method))
    out[f"replica-office0/{method}"] = score_sequence(replica, rep_poses, intr.scaled(0.5), FloorConfig(method=method))
    print(method, out[f"fixture/{method}"], out[f"replica-office0/{method}"], flush=True)
ROOT = Path(__file__).resolve().parents[1]
(ROOT / "docs" / "bench" / "floor.json").write_text(json.dumps(out, indent=2) + "\n")
record("floor", "make bench-floor")
