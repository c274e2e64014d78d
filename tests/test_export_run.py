"""Exports of a run trained on the fixture: mesh accuracy, snapshots, series, errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rnbf_cli.errors import EXIT_INPUT, EXIT_USAGE

from conftest import FIXTURES, error_line


def _observed(run) -> np.ndarray:
    from rnbf_cli.fields.run import Run

    return Run(run).observed_points(max_points=100_000)


def test_mesh_matches_ground_truth_within_3cm(cli, trained_fixture_run, tmp_path):
    """Symmetric mean surface distance (point-to-mesh both ways), cropped to the observed region."""
    import open3d as o3d
    import trimesh

    from rnbf_cli.geometry.nearest import NearestPoints
    from rnbf_cli.render.raycast import MeshRenderer

    out = tmp_path / "mesh.ply"
    r = cli("export-mesh", trained_fixture_run, "--out", out, "--resolution", 0.03, "--json")
    assert json.loads(r.stdout)["faces"] > 1000
    ours = trimesh.load(out, force="mesh")
    gt = trimesh.load(FIXTURES / "scene_mesh.ply", force="mesh")
    obs = NearestPoints(_observed(trained_fixture_run))
    p_ours = ours.sample(100_000, seed=1)
    p_gt = gt.sample(100_000, seed=2)
    p_ours = p_ours[obs.query(p_ours)[0] < 0.05]
    p_gt = p_gt[obs.query(p_gt)[0] < 0.05]
    acc = MeshRenderer(o3d.io.read_triangle_mesh(str(FIXTURES / "scene_mesh.ply"))).unsigned_distance(p_ours)
    comp = MeshRenderer(o3d.io.read_triangle_mesh(str(out))).unsigned_distance(p_gt)
    sym = 0.5 * (acc.mean() + comp.mean())
    assert sym < 0.03, f"symmetric mean surface distance {sym:.4f} m (acc {acc.mean():.4f}, comp {comp.mean():.4f})"


def test_snapshot_and_at_and_colours(cli, trained_fixture_run, tmp_path):
    idx = json.loads((trained_fixture_run / "snapshots" / "index.json").read_text())
    assert len(idx) >= 3
    r1 = json.loads(
        cli(
            "export-mesh",
            trained_fixture_run,
            "--snapshot",
            1,
            "--out",
            tmp_path / "s1.obj",
            "--format",
            "obj",
            "--resolution",
            0.05,
            "--json",
        ).stdout
    )
    assert r1["model"] == "snapshot 1"
    r2 = json.loads(
        cli(
            "export-mesh",
            trained_fixture_run,
            "--at",
            1.5,
            "--out",
            tmp_path / "a.ply",
            "--resolution",
            0.05,
            "--color",
            "normals",
            "--simplify",
            2000,
            "--json",
        ).stdout
    )
    assert r2["model"] == "snapshot 1" and r2["faces"] <= 2100  # t = 1.5 s: the snapshot taken at 1 s
    import trimesh

    m = trimesh.load(tmp_path / "a.ply", force="mesh")
    assert m.visual.vertex_colors.shape[0] == len(m.vertices)
    cli(
        "export-mesh",
        trained_fixture_run,
        "--out",
        tmp_path / "c.glb",
        "--format",
        "glb",
        "--resolution",
        0.05,
        "--color",
        "images",
        "--crop-observed",
        0.1,
    )
    assert trimesh.load(tmp_path / "c.glb", force="mesh").faces.shape[0] > 100


def test_slice_series_and_gif(cli, trained_fixture_run, tmp_path):
    r = json.loads(
        cli(
            "export-slice",
            trained_fixture_run,
            "--out",
            tmp_path / "s",
            "--axis",
            "z",
            "--at",
            0.5,
            "--every",
            1.0,
            "--animation",
            "build.gif",
            "--json",
        ).stdout
    )
    pngs = [x for x in r["outputs"] if "png" in x]
    assert len(pngs) >= 3
    from PIL import Image

    gif = Image.open(tmp_path / "s" / "build.gif")
    assert gif.n_frames == len(pngs)
    side = json.loads((tmp_path / "s" / (pngs[0]["npy"].split("/")[-1][:-4] + ".json")).read_text())
    assert side["axis"] == "z" and side["at"] == 0.5 and side["time_s"] == 0.0
    # the slice through the fixture at z = 0.5 crosses the box, the cylinder and the walls
    arr = np.load(pngs[-1]["npy"])
    assert arr.min() < 0 < arr.max()


def test_slice_above_floor_and_final(cli, trained_fixture_run, tmp_path):
    line = error_line(cli("export-slice", trained_fixture_run, "--above-floor", 0.3, "--out", tmp_path, expect=EXIT_INPUT))
    assert "no fitted floor" in line  # this run kept the floor (floor.method none)
    r = json.loads(cli("export-slice", trained_fixture_run, "--at", 0.3, "--out", tmp_path, "--quiver", "--json").stdout)
    out = r["outputs"][0]
    assert out["model"] == "final"
    # the sidecar's index_to_world puts each cell where the final field has the cell's value
    side = json.loads(Path(out["npy"]).with_suffix(".json").read_text())
    arr = np.load(out["npy"])
    assert list(arr.shape) == side["shape"] and side["axis"] == "z" and side["at"] == 0.3
    i, j = np.meshgrid(np.arange(arr.shape[0]), np.arange(arr.shape[1]), indexing="ij")
    o, u, v = (np.asarray(side[k]) for k in ("origin", "u", "v"))
    pts = o + (i * side["voxel"])[..., None] * u + (j * side["voxel"])[..., None] * v
    from rnbf_cli.fields.run import Run

    np.testing.assert_allclose(arr, Run(trained_fixture_run).field().query(pts.reshape(-1, 3))[0].reshape(arr.shape), atol=1e-5)
    # the heat map shows both signs: red (inside, negative) and blue (free space) pixels
    import cv2

    img = cv2.imread(out["png"]).astype(int)  # BGR
    b, rd = img[..., 0], img[..., 2]
    assert arr.min() < 0 < arr.max() and (rd - b > 80).mean() > 0.01 and (b - rd > 80).mean() > 0.01


def test_export_errors(cli, trained_fixture_run, tmp_path):
    line = error_line(cli("export-mesh", trained_fixture_run, "--snapshot", 99, "--out", tmp_path / "x.ply", expect=EXIT_INPUT))
    assert "no snapshot 99" in line
    line = error_line(
        cli("export-mesh", trained_fixture_run, "--bounds", "0 0 0 1 0 1", "--out", tmp_path / "x.ply", expect=EXIT_USAGE)
    )
    assert "empty bounds" in line
    line = error_line(
        cli("export-mesh", trained_fixture_run, "--resolution", 0.0005, "--out", tmp_path / "x.ply", expect=EXIT_USAGE)
    )
    assert "budget" in line
    line = error_line(cli("export-slice", trained_fixture_run, "--at", 0.3, "--time", -5, "--out", tmp_path, expect=EXIT_INPUT))
    assert "no snapshot at or before" in line
    line = error_line(cli("export-mesh", tmp_path, expect=EXIT_INPUT))
    assert "not a run folder" in line
    cli("export-slice", trained_fixture_run, "--at", 0.3, "--out", tmp_path / "o")
    line = error_line(cli("export-slice", trained_fixture_run, "--at", 0.3, "--out", tmp_path / "o", expect=4))
    assert "--force" in line
