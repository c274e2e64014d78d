"""Trained on the shipped fixture, the SDF matches the ground-truth mesh; floor masks match the
mesh's floor faces on the fixture and on Replica office0."""

from __future__ import annotations

import numpy as np
import pytest

from rnbf_cli.dataset.store import Dataset
from rnbf_cli.eval.floor_score import score_sequence
from rnbf_cli.eval.visible import points_along_rays
from rnbf_cli.fields.run import Run
from rnbf_cli.render.raycast import MeshRenderer

from conftest import FIXTURES, shared_data


def _sdf_error(run, fixture_dataset):
    ds = Dataset(fixture_dataset)
    field = Run(run).field()
    pts = points_along_rays(ds, range(0, len(ds), 5), per_frame=300)
    gt = MeshRenderer(FIXTURES / "scene_mesh.ply").unsigned_distance(pts)  # closed room: all positive
    sdf, grad = field.query(pts)
    return np.abs(sdf - gt), grad


def test_sdf_error_in_observed_free_space_below_5cm(trained_fixture_run, fixture_dataset):
    err, grad = _sdf_error(trained_fixture_run, fixture_dataset)
    assert err.mean() < 0.05, f"mean |error| {err.mean():.4f} m"
    assert np.median(np.linalg.norm(grad, axis=1)) == pytest.approx(1.0, abs=0.15)


@pytest.mark.slow(minutes=4)
def test_the_paper_presets_huber_also_below_5cm(fixture_dataset, tmp_path):
    """The paper preset's Huber (delta 0.05 m, over delta), made for noisy depth, also fits clean depth."""
    from rnbf_cli.config import Config
    from rnbf_cli.fixtures.configs import FIXTURE_HUBER
    from rnbf_cli.presets import preset_values
    from rnbf_cli.sdf.run import train_run

    paper = preset_values("paper")
    assert FIXTURE_HUBER["loss"]["huber_delta"] == paper["loss.huber_delta"]
    assert FIXTURE_HUBER["loss"]["huber_per_delta"] == paper["loss.huber_per_delta"]
    train_run(fixture_dataset, tmp_path / "huber", Config.from_dict(FIXTURE_HUBER))
    err, _ = _sdf_error(tmp_path / "huber", fixture_dataset)
    assert err.mean() < 0.05, f"mean |error| {err.mean():.4f} m"


# The fast-against-reference comparison trains 6 runs: a 2 x 32 network and 60 rays a step keep it
# to a fifth of the fixture config's time (161 s for the test on a 2-core AMD EPYC,
# against 612 s with it); the paths, not the accuracy, are under test.
SMALL = {"model": {"hidden_layers": 2, "hidden_dim": 32, "embed_freqs": 4}, "sampling": {"rays_per_frame": 60}}


@pytest.mark.slow(minutes=3)
def test_fast_and_reference_training_reach_the_same_sdf_error(fixture_dataset, tmp_path):
    """The plain autograd reference and the fast path, 3 seeds each, 300 updates: the same mean
    SDF error within its noise. Training is chaotic (Adam turns float rounding into different
    trajectories), so single runs differ; the seed means must agree within three standard errors
    of their difference, and both must have learned: 44 cm after one update, 21-23 cm after 300."""
    from rnbf_cli.config import Config
    from rnbf_cli.sdf.run import train_run

    from conftest import TEST_CONFIG

    def trained(fast: bool, seed: int, updates: int) -> float:
        cfg = Config.from_dict({k: TEST_CONFIG.get(k, {}) | SMALL.get(k, {}) for k in TEST_CONFIG | SMALL})
        cfg.train.fast, cfg.train.seed, cfg.train.max_updates, cfg.train.snapshot_every_s = fast, seed, updates, 0.0
        out = tmp_path / f"{fast}_{seed}_{updates}"
        train_run(fixture_dataset, out, cfg)
        return float(_sdf_error(out, fixture_dataset)[0].mean())

    start = trained(True, 0, 1)
    errs = {fast: [trained(fast, seed, 300) for seed in (0, 1, 2)] for fast in (True, False)}
    f, r = np.array(errs[True]), np.array(errs[False])
    se = np.sqrt(f.var(ddof=1) / len(f) + r.var(ddof=1) / len(r))
    assert r.mean() < 0.65 * start and f.mean() < 0.65 * start, (start, errs)
    assert abs(f.mean() - r.mean()) < 3 * se + 1e-3, errs


@pytest.mark.parametrize("method", ["geometric", "color"])
def test_floor_masks_on_the_fixture(method, fixture_info):
    from rnbf_cli.config import FloorConfig
    from rnbf_cli.fixtures.scene import SceneSpec, build_scene_mesh, trajectory

    spec = SceneSpec()
    _, poses = trajectory(spec)
    s = score_sequence(MeshRenderer(build_scene_mesh()), poses, spec.intrinsics, FloorConfig(method=method))
    assert s["floor_masked"] >= 0.95 and s["other_masked"] <= 0.02, s


def test_geometric_floor_on_replica_office0():
    """Frames rendered from the Replica mesh along its first 300 poses (every 10th, half size)."""
    from rnbf_cli.config import FloorConfig
    from rnbf_cli.readers.folders import load_matrix_poses
    from rnbf_cli.readers.replica import load_cam_params

    src = shared_data("replica-office0")
    intr, _ = load_cam_params(src / "cam_params.json")
    poses = load_matrix_poses(src / "traj.txt")[:300]
    s = score_sequence(MeshRenderer(src / "mesh.ply"), poses[::10], intr.scaled(0.5), FloorConfig(method="geometric"))
    assert s["floor_masked"] >= 0.95 and s["other_masked"] <= 0.02, s


def test_floor_ransac_is_seeded_and_finds_the_plane():
    """A noisy floor with clutter above it: the same seed gives the same inliers (whatever the
    threads or the load: it is plain numpy), and the plane is the floor, not the clutter."""
    from rnbf_cli.perception.floor import ransac_plane

    rng = np.random.default_rng(5)
    floor = np.c_[rng.uniform(-3, 3, (20000, 2)), rng.normal(-1.1, 0.005, 20000)]
    clutter = rng.uniform([-3, -3, -1.05], [3, 3, 1.0], (12000, 3))
    pts = np.vstack([floor, clutter])
    a, b = ransac_plane(pts, 0.02, 500, seed=1), ransac_plane(pts, 0.02, 500, seed=1)
    assert np.array_equal(a, b)
    assert (a < 20000).mean() > 0.97 and np.isin(np.arange(20000), a).mean() > 0.99
    assert len(ransac_plane(np.zeros((10, 3)), 0.02, 50, seed=0)) == 0  # only degenerate samples
