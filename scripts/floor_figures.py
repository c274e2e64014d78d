"""Floor-segmentation figures for BENCHMARKS.md: masks scored against the mesh's floor faces.

  python scripts/floor_figures.py          # fixture (all 40 frames) and Replica office0
                                           # (first 300 poses, every frame, half resolution)
"""

import json
import sys
from pathlib import Path

import numpy as np

from rnbf_cli.config import FloorConfig
from rnbf_cli.eval.floor_score import floor_triangles, score_mask
from rnbf_cli.fixtures.scene import SceneSpec, build_scene_mesh, trajectory
from rnbf_cli.geometry.normals import depth_normals
from rnbf_cli.perception.floor import guess_up, make_floor
from rnbf_cli.readers.folders import load_matrix_poses
from rnbf_cli.readers.replica import load_cam_params
from rnbf_cli.render.raycast import MeshRenderer


def score(renderer, poses, intr, method):
    ft = floor_triangles(renderer.vertices, renderer.triangles)
    seg = make_floor(FloorConfig(method=method))
    seg.up = guess_up(poses)
    if hasattr(seg, "teacher") and seg.teacher is not None:
        seg.teacher.up = seg.up
    t = np.zeros(4)
    for T in poses:
        r = renderer.render(T, intr)
        gt = (r.triangle >= 0) & ft[np.maximum(r.triangle, 0)]
        s = score_mask(seg.mask(r.rgb, r.depth, T, intr, depth_normals(r.depth, intr, T)), gt, r.depth > 0)
        t += [s["floor_masked"] * s["floor_pixels"], s["floor_pixels"], s["other_masked"] * s["other_pixels"],
              s["other_pixels"]]
    return {"floor_masked": t[0] / t[1], "other_masked": t[2] / t[3], "frames": len(poses)}


out = {}
spec = SceneSpec()
_, poses = trajectory(spec)
fixture = MeshRenderer(build_scene_mesh())
src = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "replica-office0"
intr, _ = load_cam_params(src / "cam_params.json")
rep_poses = load_matrix_poses(src / "traj.txt")[:300]
replica = MeshRenderer(src / "mesh.ply")
for method in ("geometric", "color"):
    out[f"fixture/{method}"] = score(fixture, poses, spec.intrinsics, method)
    out[f"replica-office0/{method}"] = score(replica, rep_poses, intr.scaled(0.5), method)
    print(method, out[f"fixture/{method}"], out[f"replica-office0/{method}"], flush=True)
Path(sys.argv[1] if len(sys.argv) > 1 else "docs/bench/floor.json").write_text(json.dumps(out, indent=2) + "\n")
