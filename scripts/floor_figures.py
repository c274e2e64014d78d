"""Floor-segmentation figures for BENCHMARKS.md: masks scored against the mesh's floor faces.

  python scripts/floor_figures.py          # fixture (all 40 frames) and Replica office0
                                           # (first 300 poses, every frame, half resolution)
"""

import json
import sys
from pathlib import Path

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
src = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "replica-office0"
intr, _ = load_cam_params(src / "cam_params.json")
rep_poses = load_matrix_poses(src / "traj.txt")[:300]
replica = MeshRenderer(src / "mesh.ply")
for method in ("geometric", "color"):
    out[f"fixture/{method}"] = score_sequence(fixture, poses, spec.intrinsics, FloorConfig(method=method))
    out[f"replica-office0/{method}"] = score_sequence(replica, rep_poses, intr.scaled(0.5), FloorConfig(method=method))
    print(method, out[f"fixture/{method}"], out[f"replica-office0/{method}"], flush=True)
Path(sys.argv[1] if len(sys.argv) > 1 else "docs/bench/floor.json").write_text(json.dumps(out, indent=2) + "\n")
