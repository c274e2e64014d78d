"""Depth-image normals (geometry/normals.py) against the face normals of a rendered mesh: a
turned cube in front of a wall, seen by a turned camera, so the occlusion edges and the world
frame are both exercised."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
import torch

from rnbf_cli.geometry.camera import Intrinsics, pixel_directions
from rnbf_cli.geometry.normals import depth_normals, normals_at
from rnbf_cli.render.raycast import MeshRenderer

INTR = Intrinsics(160, 120, 120.0, 120.0, 79.5, 59.5)


def _rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


@pytest.fixture(scope="module")
def scene():
    cube = o3d.geometry.TriangleMesh.create_box(0.6, 0.6, 0.6).translate((-0.3, -0.3, -0.3))
    cube.rotate(
        _rot_y(35.0) @ np.array([[1, 0, 0], [0, np.cos(0.3), -np.sin(0.3)], [0, np.sin(0.3), np.cos(0.3)]]), center=(0, 0, 0)
    )
    cube.translate((0.0, 0.0, 2.0))
    wall = o3d.geometry.TriangleMesh.create_box(4.0, 4.0, 0.01).translate((-2.0, -2.0, 3.0))
    pose = np.eye(4)
    pose[:3, :3] = _rot_y(10.0)
    pose[:3, 3] = (-0.3, 0.05, 0.1)
    r = MeshRenderer(cube + wall).render(pose, INTR)
    n = depth_normals(r.depth, INTR, pose)
    return r, n, pose


def _facing_gt(r, pose: np.ndarray) -> np.ndarray:
    """The hit triangle's world normal, turned towards the camera."""
    ray = pixel_directions(INTR) @ pose[:3, :3].T
    gt = r.normals.astype(np.float64)
    return np.where(((gt * ray).sum(-1) > 0)[..., None], -gt, gt)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


def test_normals_are_the_faces_normals_in_the_world_frame_facing_the_camera(scene):
    r, n, pose = scene
    hit = r.depth > 0
    has = np.abs(n).sum(-1) > 0
    assert not has[~hit].any()  # no depth, no normal
    assert has[hit].mean() > 0.95  # one-sided differences keep normals up to the edges
    assert np.allclose(np.linalg.norm(n[has], axis=-1), 1.0, atol=1e-5)
    gt = _facing_gt(r, pose)
    ang = _angle_deg(n[has], gt[has])
    # off by more than 2 degrees: only where two faces meet within the 2-pixel difference
    assert np.median(ang) < 0.1 and np.mean(ang < 2.0) > 0.97, np.quantile(ang, [0.5, 0.97, 1.0])


def test_pixels_on_an_occluding_edge_take_the_normal_of_their_own_surface(scene):
    """Cube pixels next to the wall behind it (a 1 m depth jump): the smoother side's difference
    stays on the cube, so their normal is the cube face's, not a blend with the wall."""
    r, n, pose = scene
    cube = (r.depth > 0) & (r.depth < 2.8)
    wall = r.depth >= 2.8
    near_wall = np.zeros_like(cube)
    for dy in (-2, -1, 0, 1, 2):
        for dx in (-2, -1, 0, 1, 2):
            near_wall |= np.roll(np.roll(wall, dy, 0), dx, 1)
    edge = cube & near_wall
    edge[:3], edge[-3:], edge[:, :3], edge[:, -3:] = False, False, False, False
    assert edge.sum() > 50
    gt = _facing_gt(r, pose)
    has = edge & (np.abs(n).sum(-1) > 0)
    assert has.sum() > 0.8 * edge.sum()
    # the cube's own corners (where two cube faces meet) are the few left over
    assert np.mean(_angle_deg(n[has], gt[has]) < 2.0) > 0.9


def test_normals_at_some_pixels_are_the_normal_maps_at_those_pixels(scene):
    """normals_at (a skipped frame's cloud draw) gives depth_normals' values at the pixels asked
    for: inside surfaces, on occluding edges, beside holes and on the image's border rows and
    columns, where one side has no neighbour."""
    r, _, pose = scene
    depth = r.depth.copy()
    depth[40:52, 30:44] = 0  # a hole: pixels beside it lose a neighbour
    full = depth_normals(depth, INTR, pose).reshape(-1, 3)
    H, W = depth.shape
    border = [0, 1, W - 1, W - 2, W, (H - 1) * W, H * W - 1, (H - 2) * W + 5, 40 * W + 29, 39 * W + 30, 46 * W + 44]
    flat = torch.cat([torch.randint(0, H * W, (3000,), generator=torch.Generator().manual_seed(0)), torch.tensor(border)])
    got = normals_at(depth, INTR, pose, flat).numpy()
    want = full[flat.numpy()]
    unknown = ~want.any(axis=1)
    assert 20 < unknown.sum() < len(flat) / 2  # some pixels have no normal (edges, the hole), most do
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert np.array_equal(~got.any(axis=1), unknown)
