"""A quick offscreen picture of a mesh (matplotlib, no display needed): for the README and demo."""

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import trimesh  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

mesh = trimesh.load(sys.argv[1], force="mesh")
if len(mesh.faces) > 60000:
    keep = np.random.default_rng(0).choice(len(mesh.faces), 60000, replace=False)
    mesh = trimesh.Trimesh(
        mesh.vertices,
        mesh.faces[keep],
        process=False,
        vertex_colors=mesh.visual.vertex_colors if mesh.visual.kind == "vertex" else None,
    )
tri = mesh.vertices[mesh.faces]
if mesh.visual.kind == "vertex":
    colors = mesh.visual.vertex_colors[mesh.faces].mean(1)[:, :3] / 255
else:
    n = mesh.face_normals
    colors = plt.cm.viridis((n[:, 2] + 1) / 2)[:, :3]
fig = plt.figure(figsize=(8, 6), dpi=110)
ax = fig.add_subplot(projection="3d")
ax.add_collection3d(Poly3DCollection(tri, facecolors=colors, linewidths=0))
lo, hi = mesh.bounds
ax.set_xlim(lo[0], hi[0])
ax.set_ylim(lo[1], hi[1])
ax.set_zlim(lo[2], hi[2])  # noqa: E702
ax.set_box_aspect(hi - lo)
ax.view_init(elev=55, azim=-60)
ax.set_axis_off()
fig.tight_layout()
fig.savefig(sys.argv[2])
print(f"wrote {sys.argv[2]}")
