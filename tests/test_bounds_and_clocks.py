"""Batch-distance bounds on a known geometry, and the wall clock."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rnbf_cli.sdf.bounds import compute_bounds
from rnbf_cli.sdf.nearest import nearest_surface, nearest_surface_brute
from rnbf_cli.sdf.sampling import RayBatch


def _batch_against_a_wall():
    """Two rays from the origin to a wall at x = 2 (normal -x): one straight, one at 45 deg."""
    dirs = torch.tensor([[1.0, 0, 0], [1.0, 1.0, 0]])  # world directions with camera-z component 1 along x
    depth = torch.tensor([2.0, 2.0])  # both hit x = 2
    z = torch.tensor([[2.0, 1.0, 2.05], [2.0, 1.0, 2.05]])  # sample 0 = surface, then in front, behind
    pts = z[..., None] * dirs[:, None, :]
    normals = torch.tensor([[-1.0, 0, 0], [-1.0, 0, 0]])
    return RayBatch(pts, z, depth, dirs, normals, torch.zeros(2, dtype=torch.long))


def test_ray_bound_is_the_distance_along_the_ray():
    b, g, v = compute_bounds(_batch_against_a_wall(), "ray")
    assert b[0].tolist() == pytest.approx([0.0, 1.0, -0.05])
    assert b[1].tolist() == pytest.approx([0.0, math.sqrt(2), -0.05 * math.sqrt(2)], rel=1e-5)
    assert torch.allclose(g[0, 1], torch.tensor([-1.0, 0, 0]))  # back towards the camera
    assert torch.allclose(g[0, 0], torch.tensor([-1.0, 0, 0])) and v[:, 0].all()  # surface: the normal


def test_normal_bound_projects_on_the_surface_normal():
    b, _, _ = compute_bounds(_batch_against_a_wall(), "normal")
    # the 45-degree ray: sqrt(2) along the ray is 1 m from the wall
    assert b[1].tolist() == pytest.approx([0.0, 1.0, -0.05], rel=1e-5)


def test_pc_bound_is_the_nearest_batch_surface_point():
    b, g, _ = compute_bounds(_batch_against_a_wall(), "pc")
    # the straight ray's point at x = 1 is 1 m from (2, 0, 0); the diagonal one's (1, 1, 0) is
    # sqrt(2) from (2, 2, 0) but only sqrt(2) from (2, 0, 0) too: the min over the batch
    assert b[0, 1].item() == pytest.approx(1.0)
    assert b[1, 1].item() == pytest.approx(math.sqrt(2), rel=1e-5)
    assert b[0, 2].item() < 0  # behind the surface
    assert torch.allclose(g[0, 1], torch.tensor([-1.0, 0, 0]))


def test_the_k_d_tree_finds_the_points_the_brute_force_finds():
    """The CPU's k-d tree and the GPU's brute force choose equally near surface points: points
    around a sampled room's walls, as a step's batch has them."""
    g = torch.Generator().manual_seed(3)
    surf = torch.rand(3000, 3, generator=g) * torch.tensor([6.0, 4.0, 2.5])
    surf[:, 0] = torch.where(surf[:, 0] < 3, 0.0, 6.0)  # two walls
    pts = torch.rand(27000, 3, generator=g) * torch.tensor([6.0, 4.0, 2.5])
    kd, brute = nearest_surface(pts, surf), nearest_surface_brute(pts, surf)
    d_kd, d_brute = (pts - surf[kd]).norm(dim=1), (pts - surf[brute]).norm(dim=1)
    assert kd.dtype == torch.long and kd.shape == (27000,)
    assert (d_kd - d_brute).abs().max().item() < 1e-5
    # and both are the nearest: no surface point is nearer to a few points checked in full
    full = torch.cdist(pts[:500], surf, compute_mode="donot_use_mm_for_euclid_dist").min(dim=1).values
    assert (d_kd[:500] - full).abs().max().item() < 1e-5


def test_wall_clock_trains_and_ends(fixture_dataset, tmp_path):
    from rnbf_cli.config import Config
    from rnbf_cli.sdf.run import train_run

    cfg = Config.from_dict(
        {
            "model": {"hidden_layers": 2, "hidden_dim": 32, "concat_layer": 1},
            "sampling": {"rays_per_frame": 30},
            "keyframes": {"test_rays": 30},
            "train": {"clock": "wall", "device": "cpu"},
        }
    )
    s = train_run(fixture_dataset, tmp_path / "w", cfg)
    # the 3.9 s recording replayed in real time: it ends once its last frame has arrived
    assert s["wall_s"] >= 3.9 and s["updates"] > 0 and 0 < s["frames_used"] <= 40
    assert np.isfinite(s["final_losses"]["total"])
