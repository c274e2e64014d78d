"""Metrics on analytic cases, and the noise models' statistics."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from rnbf_cli.eval.metrics import cosine_distance, mesh_metrics, sdf_errors
from rnbf_cli.fields.analytic import OffsetField, PlaneField, SphereField


def _sphere_mesh(r=1.0):
    return trimesh.creation.icosphere(subdivisions=6, radius=r)


def _mesh_distance(mesh, pts):
    import open3d as o3d

    from rnbf_cli.render.raycast import MeshRenderer

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(mesh.vertices), o3d.utility.Vector3iVector(mesh.faces))
    return MeshRenderer(m).unsigned_distance(pts)


def test_sphere_mesh_and_exact_sphere_sdf_give_zero_error():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(5000, 3))
    pts = pts / np.linalg.norm(pts, axis=1, keepdims=True) * rng.uniform(1.05, 3.0, (5000, 1))
    gt = _mesh_distance(_sphere_mesh(), pts)  # outside the sphere: positive
    s, _ = SphereField((0, 0, 0), 1.0).query(pts)
    e = sdf_errors(s, gt)
    assert e["l1"] < 5e-4  # the icosphere's faceting, nothing else
    assert sum(b["n"] for b in e["bins"]) == 5000


def test_offset_by_1cm_gives_1cm():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-2, 2, (3000, 3))
    exact = SphereField((0, 0, 0), 0.5)
    gt = exact.query(pts)[0]
    e = sdf_errors(OffsetField(exact, 0.01).query(pts)[0], gt)
    assert e["l1"] == pytest.approx(0.01, abs=1e-6) and e["signed"] == pytest.approx(0.01, abs=1e-6)
    assert e["overestimated"] == 1.0


def test_danger_figure_counts_only_the_band_and_only_over_5cm():
    gt = np.array([0.1, 0.3, 0.5, 0.9, 1.5, -0.4])
    pred = gt + np.array([0.2, 0.06, 0.04, 0.08, 0.3, 0.1])  # in the band: 0.3 over, 0.5 under 5 cm, 0.9 over, -0.4 over
    assert sdf_errors(pred, gt)["overestimated_5cm"] == pytest.approx(3 / 4)
    assert np.isnan(sdf_errors(gt, np.full(6, 2.0))["overestimated_5cm"])  # no point in the band


def test_tilted_plane_gives_the_known_cosine_distance():
    tilt = np.radians(10)
    pts = np.random.default_rng(2).uniform(-1, 1, (100, 3))
    true = PlaneField((0, 0, 1)).query(pts)[1]
    pred = PlaneField((np.sin(tilt), 0, np.cos(tilt))).query(pts)[1]
    assert cosine_distance(pred, true) == pytest.approx(1 - np.cos(tilt), rel=1e-5)


def test_identical_meshes_give_f_score_1():
    m = _sphere_mesh(0.8)
    r = mesh_metrics(m, m.copy(), threshold=0.05, n=20000)
    assert r["f_score"] == pytest.approx(1.0) and r["accuracy"] < 1e-6 and r["completion"] < 1e-6
    shifted = m.copy()
    shifted.apply_translation((0.2, 0, 0))  # 20 cm off: far from perfect
    assert mesh_metrics(shifted, m, 0.05, 20000)["f_score"] < 0.5


# The depth error's std on a flat wall, from the sensors' published models (render/noise.py's
# docstring), worked out here by hand: axial noise and quantisation (a uniform rounding error,
# step / sqrt 12) add in quadrature.
# - kinect (Nguyen et al. 2012): sigma = 1.2 mm + 1.9 mm (z - 0.4)^2, and a 1/8 px disparity step at
#   f b = 580 px x 75 mm, a depth step of z^2 / 348 m: 1.88 and 2.87 mm at 1 m; 14.04 and 25.86 mm at 3 m.
# - d435 (Intel's D400 RMS formula): z^2 x 0.08 / (430 px x 50 mm): 3.72 mm at 1 m, 33.49 mm at 3 m; a 1 mm step.
PUBLISHED_STD_M = {("kinect", 1.0): 2.059e-3, ("kinect", 3.0): 15.90e-3, ("d435", 1.0): 3.732e-3, ("d435", 3.0): 33.49e-3}


@pytest.mark.parametrize("preset", ["kinect", "d435"])
def test_noise_std_at_1m_and_3m_and_dropout_rate(preset):
    from rnbf_cli.render.noise import load_noise

    model = load_noise(preset)
    model.lateral_px = model.flying_prob = model.holes_per_mpx = 0.0  # a flat wall: axial noise + quantisation
    rng = np.random.default_rng(0)
    for z in (1.0, 3.0):
        clean = np.full((400, 400), z, np.float32)
        noisy = model.apply(clean, rng)
        ok = noisy > 0
        std = float((noisy[ok] - z).std())
        assert std == pytest.approx(PUBLISHED_STD_M[preset, z], rel=0.10), (preset, z, std)
        assert abs(float((noisy[ok] - z).mean())) < 0.1 * PUBLISHED_STD_M[preset, z] + 1e-4
        assert (~ok).mean() == pytest.approx(model.dropout, abs=0.003)


def test_holes_are_clustered_discs():
    from rnbf_cli.render.noise import NoiseModel

    m = NoiseModel(holes_per_mpx=50, hole_radius_px=6)
    holes = m.apply(np.full((500, 500), 2.0, np.float32), np.random.default_rng(1)) == 0
    assert 0.005 < holes.mean() < 0.1
    # clustered: a missing pixel's neighbour is missing far more often than the base rate
    both = (holes[:, 1:] & holes[:, :-1]).sum() / max(holes[:, :-1].sum(), 1)
    assert both > 0.7


def test_noise_is_seeded_and_models_differ():
    from rnbf_cli.render.noise import load_noise

    clean = np.full((64, 64), 2.0, np.float32)
    clean[:, 32:] = 3.0  # an edge for lateral noise and flying pixels
    a = load_noise("d435").apply(clean, np.random.default_rng(5))
    b = load_noise("d435").apply(clean, np.random.default_rng(5))
    c = load_noise("kinect").apply(clean, np.random.default_rng(5))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    edge = a[:, 30:34]
    assert ((edge > 2.05) & (edge < 2.95)).any()  # flying pixels between the two surfaces


def test_noise_from_a_yaml_file(tmp_path):
    from rnbf_cli.errors import ConfigError
    from rnbf_cli.render.noise import load_noise

    (tmp_path / "mine.yaml").write_text("axial: quadratic\nc: 0.01\ndropout: 0.1\n")
    m = load_noise(str(tmp_path / "mine.yaml"))
    assert m.name == "mine" and m.sigma(2.0) == pytest.approx(0.04)
    with pytest.raises(ConfigError):
        load_noise("hdr-sensor")


def test_barrier_at_the_robot_against_the_observed_surfaces_and_the_whole_mesh(tmp_path):
    """A wall 2 m ahead that the camera sees and one 0.5 m behind it that it never faces: a field
    exact for the seen wall is exact against the observed surfaces, and 1.5 m over with the
    gradient reversed against the whole mesh."""
    from types import SimpleNamespace

    from rnbf_cli.eval.evaluate import barrier_at_robot
    from rnbf_cli.eval.gt import MeshGT
    from rnbf_cli.geometry.camera import Intrinsics

    front = trimesh.creation.box((20.0, 20.0, 0.01), trimesh.transformations.translation_matrix((0, 0, 2.005)))
    back = trimesh.creation.box((20.0, 20.0, 0.01), trimesh.transformations.translation_matrix((0, 0, -0.505)))
    path = tmp_path / "walls.ply"
    trimesh.util.concatenate([front, back]).export(path)
    poses = np.repeat(np.eye(4)[None], 3, axis=0)
    poses[:, 0, 3] = [-0.2, 0.0, 0.2]  # cameras look along +z (OpenCV), at the front wall
    ds = SimpleNamespace(poses=poses, intrinsics=Intrinsics(32, 24, 20.0, 20.0, 15.5, 11.5))
    b = barrier_at_robot(PlaneField((0.0, 0.0, -1.0), 2.0), MeshGT(path), ds, (0.0, 0.0, 0.0), np.arange(3))
    assert b["positions"] == 3
    assert b["observed"]["value_l1"] == pytest.approx(0.0, abs=1e-3)
    assert b["observed"]["gradient_angle_deg"] < 1.0
    assert b["value_signed"] == pytest.approx(1.5, abs=1e-3) and b["value_l1"] == pytest.approx(1.5, abs=1e-3)
    assert b["gradient_angle_deg"] > 179.0


def test_the_error_by_sixth_follows_the_frame_that_saw_each_point():
    """A field exact on what the first half of the sequence saw and 10 cm high on the second
    half: the first three sixths score 0, the last three 10 cm, all overestimated by 5 cm."""
    from rnbf_cli.eval.evaluate import by_part

    frames = np.arange(60)
    source = np.repeat(frames[::5], 10)  # 10 points from every 5th frame, in frame order
    true = np.random.default_rng(0).uniform(0.3, 0.9, len(source))
    pred = true + np.where(source >= 30, 0.1, 0.0)
    parts = by_part(pred, true, source, frames)
    assert [p["n"] for p in parts] == [20] * 6
    assert [round(p["l1"], 9) for p in parts] == [0.0, 0.0, 0.0, 0.1, 0.1, 0.1]
    assert [p["overestimated_5cm"] for p in parts] == [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]
    assert by_part(pred[:0], true[:0], source[:0], frames)[0]["l1"] is None  # a part with no point
