"""Exporters on an exact sphere SDF behind the same query interface."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rnbf_cli.errors import ConfigError
from rnbf_cli.export.grid import Grid, sample_field
from rnbf_cli.export.mesh import extract_mesh, write_mesh
from rnbf_cli.export.slice import SliceSpec, compute_slice, plot_slice, save_slice_arrays
from rnbf_cli.fields.analytic import SphereField

C, R = (0.3, -0.2, 0.5), 0.7


def test_sphere_mesh_vertices_within_half_a_voxel():
    field = SphereField(C, R)
    g = Grid.from_bounds(np.array(C) - 1, np.array(C) + 1, voxel=0.05)
    mesh = extract_mesh(sample_field(field, g), g)
    r = np.linalg.norm(mesh.vertices - np.array(C), axis=1)
    assert np.abs(r - R).max() < g.voxel / 2
    assert mesh.is_watertight and mesh.volume == pytest.approx(4 / 3 * np.pi * R**3, rel=0.03)
    # normals point towards +sdf (outwards)
    assert (np.einsum("ij,ij->i", mesh.vertex_normals, mesh.vertices - np.array(C)) > 0).mean() > 0.99


def test_level_set_at_the_safety_margin():
    field = SphereField(C, R)
    g = Grid.from_bounds(np.array(C) - 1.5, np.array(C) + 1.5, voxel=0.05)
    mesh = extract_mesh(sample_field(field, g), g, level=0.3)
    r = np.linalg.norm(mesh.vertices - np.array(C), axis=1)
    assert np.abs(r - (R + 0.3)).max() < g.voxel / 2


def test_slice_zero_contour_radius_and_sidecar_geometry(tmp_path):
    field = SphereField(C, R)
    spec = SliceSpec.make("z", C[2], np.array(C) - 1, np.array(C) + 1, 0.01)
    sdf, grad = compute_slice(field, spec)
    save_slice_arrays(sdf, spec, tmp_path / "s.npy")
    arr = np.load(tmp_path / "s.npy")
    side = json.loads((tmp_path / "s.json").read_text())
    assert arr.shape == tuple(side["shape"])
    # one known point: index (i, j) maps to x = lo0 + i v, y = lo1 + j v at z = at
    i, j = 37, 151
    p = np.array([side["lo"][0] + i * side["voxel"], side["lo"][1] + j * side["voxel"], side["at"]])
    assert arr[i, j] == pytest.approx(np.linalg.norm(p - np.array(C)) - R, abs=1e-5)
    assert np.allclose(spec.index_to_world(i, j), p)
    # the zero crossing along the row through the centre is at the radius
    ic = int(round((C[1] - side["lo"][1]) / side["voxel"]))
    row = arr[:, ic]
    xs = side["lo"][0] + np.arange(len(row)) * side["voxel"]
    crossings = xs[np.nonzero(np.diff(np.sign(row)))[0]]
    assert np.allclose(np.abs(crossings - C[0]), R, atol=side["voxel"])
    plot_slice(sdf, grad, spec, tmp_path / "s.png", quiver=True, trajectory=np.array([[0, 0, 0], [1, 1, 0.5]]))
    import cv2

    img = cv2.imread(str(tmp_path / "s.png"))
    assert img is not None and img.shape[0] > 300


def test_exported_ply_and_obj_load_in_trimesh_and_open3d(tmp_path):
    import open3d as o3d
    import trimesh

    field = SphereField(C, R)
    g = Grid.from_bounds(np.array(C) - 1, np.array(C) + 1, voxel=0.08)
    mesh = extract_mesh(sample_field(field, g), g)
    for fmt in ("ply", "obj", "glb"):
        write_mesh(mesh, tmp_path / f"m.{fmt}", fmt)
        back = trimesh.load(tmp_path / f"m.{fmt}", force="mesh")
        assert len(back.faces) == len(mesh.faces)
    for fmt in ("ply", "obj"):
        m = o3d.io.read_triangle_mesh(str(tmp_path / f"m.{fmt}"))
        assert len(m.triangles) == len(mesh.faces)


def test_memory_budget_and_empty_bounds_are_refused():
    with pytest.raises(ConfigError, match="budget"):
        Grid.from_bounds([0, 0, 0], [10, 10, 10], voxel=0.001)
    with pytest.raises(ConfigError, match="empty bounds"):
        Grid.from_bounds([0, 0, 0], [1, 0, 1], voxel=0.1)
    with pytest.raises(ConfigError, match="empty bounds"):
        SliceSpec.make("z", 0, [0, 0, 0], [0, 1, 1], 0.1)


def test_series_assembles_into_gif_and_mp4(tmp_path):
    import cv2
    from PIL import Image

    from rnbf_cli.export.slice import assemble_animation

    pngs = []
    for k, r in enumerate((0.4, 0.6, 0.8)):
        spec = SliceSpec.make("z", 0.0, [-1, -1, -1], [1, 1, 1], 0.05)
        sdf, grad = compute_slice(SphereField((0, 0, 0), r), spec)
        plot_slice(sdf, grad, spec, tmp_path / f"{k}.png")
        pngs.append(tmp_path / f"{k}.png")
    assemble_animation(pngs, tmp_path / "a.gif")
    assemble_animation(pngs, tmp_path / "a.mp4")
    assert Image.open(tmp_path / "a.gif").n_frames == 3
    assert int(cv2.VideoCapture(str(tmp_path / "a.mp4")).get(cv2.CAP_PROP_FRAME_COUNT)) == 3
    with pytest.raises(ConfigError, match="gif or .mp4"):
        assemble_animation(pngs, tmp_path / "a.avi")
