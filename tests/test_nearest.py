"""Nearest-point search over a changing point set (geometry/nearest.ChangingPoints) against one
k-d tree over the current points, and the frame cloud that keeps its voxels through it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rnbf_cli.config import build_config
from rnbf_cli.geometry.nearest import ChangingPoints, NearestPoints

SMALL = ["train.device=cpu", "model.hidden_layers=2", "model.hidden_dim=32", "model.concat_layer=1", "sampling.bound_margin=0"]


@pytest.fixture
def always_incremental(monkeypatch):
    """Every size searched incrementally (the default keeps one tree up to 65,536 points)."""
    monkeypatch.setattr(ChangingPoints, "SMALL", 0)


class Spy:
    """Counts the base rebuilds and the probes past the base's nearest point."""

    def __init__(self, monkeypatch):
        self.rebuilds, self.probed = 0, 0
        rebuild, probe = ChangingPoints.rebuild, NearestPoints.query

        def counted_rebuild(index):
            self.rebuilds += 1
            rebuild(index)

        def counted_query(nns, q, k=1, chunk=200_000):
            self.probed += len(q) if k > 1 else 0
            return probe(nns, q, k, chunk)

        monkeypatch.setattr(ChangingPoints, "rebuild", counted_rebuild)
        monkeypatch.setattr(NearestPoints, "query", counted_query)


def surfaces(rng, n):
    """Points on three planes, jittered: a stand-in for averaged depth points."""
    p = rng.uniform(-2, 2, (n, 3))
    axis = rng.integers(0, 3, n)
    p[np.arange(n), axis] = rng.choice([-1.0, 0.5, 1.5], n) + rng.normal(0, 0.005, n)
    return p.astype(np.float32)


def queries(rng, points, n):
    """Samples near the points (as a batch's surface samples) and far from them (free space)."""
    near = points[rng.integers(0, len(points), n // 2)] + rng.normal(0, 0.02, (n // 2, 3))
    far = rng.uniform(-3, 3, (n - n // 2, 3))
    return np.concatenate([near, far]).astype(np.float32)


def assert_as_one_tree(index: ChangingPoints, q: np.ndarray):
    d, rows = index.query(q)
    full_d, full_i = NearestPoints(index.points).query(q)
    assert np.array_equal(d, full_d)  # open3d's own distances, to the bit
    assert np.array_equal(index.points[rows], index.points[full_i])  # the same points (no ties here)
    return d, rows


def test_a_changing_point_set_answers_as_one_tree_over_its_current_points(monkeypatch, always_incremental):
    """Moved points, new points, the base's nearest moved (probes), a rebuild when too many
    changed, and a region moved so much the probes cannot settle it (rebuild on the spot)."""
    rng = np.random.default_rng(0)
    spy = Spy(monkeypatch)
    points = surfaces(rng, 20_000)
    index = ChangingPoints()
    index.update(points)
    assert_as_one_tree(index, queries(rng, points, 4000))
    assert spy.rebuilds == 1 and not index.changed.any()  # the first search builds the base
    for _ in range(6):  # each round: some points move within a voxel, some are new
        moved = rng.choice(len(points), 100, replace=False)
        points = points.copy()
        points[moved] += rng.uniform(-0.01, 0.01, (100, 3)).astype(np.float32)
        points = np.concatenate([points, surfaces(rng, 50)])
        index.update(points, np.concatenate([moved, np.arange(len(points) - 50, len(points))]))
        assert_as_one_tree(index, np.concatenate([queries(rng, points, 3000), points[moved] + 0.003]))
    assert spy.rebuilds == 1 and spy.probed > 0  # 900 changed of 20,300: under the 1/16 bound
    assert 800 < index.changed.sum() <= 900
    # a patch of 200 points moves 1 m away: near its old place the base's 64 nearest all
    # moved, and the moved points are too far to settle it; the base is rebuilt there and then
    patch = np.flatnonzero(np.linalg.norm(points - points[0], axis=1) < 0.6)
    assert len(patch) > 64
    q = points[0] + rng.normal(0, 0.01, (20, 3)).astype(np.float32)
    points = points.copy()
    points[patch] += np.float32(1.0)
    index.update(points, patch)
    before = spy.rebuilds
    assert_as_one_tree(index, q)
    assert spy.rebuilds == before + 1 and not index.changed.any()
    # past 1/16 changed, the next search rebuilds first
    many = rng.choice(len(points), len(points) // 10, replace=False)
    points = points.copy()
    points[many] += np.float32(0.001)
    index.update(points, many)
    assert_as_one_tree(index, queries(rng, points, 2000))
    assert spy.rebuilds == before + 2


def test_a_restored_search_names_the_same_points_as_the_one_it_was_saved_from(always_incremental):
    rng = np.random.default_rng(1)
    points = surfaces(rng, 5000)
    index = ChangingPoints()
    index.update(points)
    index.query(points[:10])
    points = np.concatenate([points, surfaces(rng, 150)])
    points[:50] += np.float32(0.004)
    index.update(points, np.r_[0:50, 5000:5150])
    again = ChangingPoints()
    again.restore(index.base_points.copy(), index.base_order.copy())
    again.update(points)
    q = queries(rng, points, 3000)
    for a, b in zip(index.query(q), again.query(q)):
        assert np.array_equal(a, b)
    assert again.changed.sum() == index.changed.sum() == 200


def test_small_point_sets_keep_one_tree_over_the_current_points(monkeypatch):
    """Up to ChangingPoints.SMALL points, every change rebuilds: one search, as before."""
    rng = np.random.default_rng(2)
    spy = Spy(monkeypatch)
    points = surfaces(rng, 3000)
    index = ChangingPoints()
    for k in range(3):
        index.update(points, np.arange(len(points)), np.argsort(points[:, 0]))
        assert_as_one_tree(index, queries(rng, points, 1000))
        assert spy.rebuilds == k + 1 and spy.probed == 0
        points = np.concatenate([points, surfaces(rng, 100)])


def one_pass(readings):
    """The cloud as one pass over every reading would have it, sorted by voxel key: the
    reference for FrameCloud's running sums."""
    keys = torch.cat([k for k, _, _ in readings])
    uniq, inv = torch.unique(keys, sorted=True, return_inverse=True)
    sums = torch.zeros(len(uniq), 3, dtype=torch.float64).index_add_(0, inv, torch.cat([p for _, p, _ in readings]))
    views = torch.zeros(len(uniq), 7, dtype=torch.float64).index_add_(0, inv, torch.cat([v for _, _, v in readings]))
    counts = torch.bincount(inv, minlength=len(uniq))
    return uniq, sums, counts, views


def test_the_frame_cloud_sums_every_reading_and_resumes_its_search(fixture_dataset, always_incremental, monkeypatch):
    """Rows in first-seen order hold exactly the sums one pass over all readings gives (per
    voxel, to the bit); a saved cloud, this format or the earlier key-sorted one, loads and
    names the same nearest points."""
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.sdf.online import OnlineSDF
    from rnbf_cli.sdf.surface_cloud import FrameCloud

    ds = Dataset(fixture_dataset)
    sets = [*SMALL, "sampling.bound_frame_points=300", "sampling.bound_frame_voxel=0.05"]
    online = OnlineSDF(build_config(None, sets, {}, "paper"), ds.intrinsics)
    monkeypatch.setattr(ChangingPoints, "REBUILD_FRACTION", 1.0)  # rebuilt once, then changes pile up
    readings, cloud = [], online.frame_cloud
    q = torch.from_numpy(queries(np.random.default_rng(3), surfaces(np.random.default_rng(4), 100), 4000))
    for i in [*range(0, 32, 4), 0, 4, 8]:  # revisits: the same voxels read again
        online.add_frame(ds[i])
        readings.append(cloud.readings(online.latest[-1]))
        if i == 20:
            cloud.nearest(q)  # the base: every voxel so far
    uniq, sums, counts, views = one_pass(readings)
    order = torch.argsort(cloud.keys)
    assert not torch.equal(order, torch.arange(cloud.points))  # rows are not in key order
    assert torch.equal(cloud.keys[order], uniq) and torch.equal(cloud.sums[order], sums)
    assert torch.equal(cloud.counts[order], counts) and torch.equal(cloud.views[order], views)
    d, near = cloud.nearest(q)
    assert cloud._index.changed.any() and len(cloud._index.base_points) < cloud.points  # between rebuilds
    exact = torch.cdist(q, (sums / counts[:, None]).float(), compute_mode="donot_use_mm_for_euclid_dist")
    assert torch.allclose(d, exact.min(dim=1).values, atol=1e-6)
    saved = FrameCloud(0, 0, None, 1.0)
    saved.load_state(cloud.state())
    d2, near2 = saved.nearest(q)
    assert torch.equal(d, d2) and torch.equal(near, near2)
    legacy = FrameCloud(0, 0, None, 1.0)  # written before this format: sorted by key, no index
    legacy.load_state({"keys": uniq, "sums": sums, "counts": counts, "views": views})
    d3, near3 = legacy.nearest(q)
    assert torch.equal(d, d3) and torch.equal(near, near3)
    assert cloud.nbytes == cloud.points * 124 + cloud._index.nbytes
